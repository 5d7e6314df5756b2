"""Reading a raw session: where its arrays come from, and their values checked.

A :class:`Source` is what :func:`~handtune.features.raw.raw_to_session` reads: a
:class:`MappingSource` (arrays, or row-sliceable datasets such as h5py's) or an
:class:`NpzSource` (a raw ``.npz`` read member by member, 2-D C-ordered members streamed in
row blocks straight out of the zip, so the raw 30 kHz data are never held in memory). The
``read_*`` functions take one key's value from a source and refuse a malformed one with
:class:`RawFormatError`, naming the key; :func:`signal_shape` and :func:`matrix_shape` check a
member's declared shape before it is read. See ``docs/design.md``, "Raw signals", and
``docs/formats.md``, "Raw session (``.npz``)".
"""

from __future__ import annotations

import zipfile
import zlib
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from handtune.session import (
    DEFAULT_MAX_BYTES,
    SessionError,
    check_zip_members,
    not_a_zip,
    parse_meta,
)

__all__ = [
    "MAX_WHOLE_MEMBER_BYTES", "MappingSource", "NpzSource", "RawFormatError", "Source",
    "matrix_shape", "read_header", "read_integer", "read_matrix", "read_meta", "read_rate",
    "read_scalar", "read_strings", "read_vector", "signal_shape",
]

_READ_ERRORS = (ValueError, OSError, EOFError, zipfile.BadZipFile, zlib.error)


class RawFormatError(SessionError):
    """A raw session (file or arrays) is malformed; the message names the key and the problem."""


# -- sources --------------------------------------------------------------------------------
class Source:
    """A raw session's arrays by key: declared shapes and dtypes, whole values, row chunks."""

    def keys(self) -> list[str]:
        raise NotImplementedError

    def shape(self, key: str) -> tuple[int, ...]:
        raise NotImplementedError

    def dtype(self, key: str) -> np.dtype:
        raise NotImplementedError

    def get(self, key: str) -> np.ndarray:
        raise NotImplementedError

    def chunks(self, key: str, rows: int) -> Iterator[np.ndarray]:
        raise NotImplementedError

    def fortran(self, key: str) -> bool:
        """Whether the member must be read whole to be streamed (column-major in a file)."""
        return False

    def resident(self, key: str) -> bool:
        """Whether the value is in memory already (reading it allocates nothing)."""
        return False


class MappingSource(Source):
    def __init__(self, mapping: Mapping[str, Any]) -> None:
        self._mapping = mapping

    def keys(self) -> list[str]:
        return list(self._mapping.keys())

    def shape(self, key: str) -> tuple[int, ...]:
        value = self._mapping[key]
        return tuple(value.shape) if hasattr(value, "shape") else np.shape(value)

    def dtype(self, key: str) -> np.dtype:
        value = self._mapping[key]
        return np.dtype(value.dtype) if hasattr(value, "dtype") else np.asarray(value).dtype

    def resident(self, key: str) -> bool:
        return isinstance(self._mapping[key], np.ndarray)

    def get(self, key: str) -> np.ndarray:
        value = np.asarray(self._mapping[key])
        if value.dtype.hasobject:
            raise RawFormatError(f"{key}: object arrays are not allowed")
        return value

    def chunks(self, key: str, rows: int) -> Iterator[np.ndarray]:
        value = self._mapping[key]
        n = self.shape(key)[0]
        for start in range(0, n, rows):
            yield np.asarray(value[start : start + rows])


MAX_WHOLE_MEMBER_BYTES = DEFAULT_MAX_BYTES // 2  # a member read into memory at once


class NpzSource(Source):
    """A raw ``.npz`` read member by member; 2-D C-ordered members stream row blocks."""

    def __init__(self, path: Path) -> None:
        if path.is_file():
            check_zip_members(path, RawFormatError)
        try:
            self._zip = zipfile.ZipFile(path)
        except FileNotFoundError:
            raise RawFormatError(f"{path.name}: no such file") from None
        except (zipfile.BadZipFile, OSError) as exc:
            raise RawFormatError(f"{path.name}: {not_a_zip(path, exc)}") from None
        self._headers: dict[str, tuple[tuple[int, ...], bool, np.dtype]] = {}
        for info in self._zip.infolist():
            if not info.filename.endswith(".npy"):
                raise RawFormatError(f"{info.filename}: unexpected member (only .npy arrays)")
            key = info.filename[:-4]
            with self._zip.open(info) as f:
                self._headers[key] = read_header(key, f)

    def __enter__(self) -> NpzSource:  # noqa: PYI034
        return self

    def __exit__(self, *exc: object) -> None:
        self._zip.close()

    def keys(self) -> list[str]:
        return list(self._headers)

    def shape(self, key: str) -> tuple[int, ...]:
        return self._headers[key][0]

    def dtype(self, key: str) -> np.dtype:
        return self._headers[key][2]

    def fortran(self, key: str) -> bool:
        return self._headers[key][1]

    def get(self, key: str) -> np.ndarray:
        shape, _, dtype = self._headers[key]
        declared = int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
        if declared > MAX_WHOLE_MEMBER_BYTES:  # streamed members never come here in C order
            raise RawFormatError(
                f"{key}: declares {declared} bytes, more than the {MAX_WHOLE_MEMBER_BYTES} read "
                "whole (write signals in C order so they stream)"
            )
        with self._zip.open(key + ".npy") as f:
            try:
                return np.lib.format.read_array(f, allow_pickle=False)
            except _READ_ERRORS as exc:
                raise RawFormatError(f"{key}: unreadable array: {exc}") from None

    def chunks(self, key: str, rows: int) -> Iterator[np.ndarray]:
        shape, fortran, dtype = self._headers[key]
        if fortran and len(shape) > 1 and shape[1] > 1:
            whole = self.get(key)  # column-major: rows are not contiguous in the file
            for start in range(0, shape[0], rows):
                yield whole[start : start + rows]
            return
        row_bytes = int(np.prod(shape[1:], dtype=np.int64)) * dtype.itemsize
        with self._zip.open(key + ".npy") as f:
            read_header(key, f)
            for start in range(0, shape[0], rows):
                n = min(rows, shape[0] - start)
                data = f.read(n * row_bytes)
                if len(data) != n * row_bytes:
                    raise RawFormatError(f"{key}: file ends early (truncated array)")
                yield np.frombuffer(data, dtype=dtype).reshape((n, *shape[1:]))


