"""File format 1 on disk: the ``.npz`` keys and reading its members safely.

:func:`read_arrays` reads the arrays of a format-1 zip, refusing unknown members, pickles,
sizes beyond ``max_bytes`` (from the zip directory and the ``.npy`` headers) and what would
exceed the memory budget (:func:`~handtune.session.budget.plan_format1`) before any array is
read; :func:`zip_members`, :func:`check_zip_members` and :func:`not_a_zip` look at a file
before :mod:`zipfile` does; :func:`compact_dtype` and :func:`store_uncompressed` are how the
store keeps files (mappable, uncompressed). :func:`~handtune.session.load_session` and
:meth:`~handtune.session.Session.save` build on these. See ``docs/design.md``, "Training
session file (format 1)", and ``docs/formats.md``, "Training session, format 1".
"""

from __future__ import annotations

import json
import os
import shutil
import struct
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from ..files import write_atomic
from .budget import DEFAULT_MEMORY_BYTES, plan_format1
from .checks import CHUNK_ELEMENTS, MAX_META_CHARS, SessionError

__all__ = [
    "FORMAT_VERSION", "MAX_ZIP_MEMBERS", "OPTIONAL_KEYS", "REQUIRED_KEYS", "check_zip_members",
    "compact_dtype", "not_a_zip", "parse_meta", "read_arrays", "store_uncompressed",
    "zip_members",
]

FORMAT_VERSION = 1
REQUIRED_KEYS = ("features", "kinematics", "rate_hz", "trial_bounds", "channel_kinds", "dof_names")
OPTIONAL_KEYS = ("channel_names", "trial_movements", "meta", "format")
MAX_ZIP_MEMBERS = 64  # a session has 10 keys, a raw session 15


# -- before opening the zip ---------------------------------------------------------------
def zip_members(path: str | os.PathLike[str]) -> int | None:
    """How many members the zip at ``path`` declares in its end-of-central-directory record
    (zip64 too), read before :class:`zipfile.ZipFile` builds an object per member; None when
    there is no such record (not a zip, or one cut short)."""
    with open(path, "rb") as f:
        f.seek(0, os.SEEK_END)
        size = f.tell()
        tail_len = min(size, 22 + 65535)
        f.seek(size - tail_len)
        tail = f.read(tail_len)
        at = tail.rfind(b"PK\x05\x06")
        if at < 0 or len(tail) - at < 22:
            return None
        entries = struct.unpack("<H", tail[at + 10 : at + 12])[0]
        if entries != 0xFFFF or at < 20 or tail[at - 20 : at - 16] != b"PK\x06\x07":
            return entries
        offset = struct.unpack("<Q", tail[at - 12 : at - 4])[0]
        if offset + 56 > size:
            return None
        f.seek(offset)
        record = f.read(56)
        if record[:4] != b"PK\x06\x06":
            return None
        return struct.unpack("<Q", record[32:40])[0]


def check_zip_members(path: Path, error: type[SessionError] = SessionError) -> None:
    """Refuse a zip of more than :data:`MAX_ZIP_MEMBERS` members before opening it."""
    try:
        n = zip_members(path)
    except OSError:
        return  # opening it names the problem
    if n is not None and n > MAX_ZIP_MEMBERS:
        raise error(f"{path.name}: a zip of {n} members, more than the {MAX_ZIP_MEMBERS} a "
                    "session file may have")


def not_a_zip(path: Path, exc: BaseException) -> str:
    """Why ``path`` is no ``.npz``, in words: an empty file, a zip cut short (its directory is
    at the end), or something else."""
    try:
        size = path.stat().st_size
        with open(path, "rb") as f:
            head = f.read(4)
    except OSError:
        return f"not a .npz (zip) file: {exc}"
    if size == 0:
        return "empty file (0 bytes)"
    if head == b"PK\x03\x04":
        return (f"not a .npz (zip) file: incomplete file, it ends after {size} bytes without "
                "the zip directory (an upload cut short?)")
    return f"not a .npz (zip) file: {exc}"


