"""Training sessions: the data model, file format 1 and its validation.

A session is what the participant produced while mimicking cued hand movements: feature
samples (firing rates, EMG MAV) at ``rate_hz`` beside the cued kinematics, cut into trials.
See ``docs/design.md``, "Training session file (format 1)", and ``docs/formats.md``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from .files import write_atomic
from .movements import DOF_NAMES, movement_label

__all__ = [
    "CHANNEL_KINDS", "DOF_NAMES", "MemoryPlan", "Session", "SessionError", "TooLarge",
    "check_trainable", "load_session", "store_uncompressed",
]

CHANNEL_KINDS: tuple[str, ...] = ("neural", "emg")
RATE_HZ = 30.0  # the feature rate of sessions and of the live loop (docs/design.md)
FORMAT_VERSION = 1
DEFAULT_MAX_BYTES = 2 * 1024**3  # decompressed arrays; a standard session is ~75 MB
# What one import (or load) may allocate, derived arrays included (docs/formats.md, "Memory
# budget"): the arrays as read, their float64 copies, Python strings, computed features.
DEFAULT_MEMORY_BYTES = 2 * 1024**3
MAX_NAME_CHARS = 1024  # one channel name, DOF name, movement label or channel kind
MAX_META_CHARS = 1024**2  # the meta JSON text
# Python's cost of one short str in a tuple (object header, characters, the tuple's slot),
# beyond its characters: what a (C,) string array becomes in a Session.
PY_STR_BYTES = 64
CHUNK_ELEMENTS = 2 * 1024**2  # elements checked at once (16 MiB of float64)
REQUIRED_KEYS = ("features", "kinematics", "rate_hz", "trial_bounds", "channel_kinds", "dof_names")
OPTIONAL_KEYS = ("channel_names", "trial_movements", "meta", "format")


class SessionError(ValueError):
    """A session (file or arrays) is malformed; the message names the key and the problem."""


class TooLarge(SessionError):
    """What a file declares would need more memory than the budget allows (the API answers
    413); the message names the key and the sizes."""


def human_bytes(n: float) -> str:
    """``1.5 GiB``, ``320 MiB``, ``12 KiB``, ``7 bytes``."""
    for unit, size in (("GiB", 1024**3), ("MiB", 1024**2), ("KiB", 1024)):
        if abs(n) >= size:
            return f"{n / size:.1f} {unit}"
    return f"{int(n)} bytes"


class MemoryPlan:
    """What an import will allocate, item by item, added up before anything is allocated;
    :meth:`check` refuses a plan beyond the budget with :class:`TooLarge`, naming the largest
    item's key. The sum is an upper bound of the peak (items that never coexist are counted
    together)."""

    def __init__(self, budget: int | None, where: str = ""):
        self.budget = budget
        self.where = where
        self.items: list[tuple[str, int, str]] = []

    def add(self, key: str, nbytes: int, what: str) -> None:
        self.items.append((key, max(int(nbytes), 0), what))

    @property
    def total(self) -> int:
        return sum(n for _, n, _ in self.items)

    def check(self) -> None:
        if self.budget is None or self.total <= self.budget:
            return
        key, n, what = max(self.items, key=lambda item: item[1])
        where = f"{self.where}: " if self.where else ""
        raise TooLarge(
            f"{where}{key}: the import would allocate {human_bytes(self.total)} "
            f"({self.total} bytes), {human_bytes(n)} of it for {what}, more than the "
            f"{human_bytes(self.budget)} memory budget (docs/formats.md, \"Memory budget\")"
        )


@dataclasses.dataclass(frozen=True, eq=False)
class Session:
    """One training session.

    Attributes:
        features: (T, C) float64 feature samples.
        kinematics: (T, D) float64 cue in [-1, 1].
        rate_hz: sample rate of both, normally 30.
        trial_bounds: (N, 2) int64 ``[start, stop)`` of each trial's cue window.
        channel_kinds: (C,) ``"neural"`` or ``"emg"``.
        dof_names: (D,) names from :data:`DOF_NAMES`.
        channel_names: (C,) names, or None.
        trial_movements: (N,) labels, or None (then derived from the cue's signs).
        meta: JSON-able dict (participant, date, notes, generator settings).
    """

    features: np.ndarray
    kinematics: np.ndarray
    rate_hz: float
    trial_bounds: np.ndarray
    channel_kinds: tuple[str, ...]
    dof_names: tuple[str, ...]
    channel_names: tuple[str, ...] | None = None
    trial_movements: tuple[str, ...] | None = None
    meta: dict[str, Any] = dataclasses.field(default_factory=dict)

    def __post_init__(self) -> None:
        set_ = lambda name, value: object.__setattr__(self, name, value)
        set_("features", _float_matrix("features", self.features))
        set_("kinematics", _float_matrix("kinematics", self.kinematics))
        set_("rate_hz", _rate("rate_hz", self.rate_hz))
        set_("trial_bounds", _int_matrix("trial_bounds", self.trial_bounds))
        set_("channel_kinds", _strings("channel_kinds", self.channel_kinds))
        set_("dof_names", _strings("dof_names", self.dof_names))
        if self.channel_names is not None:
            set_("channel_names", _strings("channel_names", self.channel_names))
        if self.trial_movements is not None:
            set_("trial_movements", _strings("trial_movements", self.trial_movements))
        if not isinstance(self.meta, dict):
            raise SessionError(f"meta: expected a JSON object, got {type(self.meta).__name__}")
        try:  # it travels as JSON (file, API): strict JSON, no NaN or Infinity
            text = json.dumps(self.meta, allow_nan=False)
        except (TypeError, ValueError, RecursionError) as exc:
            raise SessionError(f"meta: not storable as JSON ({exc})") from None
        if len(text) > MAX_META_CHARS:
            raise SessionError(f"meta: {len(text)} characters of JSON, more than the "
                               f"{MAX_META_CHARS} allowed")
        _validate(self)
        self.features.flags.writeable = False
        self.kinematics.flags.writeable = False
        self.trial_bounds.flags.writeable = False

    # -- sizes ------------------------------------------------------------------------------
    @property
    def n_samples(self) -> int:
        return self.features.shape[0]

    @property
    def n_channels(self) -> int:
        return self.features.shape[1]

    @property
    def n_dofs(self) -> int:
        return self.kinematics.shape[1]

    @property
    def n_trials(self) -> int:
        return self.trial_bounds.shape[0]

    @property
    def duration_s(self) -> float:
        return self.n_samples / self.rate_hz

    def fingerprint(self) -> str:
        """A short digest that tells this recording from another (its shape, rate, trial
        bounds, cue and every 16th feature row): a decoder remembers the session it trained
        on, so that scoring its "test trials" on another session is caught. Milliseconds."""
        digest = hashlib.blake2b(digest_size=12)
        digest.update(json.dumps([self.features.shape, self.rate_hz]).encode())
        for array in (self.trial_bounds, self.kinematics):
            digest.update(np.ascontiguousarray(array).data)
        strided = self.features[::16]  # hashed in row blocks: the same bytes, no big copy
        step = max(1, CHUNK_ELEMENTS // max(1, self.n_channels))
        for start in range(0, len(strided), step):
            digest.update(np.ascontiguousarray(strided[start : start + step]).data)
        return digest.hexdigest()

    def channel_counts(self) -> dict[str, int]:
        """Number of channels of each kind, e.g. ``{"neural": 192, "emg": 528}``."""
        kinds = np.asarray(self.channel_kinds)
        return {kind: int(np.sum(kinds == kind)) for kind in CHANNEL_KINDS}

    # -- derived views ----------------------------------------------------------------------
    def segments(self) -> np.ndarray:
        """(N, 2) sample ranges that partition the session, one per trial.

        Trial i owns its cue window and half the rest on each side (docs/design.md, "Trial
        segments"): from the midpoint between the previous stop and its start to the midpoint
        between its stop and the next start; the first from 0, the last to the end.
        """
        bounds = self.trial_bounds
        n = len(bounds)
        segments = np.empty((n, 2), dtype=np.int64)
        if n == 0:
            return segments
        mids = (bounds[:-1, 1] + bounds[1:, 0]) // 2
        segments[0, 0] = 0
        segments[1:, 0] = mids
        segments[:-1, 1] = mids
        segments[-1, 1] = self.n_samples
        return segments

    def intended(self) -> np.ndarray:
        """(N, D) bool: DOF d is intended in trial i when the cue moves it in the window."""
        out = np.zeros((self.n_trials, self.n_dofs), dtype=bool)
        for i, (start, stop) in enumerate(self.trial_bounds):
            out[i] = np.any(self.kinematics[start:stop] != 0.0, axis=0)
        return out

    def movements(self) -> tuple[str, ...]:
        """Movement label per trial: ``trial_movements`` or one derived from the cue's signs."""
        if self.trial_movements is not None:
            return self.trial_movements
        labels = []
        for start, stop in self.trial_bounds:
            window = self.kinematics[start:stop]
            peak = window[np.argmax(np.abs(window), axis=0), np.arange(self.n_dofs)]
            labels.append(movement_label(peak, self.dof_names))
        return tuple(labels)

    def aligned(self, lag: int) -> Session:
        """The lag-aligned session: kinematics delayed by ``lag`` samples (the first at rest),
        trial bounds moved by +lag and clipped to T. Features are shared, not copied."""
        lag = int(lag)
        if lag < 0 or lag >= self.n_samples:
            raise SessionError(f"lag: {lag} samples is outside [0, {self.n_samples})")
        if lag == 0:
            return self
        kinematics = np.zeros_like(self.kinematics)
        kinematics[lag:] = self.kinematics[: self.n_samples - lag]
        bounds = np.minimum(self.trial_bounds + lag, self.n_samples)
        keep = bounds[:, 1] > bounds[:, 0]
        movements = self.movements()
        return dataclasses.replace(
            self,
            kinematics=kinematics,
            trial_bounds=bounds[keep],
            trial_movements=tuple(m for m, k in zip(movements, keep) if k),
            meta={**self.meta, "lag_samples": lag},
        )

    # -- file format 1 ----------------------------------------------------------------------
    def save(self, path: str | os.PathLike[str], *, compact: bool = False) -> None:
        """Write format 1 (``.npz``, no pickles) atomically: temporary name, then rename.

        ``compact``: store ``features`` in the smallest dtype that holds every value exactly
        (whole numbers as int8 ... int32, else float32 when every value is a float32, else
        float64), written in row blocks: an import of integer features does not grow eightfold
        on the way to the store, and loading gives the same float64 session (and the same
        fingerprint). Uncompressed either way, so the store can map the arrays."""
        path = Path(path)
        if compact:
            self._save_compact(path)
            return
        small = self._small_arrays()
        arrays = {"format": small.pop("format"), "features": self.features, **small}
        write_atomic(path, lambda f: np.savez(f, **arrays))

    def _small_arrays(self) -> dict[str, np.ndarray]:
        arrays: dict[str, np.ndarray] = {
            "format": np.asarray(FORMAT_VERSION, dtype=np.int64),
            "kinematics": self.kinematics,
            "rate_hz": np.asarray(self.rate_hz, dtype=np.float64),
            "trial_bounds": self.trial_bounds,
            "channel_kinds": np.asarray(self.channel_kinds, dtype=str),
            "dof_names": np.asarray(self.dof_names, dtype=str),
            "meta": np.asarray(json.dumps(self.meta)),
        }
        if self.channel_names is not None:
            arrays["channel_names"] = np.asarray(self.channel_names, dtype=str)
        if self.trial_movements is not None:
            arrays["trial_movements"] = np.asarray(self.trial_movements, dtype=str)
        return arrays

    def _save_compact(self, path: Path) -> None:
        dtype = compact_dtype(self.features)
        features = self.features
        step = max(1, CHUNK_ELEMENTS // max(1, self.n_channels))

        def write(f: Any) -> None:
            with zipfile.ZipFile(f, "w", zipfile.ZIP_STORED, allowZip64=True) as archive:
                with archive.open("features.npy", "w", force_zip64=True) as member:
                    np.lib.format.write_array_header_1_0(member, {
                        "descr": np.lib.format.dtype_to_descr(dtype), "fortran_order": False,
                        "shape": features.shape})
                    for start in range(0, len(features), step):
                        member.write(features[start : start + step].astype(dtype).tobytes())
                for key, value in self._small_arrays().items():
                    with archive.open(f"{key}.npy", "w", force_zip64=True) as member:
                        np.lib.format.write_array(member, np.asanyarray(value),
                                                  allow_pickle=False)

        write_atomic(path, write)


def compact_dtype(features: np.ndarray) -> np.dtype:
    """The smallest dtype that holds every value of ``features`` exactly (see
    :meth:`Session.save`), found in row blocks."""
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
    import shutil

    with zipfile.ZipFile(src) as archive:
        def write(f: Any) -> None:
            with zipfile.ZipFile(f, "w", zipfile.ZIP_STORED, allowZip64=True) as out:
                for info in archive.infolist():
                    with archive.open(info) as r, out.open(info.filename, "w",
                                                           force_zip64=True) as w:
                        shutil.copyfileobj(r, w, 16 * 1024**2)

        write_atomic(dst, write)


def check_trainable(session: Session) -> None:
    """Refuse a session that cannot train a decoder (docs/formats.md, "What the loader
    checks"): no DOFs, no channels, no trials, or a movement with a single trial (the split
    puts one half of every movement's trials into training and needs two). Uploads are
    checked so; the library's :class:`Session` accepts these for other uses.

    Raises:
        SessionError: naming the key and the reason.
    """
    if session.n_dofs == 0:
        raise SessionError("dof_names: the session has no DOFs (kinematics has 0 columns), so "
                           "there is nothing to decode")
    if session.n_channels == 0:
        raise SessionError("features: the session has no channels (0 columns)")
    if session.n_trials == 0:
        raise SessionError("trial_bounds: the session has no trials")
    labels = session.movements()
    trials: dict[str, list[int]] = {}
    for i, label in enumerate(labels):
        trials.setdefault(label, []).append(i)
    single = [(label, idx[0]) for label, idx in trials.items() if len(idx) == 1]
    if single:
        key = "trial_movements" if session.trial_movements is not None else (
            "trial_movements (derived from the cue's signs)")
        shown = ", ".join(f"{label!r} (trial {i})" for label, i in single[:5])
        more = f" and {len(single) - 5} more" if len(single) > 5 else ""
        raise SessionError(
            f"{key}: {len(single)} of {len(trials)} movements have a single trial: "
            f"{shown}{more}; training needs at least 2 trials of every movement (half of "
            "each movement's trials train the decoder, the rest test it)"
        )


def load_session(path: str | os.PathLike[str], *, max_bytes: int = DEFAULT_MAX_BYTES,
                 memory_bytes: int | None = DEFAULT_MEMORY_BYTES) -> Session:
    """Read and validate a format-1 session file.

    Every array's declared size is checked against ``max_bytes`` (in total) from the zip
    directory and the ``.npy`` headers before any array is read, so a zip bomb or a huge
    declared shape is refused without touching memory; then what loading will allocate (the
    arrays, float64 copies of other dtypes, Python strings) against ``memory_bytes``
    (:class:`TooLarge`; None: no budget). Raises :class:`SessionError`.
    """
    path = Path(path)
    if path.is_file():
        check_zip_members(path)
    try:
        archive = zipfile.ZipFile(path)
    except FileNotFoundError:
        raise SessionError(f"{path.name}: no such file") from None
    except (zipfile.BadZipFile, OSError) as exc:
        raise SessionError(f"{path.name}: {not_a_zip(path, exc)}") from None
    with archive:
        return Session(**_read_arrays(archive, max_bytes, memory_bytes))


MAX_ZIP_MEMBERS = 64  # a session has 10 keys, a raw session 15


def zip_members(path: str | os.PathLike[str]) -> int | None:
    """How many members the zip at ``path`` declares in its end-of-central-directory record
    (zip64 too), read before :class:`zipfile.ZipFile` builds an object per member; None when
    there is no such record (not a zip, or one cut short)."""
    import struct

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


def _read_arrays(archive: zipfile.ZipFile, max_bytes: int,
                 memory_bytes: int | None = DEFAULT_MEMORY_BYTES) -> dict[str, Any]:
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
        except Exception as exc:  # a corrupt header is the file's fault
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
        except Exception as exc:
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


def plan_format1(shapes: dict[str, tuple[tuple[int, ...], np.dtype]],
                 memory_bytes: int | None, where: str = "", *, read: bool = True,
                 c_order: bool = False) -> MemoryPlan:
    """What reading and validating format-1 arrays of these ``(shape, dtype)`` allocates: the
    arrays as read, float64 copies of ``features`` / ``kinematics`` of another dtype (an int
    array grows up to eightfold here), the int64 copy of ``trial_bounds`` and a Python str per
    string entry. String entries longer than :data:`MAX_NAME_CHARS` (and ``meta`` longer than
    :data:`MAX_META_CHARS`) are refused here, before anything is read. ``read=False``: the
    arrays are in memory already (only the copies count); ``c_order``: they are not C-ordered
    (a MATLAB matrix), so even float64 ones are copied."""
    plan = MemoryPlan(memory_bytes, where)
    for key, (shape, dtype) in shapes.items():
        n = int(np.prod(shape, dtype=np.int64))
        if read:
            plan.add(key, n * dtype.itemsize, f"the {key} array as read ({shape}, {dtype})")
        chars = dtype.itemsize // 4 if dtype.kind == "U" else 0
        if key == "meta":
            if chars > MAX_META_CHARS:
                raise SessionError(f"meta: a JSON string of {chars} characters declared, more "
                                   f"than the {MAX_META_CHARS} allowed")
            plan.add(key, 16 * n * chars, "the parsed meta JSON")
        elif dtype.kind == "U":
            if chars > MAX_NAME_CHARS:
                raise SessionError(f"{key}: strings of up to {chars} characters declared, more "
                                   f"than the {MAX_NAME_CHARS} allowed")
            plan.add(key, n * (PY_STR_BYTES + chars), f"{n} Python strings")
        elif key in ("features", "kinematics") and (dtype != np.float64 or c_order):
            plan.add(key, 8 * n, f"the float64 copy of the {dtype} {key} {shape}")
        elif key == "trial_bounds":
            plan.add(key, 8 * n, "the int64 copy of trial_bounds")
    return plan


# -- validation ---------------------------------------------------------------------------
def _float_matrix(key: str, value: Any) -> np.ndarray:
    array = np.asarray(value)
    if array.ndim != 2:
        raise SessionError(f"{key}: expected a 2-D array, got {array.ndim}-D shape {array.shape}")
    if array.dtype.kind not in "fiu" or array.dtype.kind == "b":
        raise SessionError(f"{key}: expected a float array, got dtype {array.dtype}")
    if not (array.dtype == np.float64 and array.flags.c_contiguous and not array.flags.writeable):
        array = np.array(array, dtype=np.float64, copy=True, order="C")  # own a private copy
    count, first = _count_where(array, lambda block: ~np.isfinite(block))
    if count:
        raise SessionError(
            f"{key}: {count} non-finite values (NaN or inf), the first at index {first}"
        )
    return array


def _count_where(array: np.ndarray, test: Any) -> tuple[int, tuple[int, ...] | None]:
    """How many elements of the 2-D ``array`` pass ``test`` (a boolean mask of a row block)
    and the index of the first, in row blocks: no mask of the whole array."""
    step = max(1, CHUNK_ELEMENTS // max(1, array.shape[1]))
    count, first = 0, None
    for start in range(0, len(array), step):
        mask = test(array[start : start + step])
        n = int(np.count_nonzero(mask))
        if n:
            if first is None:
                row, col = np.argwhere(mask)[0]
                first = (int(row) + start, int(col))
            count += n
    return count, first


def _int_matrix(key: str, value: Any) -> np.ndarray:
    array = np.asarray(value)
    if array.ndim != 2 or array.shape[1] != 2:
        raise SessionError(f"{key}: expected shape (N, 2), got {array.shape}")
    if array.dtype.kind not in "iu":
        raise SessionError(f"{key}: expected an integer array, got dtype {array.dtype}")
    return np.array(array, dtype=np.int64, copy=True)


def _rate(key: str, value: Any) -> float:
    array = np.asarray(value)
    if array.shape != ():
        raise SessionError(f"{key}: expected a scalar, got shape {array.shape}")
    if array.dtype.kind not in "fiu":
        raise SessionError(f"{key}: expected a number, got dtype {array.dtype}")
    rate = float(array)
    if not np.isfinite(rate) or rate <= 0:
        raise SessionError(f"{key}: expected a positive finite rate, got {rate}")
    return rate


def _strings(key: str, value: Any) -> tuple[str, ...]:
    array = np.asarray(value)
    if array.ndim != 1:
        raise SessionError(f"{key}: expected a 1-D array of strings, got shape {array.shape}")
    if array.size and array.dtype.kind not in "U":
        raise SessionError(f"{key}: expected strings, got dtype {array.dtype}")
    if array.size and array.dtype.itemsize // 4 > MAX_NAME_CHARS:
        longest = max(range(array.size), key=lambda i: len(array[i]))
        if len(array[longest]) > MAX_NAME_CHARS:
            raise SessionError(f"{key}: entry {longest} has {len(array[longest])} characters, "
                               f"more than the {MAX_NAME_CHARS} allowed")
    return tuple(str(s) for s in array)


def _validate(s: Session) -> None:
    t, c = s.features.shape
    if t == 0 or c == 0:
        raise SessionError(f"features: empty array of shape {s.features.shape}")
    if s.kinematics.shape[0] != t:
        raise SessionError(
            f"kinematics: {s.kinematics.shape[0]} samples but features has {t} (length mismatch)"
        )
    count, first = _count_where(s.kinematics, lambda block: np.abs(block) > 1.0)
    if count:
        raise SessionError(
            f"kinematics: {count} values outside [-1, 1], the first at index {first}"
        )
    if len(s.channel_kinds) != c:
        raise SessionError(f"channel_kinds: {len(s.channel_kinds)} entries for {c} feature columns")
    unknown = sorted(set(s.channel_kinds) - set(CHANNEL_KINDS))
    if unknown:
        raise SessionError(f"channel_kinds: unknown kind {unknown[0]!r} (expected neural or emg)")
    d = s.kinematics.shape[1]
    if len(s.dof_names) != d:
        raise SessionError(f"dof_names: {len(s.dof_names)} names for {d} kinematics columns")
    for name in s.dof_names:
        if name not in DOF_NAMES:
            raise SessionError(f"dof_names: unknown DOF {name!r} (expected one of {DOF_NAMES})")
    if len(set(s.dof_names)) != d:
        repeated = next(n for n in s.dof_names if s.dof_names.count(n) > 1)
        raise SessionError(f"dof_names: DOF {repeated!r} is repeated")
    if s.channel_names is not None and len(s.channel_names) != c:
        raise SessionError(f"channel_names: {len(s.channel_names)} names for {c} feature columns")
    bounds = s.trial_bounds
    if len(bounds) == 0:
        raise SessionError("trial_bounds: no trials")
    empty = np.flatnonzero(bounds[:, 1] <= bounds[:, 0])
    if empty.size:
        i = int(empty[0])
        raise SessionError(f"trial_bounds: trial {i} is empty ([{bounds[i, 0]}, {bounds[i, 1]}))")
    outside = np.flatnonzero((bounds[:, 0] < 0) | (bounds[:, 1] > t))
    if outside.size:
        i = int(outside[0])
        raise SessionError(
            f"trial_bounds: trial {i} [{bounds[i, 0]}, {bounds[i, 1]}) is out of range [0, {t}]"
        )
    unsorted = np.flatnonzero(np.diff(bounds[:, 0]) < 0)
    if unsorted.size:
        raise SessionError(f"trial_bounds: not sorted (trial {int(unsorted[0]) + 1} starts earlier)")
    overlap = np.flatnonzero(bounds[1:, 0] < bounds[:-1, 1])
    if overlap.size:
        i = int(overlap[0])
        raise SessionError(f"trial_bounds: trials {i} and {i + 1} overlap")
    if s.trial_movements is not None and len(s.trial_movements) != len(bounds):
        raise SessionError(
            f"trial_movements: {len(s.trial_movements)} labels for {len(bounds)} trials"
        )