def read_header(key: str, f: Any) -> tuple[tuple[int, ...], bool, np.dtype]:
    try:
        version = np.lib.format.read_magic(f)
        if version == (1, 0):
            shape, fortran, dtype = np.lib.format.read_array_header_1_0(f)
        else:
            shape, fortran, dtype = np.lib.format.read_array_header_2_0(f)
    except _READ_ERRORS as exc:
        raise RawFormatError(f"{key}: unreadable array header: {exc}") from None
    if dtype.hasobject:
        raise RawFormatError(f"{key}: pickled object arrays are not allowed")
    return tuple(int(s) for s in shape), bool(fortran), dtype


# -- reading values -------------------------------------------------------------------------
def signal_shape(src: Source, key: str) -> tuple[int, int]:
    shape, dtype = src.shape(key), src.dtype(key)
    if len(shape) != 2 or shape[1] < 1:
        raise RawFormatError(f"{key}: expected shape (n_samples, channels), got {shape}")
    if dtype.kind not in "fiu":
        raise RawFormatError(f"{key}: expected a numeric array, got dtype {dtype}")
    return int(shape[0]), int(shape[1])


def matrix_shape(src: Source, key: str) -> tuple[int, int]:
    """A 2-D numeric member's declared shape (its header), checked before it is read."""
    shape, dtype = src.shape(key), src.dtype(key)
    if len(shape) != 2:
        raise RawFormatError(f"{key}: expected a 2-D array, got shape {tuple(shape)}")
    if dtype.kind not in "fiu":
        raise RawFormatError(f"{key}: expected a numeric array, got dtype {dtype}")
    return int(shape[0]), int(shape[1])


def read_matrix(src: Source, key: str) -> np.ndarray:
    value = src.get(key)
    if value.ndim != 2:
        raise RawFormatError(f"{key}: expected a 2-D array, got shape {value.shape}")
    if value.dtype.kind not in "fiu":
        raise RawFormatError(f"{key}: expected a numeric array, got dtype {value.dtype}")
    value = value.astype(np.float64)
    if not np.isfinite(value).all():
        raise RawFormatError(f"{key}: contains non-finite values")
    return value


def read_vector(src: Source, key: str) -> np.ndarray:
    value = src.get(key)
    if value.ndim != 1:
        raise RawFormatError(f"{key}: expected a 1-D array, got shape {value.shape}")
    if value.size and value.dtype.kind not in "fiu":
        raise RawFormatError(f"{key}: expected numbers, got dtype {value.dtype}")
    return value


def read_scalar(src: Source, key: str) -> float:
    if int(np.prod(src.shape(key), dtype=np.int64)) != 1:  # never read a big "scalar"
        raise RawFormatError(f"{key}: expected a number, got {src.dtype(key)} of shape "
                             f"{tuple(src.shape(key))}")
    value = src.get(key)
    if value.shape != () or value.dtype.kind not in "fiu":
        raise RawFormatError(f"{key}: expected a number, got {value.dtype} of shape {value.shape}")
    return float(value)


def read_rate(src: Source, key: str) -> float:
    if key not in src.keys():  # noqa: SIM118
        raise RawFormatError(f"{key}: missing key")
    rate = read_scalar(src, key)
    if not np.isfinite(rate) or rate <= 0:
        raise RawFormatError(f"{key}: expected a positive finite number, got {rate}")
    return rate


def read_integer(src: Source, key: str) -> int:
    if key not in src.keys():  # noqa: SIM118
        raise RawFormatError(f"{key}: missing key")
    value = read_scalar(src, key)
    if value != int(value) or value < 1:
        raise RawFormatError(f"{key}: expected a positive integer, got {value}")
    return int(value)


def read_strings(src: Source, key: str) -> tuple[str, ...]:
    value = src.get(key)
    if value.ndim != 1 or (value.size and value.dtype.kind != "U"):
        raise RawFormatError(
            f"{key}: expected a 1-D array of strings, got {value.dtype} {value.shape}"
        )
    return tuple(str(s) for s in value)


def read_meta(src: Source) -> dict[str, Any]:
    value = src.get("meta")
    if value.shape != () or value.dtype.kind != "U":
        raise RawFormatError("meta: expected a scalar JSON string")
    meta = parse_meta(str(value), RawFormatError)
    if not isinstance(meta, dict):
        raise RawFormatError("meta: expected a JSON object")
    return meta