# -- reading ------------------------------------------------------------------------------
def read_arrays(archive: zipfile.ZipFile, max_bytes: int,
                memory_bytes: int | None = DEFAULT_MEMORY_BYTES) -> dict[str, Any]:
    """The format-1 values of ``archive`` (arrays read-only, ``meta`` parsed), the keyword
    arguments of a :class:`~handtune.session.Session`; sizes and the memory budget are
    checked from the headers first."""
    members = {}
    if not archive.infolist():
        raise SessionError("features: missing key (the zip holds no arrays)")
    for info in archive.infolist():
        if not info.filename.endswith(".npy"):
            raise SessionError(f"{info.filename}: unexpected member (only .npy arrays allowed)")
        key = info.filename[:-4]
        if key not in REQUIRED_KEYS + OPTIONAL_KEYS:
            raise SessionError(f"{key}: unknown key")
        members[key] = info
    for key in REQUIRED_KEYS:
        if key not in members:
            raise SessionError(f"{key}: missing key")
    declared = sum(info.file_size for info in members.values())
    if declared > max_bytes:
        raise SessionError(
            f"file: decompressed arrays declare {declared} bytes, more than the {max_bytes} allowed"
        )
    headers = {}
    shapes: dict[str, tuple[tuple[int, ...], np.dtype]] = {}
    for key, info in members.items():
        try:
            with archive.open(info) as f:
                version = np.lib.format.read_magic(f)
                read_header = (
                    np.lib.format.read_array_header_1_0
                    if version == (1, 0)
                    else np.lib.format.read_array_header_2_0
                )
                shape, _, dtype = read_header(f)
        except Exception as exc:  # noqa: BLE001 - a corrupt header is the file's fault
            raise SessionError(f"{key}: unreadable array header: {exc}") from None
        if dtype.hasobject:
            raise SessionError(f"{key}: pickled object arrays are not allowed")
        headers[key] = int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
        shapes[key] = (tuple(int(n) for n in shape), dtype)
    if sum(headers.values()) > max_bytes:
        raise SessionError(
            f"file: arrays declare {sum(headers.values())} bytes, more than the {max_bytes} allowed"
        )
    plan_format1(shapes, memory_bytes).check()
    values: dict[str, Any] = {}
    for key, info in members.items():
        try:
            with archive.open(info) as f:
                array = np.lib.format.read_array(f, allow_pickle=False)
            array.flags.writeable = False  # freshly read: the Session may own it without a copy
            values[key] = array
        except Exception as exc:  # noqa: BLE001 - so is a corrupt array
            raise SessionError(f"{key}: unreadable array: {exc}") from None
    version = values.pop("format", np.asarray(FORMAT_VERSION))
    if version.shape != () or int(version) != FORMAT_VERSION:
        raise SessionError(f"format: version {version!r} is not {FORMAT_VERSION}")
    meta = values.pop("meta", None)
    if meta is not None:
        if meta.shape != () or meta.dtype.kind != "U":
            raise SessionError("meta: expected a scalar JSON string")
        values["meta"] = parse_meta(str(meta))
    return values


def parse_meta(text: str, error: type[SessionError] = SessionError) -> Any:
    """``meta``'s JSON text, at most :data:`MAX_META_CHARS` characters, parsed."""
    if len(text) > MAX_META_CHARS:
        raise error(f"meta: {len(text)} characters of JSON, more than the {MAX_META_CHARS} "
                    "allowed")
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise error(f"meta: not valid JSON: {exc}") from None
    except RecursionError:
        raise error("meta: JSON nested too deeply") from None


# -- how the store keeps files ------------------------------------------------------------
def compact_dtype(features: np.ndarray) -> np.dtype:
    """The smallest dtype that holds every value of ``features`` exactly (see
    :meth:`~handtune.session.Session.save`), found in row blocks."""
    step = max(1, CHUNK_ELEMENTS // max(1, features.shape[1] if features.ndim == 2 else 1))
    whole, as_float32 = True, True
    low, high = np.inf, -np.inf
    for start in range(0, len(features), step):
        block = features[start : start + step]
        if whole and not np.array_equal(block, np.round(block)):
            whole = False
        if as_float32 and not np.array_equal(block.astype(np.float32).astype(block.dtype),
                                             block):
            as_float32 = False
        if block.size:
            low, high = min(low, float(block.min())), max(high, float(block.max()))
        if not whole and not as_float32:
            return np.dtype(np.float64)
    if whole and len(features) and features.size:
        for candidate in (np.uint8, np.int8, np.uint16, np.int16, np.int32):
            info = np.iinfo(candidate)
            if info.min <= low and high <= info.max:
                return np.dtype(candidate)
    return np.dtype(np.float32) if as_float32 else np.dtype(np.float64)


def store_uncompressed(src: str | os.PathLike[str], dst: str | os.PathLike[str]) -> None:
    """Copy the ``.npz`` at ``src`` to ``dst`` with every member uncompressed (so the store can
    map it), member by member in 16 MiB blocks: dtypes are kept, nothing is held in memory.
    Written atomically."""
    with zipfile.ZipFile(src) as archive:
        def write(f: Any) -> None:
            with zipfile.ZipFile(f, "w", zipfile.ZIP_STORED, allowZip64=True) as out:
                for info in archive.infolist():
                    with archive.open(info) as r, out.open(info.filename, "w",
                                                           force_zip64=True) as w:
                        shutil.copyfileobj(r, w, 16 * 1024**2)

        write_atomic(dst, write)
