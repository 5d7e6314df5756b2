"""Importers: the files people have -> training sessions.

:func:`import_file` dispatches on a format name (:data:`FORMATS`):

- ``"raw"``: a raw session ``.npz`` (:mod:`handtune.features.raw`), turned into 30 Hz features.
- ``"mat"``: a MATLAB ``.mat`` holding either the keys of format 1 (``features``,
  ``kinematics``, ``rate_hz``, ``trial_bounds``, ``channel_kinds``, ``dof_names`` and the
  optional ones; ``trial_bounds`` 0-based ``[start, stop)`` sample indices, as in the ``.npz``)
  or the keys of the raw format (``emg``, ``neural``, ``spike_times``, ...). Version 5 files
  are read by :func:`scipy.io.loadmat`; version 7.3 (HDF5) files by h5py, MATLAB's
  column-major layout undone (a MATLAB ``N x 32`` matrix is an ``(N, 32)`` array) and large raw
  signals read in row chunks. Strings may be char matrices or cell arrays of char; ``meta`` is a
  JSON string.
- ``"ninapro"``: a NinaPro DB1/DB2 exercise file (:func:`import_ninapro`).

Every importer returns a validated :class:`~handtune.session.Session` or raises
:class:`ImportFormatError` (a :class:`~handtune.session.SessionError`) naming the key.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import scipy.io
import scipy.signal

from handtune import mat5
from handtune.features import emg_feature_names, emg_features, raw_to_session
from handtune.features.framing import FRAME_RATE_HZ, FrameSchedule
from handtune.features.raw import RAW_KEYS, RawFormatError
from handtune.session import (
    DEFAULT_MAX_BYTES,
    DEFAULT_MEMORY_BYTES,
    DOF_NAMES,
    MAX_NAME_CHARS,
    OPTIONAL_KEYS,
    PY_STR_BYTES,
    REQUIRED_KEYS,
    MemoryPlan,
    Session,
    SessionError,
    TooLarge,
    plan_format1,
)

FORMATS = ("mat", "ninapro", "raw")
Progress = Callable[[float], Any]

NINAPRO_CITATION = (
    "Atzori M. et al., Electromyography data for non-invasive naturally-controlled robotic "
    "hand prostheses, Scientific Data 1:140053 (2014)"
)
# NinaPro DB1 exercise 1 restimulus code -> (label, {DOF: cue}); ../shared/data/ninapro-db1/
# README.md. Codes 5-8 (ring, little) move no DOF of this hand: their trials keep an all-zero
# cue, i.e. every DOF is unintended there -- still useful for scoring unintended movement.
NINAPRO_DB1_E1: dict[int, tuple[str, dict[str, float]]] = {
    1: ("index_flex+", {"index_flex": 1.0}),
    2: ("index_flex-", {"index_flex": -1.0}),
    3: ("middle_flex+", {"middle_flex": 1.0}),
    4: ("middle_flex-", {"middle_flex": -1.0}),
    5: ("ring_flex+", {}),
    6: ("ring_flex-", {}),
    7: ("little_flex+", {}),
    8: ("little_flex-", {}),
    9: ("thumb_abd-", {"thumb_abd": -1.0}),
    10: ("thumb_abd+", {"thumb_abd": 1.0}),
    11: ("thumb_flex+", {"thumb_flex": 1.0}),
    12: ("thumb_flex-", {"thumb_flex": -1.0}),
}

_STRING_KEYS = {"channel_kinds", "dof_names", "channel_names", "trial_movements"}
_SCALAR_KEYS = {
    "rate_hz",
    "format",
    "emg_rate_hz",
    "neural_rate_hz",
    "kinematics_rate_hz",
    "neural_electrodes",
    "duration_s",
}
_VECTOR_KEYS = {"spike_times", "spike_electrodes"}
_LAZY_KEYS = {"emg", "neural"}  # raw signals: row-sliced on demand, never loaded whole


MAX_MAT_BYTES = DEFAULT_MAX_BYTES  # variables read whole, as their file declares them

# what scipy.io.loadmat raises on files that are not MATLAB v5 (some straight from its parser)
_MAT_ERRORS = (
    scipy.io.matlab.MatReadError,
    ValueError,
    OSError,
    EOFError,
    IndexError,
    KeyError,
    TypeError,
    NotImplementedError,
)


class ImportFormatError(SessionError):
    """A file to import is malformed; the message names the file, the key and the problem."""


def import_file(
    format: str, path: str | os.PathLike[str], progress: Progress | None = None, *,
    memory_bytes: int | None = DEFAULT_MEMORY_BYTES, stream_bytes: int | None = None,
) -> Session:
    """Import ``path`` as ``format`` (one of :data:`FORMATS`). ``memory_bytes`` bounds what the
    import allocates, ``stream_bytes`` the raw signal streamed through the filters
    (docs/formats.md, "Memory budget"): beyond them :class:`~handtune.session.TooLarge`."""
    limits = {"memory_bytes": memory_bytes, "stream_bytes": stream_bytes}
    if format == "raw":
        return raw_to_session(path, progress, **limits)
    if format == "mat":
        return import_mat(path, progress, **limits)
    if format == "ninapro":
        session = import_ninapro(path, memory_bytes=memory_bytes)
        if progress is not None:
            progress(1.0)
        return session
    raise ImportFormatError(f"format: unknown format {format!r} (expected one of {FORMATS})")


# -- MATLAB ---------------------------------------------------------------------------------
FORMAT1_KEYS = frozenset(REQUIRED_KEYS + OPTIONAL_KEYS)


def _mat_keys(path: Path, names: list[str]) -> set[str]:
    """The variables :func:`import_mat` reads: refuses unknown names before reading any."""
    keys = set(names)
    if "features" in keys:
        unknown = sorted(keys - FORMAT1_KEYS)
        if unknown:
            raise ImportFormatError(f"{path.name}: {unknown[0]}: unknown key for format 1")
    elif keys & set(RAW_KEYS):
        unknown = sorted(keys - set(RAW_KEYS))
        if unknown:
            raise RawFormatError(
                f"{unknown[0]}: unknown key (expected some of {', '.join(RAW_KEYS)})")
    else:
        raise ImportFormatError(
            f"{path.name}: neither format-1 keys (features, ...) nor raw keys (emg, neural, ...)"
        )
    return keys


def import_mat(path: str | os.PathLike[str], progress: Progress | None = None, *,
               memory_bytes: int | None = DEFAULT_MEMORY_BYTES,
               stream_bytes: int | None = None) -> Session:
    """A MATLAB ``.mat`` (v5 or v7.3) with format-1 or raw-format keys -> Session.

    What the file declares is checked against ``memory_bytes`` before anything is read
    (docs/formats.md, "Memory budget"); raw signals against ``stream_bytes``."""
    path = Path(path)
    with _mat_variables(path, lambda names: _mat_keys(path, names), memory_bytes) as (
            variables, plan):
        if "features" in variables:
            shapes = {key: _eventual(value) for key, value in variables.items()}
            for key, n, what in plan_format1(shapes, None, read=False, c_order=True).items:
                plan.add(key, n, what)
            plan.check()
        values = {key: _normalise(path, key, value) for key, value in variables.items()}
        if "features" in values:
            values.pop("format", None)
            if "meta" in values:
                values["meta"] = _json_object(path, values["meta"])
            if "trial_bounds" in values:
                values["trial_bounds"] = _integral(path, "trial_bounds", values["trial_bounds"])
            missing = [k for k in REQUIRED_KEYS if k not in values]
            if missing:
                raise ImportFormatError(f"{path.name}: {missing[0]}: missing key")
            session = Session(**values)
            if progress is not None:
                progress(1.0)
            return session
        left = None if memory_bytes is None else max(memory_bytes - plan.total, 0)
        return raw_to_session(values, progress, memory_bytes=left, stream_bytes=stream_bytes)


def _eventual(value: Any) -> tuple[tuple[int, ...], np.dtype]:
    """The (shape, dtype) a MATLAB variable becomes once normalised (a cell of strings: a
    string array), without reading it."""
    if isinstance(value, np.ndarray) and value.dtype.hasobject:
        longest = max((len(_cell_text(item)) for item in value.ravel()), default=1)
        return (value.size,), np.dtype(f"<U{max(longest, 1)}")
    return tuple(int(n) for n in np.shape(value)), np.dtype(value.dtype)


def _cell_text(item: Any) -> str:
    item = np.asarray(item)
    return str(item.ravel()[0]) if item.size and item.dtype.kind == "U" else ""


_STRING_LIKE = _STRING_KEYS | {"meta"}


@contextmanager
def _mat_variables(
    path: Path, keys: Callable[[list[str]], set[str]], memory_bytes: int | None,
) -> Iterator[tuple[dict[str, Any], MemoryPlan]]:
    """The variables ``keys(names)`` picks from the file's variable names (it may refuse
    names), with the :class:`~handtune.session.MemoryPlan` of reading them, checked: v5
    variables are read whole by ``scipy.io.loadmat``, and what each allocates (a cell's
    entries, char data as 4-byte characters, a compressed variable expanded) is found from
    the file's tags first (:mod:`handtune.mat5`); v7.3 matrices are lazy, row-sliceable views
    (the file stays open meanwhile) and everything but the raw signals is read whole, as the
    HDF5 datasets declare."""
    if not path.is_file():
        raise ImportFormatError(f"{path.name}: no such file")
    if path.stat().st_size == 0:
        raise ImportFormatError(f"{path.name}: empty file (0 bytes)")
    import h5py  # only for v7.3 files; the numeric core never needs it

    plan = MemoryPlan(memory_bytes, path.name)
    if h5py.is_hdf5(path):
        try:
            f = h5py.File(path, "r")
        except OSError as exc:
            raise ImportFormatError(f"{path.name}: not a readable MATLAB v7.3 file: {exc}") from None
        with f:
            # Everything but the raw signals (row-sliced on demand) is read whole: check the
            # sizes the file declares before reading any of it.
            sizes: list[int] = []  # every dataset, also those cell arrays refer to (#refs#)
            f.visititems(lambda name, obj: sizes.append(obj.size * obj.dtype.itemsize)
                         if isinstance(obj, h5py.Dataset) and name not in _LAZY_KEYS else None)
            declared = sum(sizes)
            if declared > MAX_MAT_BYTES:
                raise ImportFormatError(
                    f"{path.name}: variables other than raw signals declare {declared} bytes, "
                    f"more than the {MAX_MAT_BYTES} allowed"
                )
            names = [name for name in f if not name.startswith("#")]  # '#refs#': internals
            wanted = keys(names)
            for name in names:
                if name in wanted:
                    _h5_plan(path, f, name, plan)
            plan.check()
            yield {name: _h5_value(f, f[name], name) for name in names if name in wanted}, plan
        return
    try:
        names, _ = mat5.scan(path, set())
        wanted = keys(names)
        _, found = mat5.scan(path, wanted, memory_bytes, strings=set(_STRING_LIKE))
    except mat5.TooBig as exc:
        raise TooLarge(f"{path.name}: {exc}, more than the memory budget (docs/formats.md, "
                       "\"Memory budget\")") from None
    except mat5.MatError as exc:
        raise ImportFormatError(f"{path.name}: {_mat_problem(exc)}") from None
    for name, var in found.items():
        _check_mat5(path, var)
        plan.add(name, var.memory, f"{name} as read ({var.kind} {var.dims})")
    # Declared sizes first: a compressed v5 file can expand far beyond its size on disk.
    declared = sum(8 * var.size for var in found.values())
    if declared > MAX_MAT_BYTES:
        raise ImportFormatError(
            f"{path.name}: variables declare {declared} bytes, more than the "
            f"{MAX_MAT_BYTES} allowed"
        )
    plan.check()
    if not found:  # loadmat reads every variable when given none
        yield {}, plan
        return
    try:
        data = scipy.io.loadmat(path, squeeze_me=False, chars_as_strings=True,
                                variable_names=sorted(found))
    except _MAT_ERRORS as exc:
        raise ImportFormatError(f"{path.name}: not a readable MATLAB file: {exc}") from None
    yield {key: value for key, value in data.items() if not key.startswith("__")}, plan


def _mat_problem(exc: mat5.MatError) -> str:
    text = str(exc)
    if text.startswith(("not a MATLAB", "empty file")):
        return text
    return f"not a readable MATLAB v5 file: {text}"


def _check_mat5(path: Path, var: mat5.Variable) -> None:
    """A cell array may only hold strings (for the string keys); anything else is refused
    before loadmat reads it."""
    if var.kind != "cell":
        return
    if var.name not in _STRING_LIKE:
        raise ImportFormatError(f"{path.name}: {var.name}: a cell array of {var.size} entries "
                                "(expected a numeric matrix)")
    for i, item in enumerate(var.items):
        if item.size and item.kind != "char":
            raise ImportFormatError(f"{path.name}: {var.name}: cell entry {i} is a {item.kind} "
                                    f"array of {item.dims} (expected a string)")
        if item.size > MAX_NAME_CHARS:
            raise ImportFormatError(f"{path.name}: {var.name}: cell entry {i} holds "
                                    f"{item.size} characters, more than the {MAX_NAME_CHARS} "
                                    "allowed")


def _h5_plan(path: Path, f: Any, name: str, plan: MemoryPlan) -> None:
    """Add what reading v7.3 variable ``name`` allocates to ``plan``: a raw signal is streamed
    (but must be stored, not just declared); a cell's entries are checked to be strings."""
    import h5py

    obj = f[name]
    if isinstance(obj, h5py.Group):
        raise ImportFormatError(f"{name}: MATLAB structs are not supported (save plain arrays)")
    kind = _h5_class(obj)
    size = int(obj.size)
    if name in _LAZY_KEYS:
        if size and obj.id.get_storage_size() == 0:
            raise ImportFormatError(
                f"{path.name}: {name}: declares {tuple(reversed(obj.shape))} "
                f"({size * obj.dtype.itemsize} bytes) but the file stores none of it (a "
                "dataset never written)")
        return
    if kind == "cell":
        if name not in _STRING_LIKE:
            raise ImportFormatError(f"{path.name}: {name}: a cell array of {size} entries "
                                    "(expected a numeric matrix)")
        if size > mat5.MAX_CELL_ITEMS:
            raise ImportFormatError(f"{path.name}: {name}: a cell array of {size} entries, "
                                    f"more than the {mat5.MAX_CELL_ITEMS} allowed")
        plan.add(name, size * (obj.dtype.itemsize + PY_STR_BYTES + 8), f"{name}'s cell entries")
        for i, ref in enumerate(np.asarray(obj[()]).T.ravel()):
            item = f[ref]
            if isinstance(item, h5py.Group) or (item.size and _h5_class(item) != "char"
                                                and not item.attrs.get("MATLAB_empty", 0)):
                what = "struct" if isinstance(item, h5py.Group) else _h5_class(item)
                raise ImportFormatError(f"{path.name}: {name}: cell entry {i} is a {what} "
                                        "array (expected a string)")
            if item.size > MAX_NAME_CHARS:
                raise ImportFormatError(f"{path.name}: {name}: cell entry {i} holds "
                                        f"{item.size} characters, more than the "
                                        f"{MAX_NAME_CHARS} allowed")
            plan.add(name, item.size * (item.dtype.itemsize + 8) + PY_STR_BYTES,
                     f"{name}'s cell entries")
        return
    nbytes = size * obj.dtype.itemsize
    if kind == "char":  # uint16 codes -> one Python str per row -> a string array
        plan.add(name, nbytes + size * 16, f"{name} as read (char {tuple(obj.shape)})")
    else:
        # read whole, transposed to MATLAB's orientation, then a C-ordered float64 copy
        plan.add(name, nbytes + size * 8, f"{name} as read ({kind} {tuple(reversed(obj.shape))})")


def _h5_class(obj: Any) -> str:
    kind = obj.attrs.get("MATLAB_class", b"")
    return kind.decode() if isinstance(kind, bytes) else str(kind)


class _MatlabMatrix:
    """An h5py dataset seen in MATLAB's orientation: ``m[a:b]`` reads rows a..b only."""

    def __init__(self, dataset: Any) -> None:
        self._dataset = dataset
        self.shape = tuple(reversed(dataset.shape))
        self.dtype = dataset.dtype
        self.ndim = len(self.shape)

    def __getitem__(self, rows: slice) -> np.ndarray:
        if self.ndim != 2:
            return np.asarray(self)[rows]
        return np.asarray(self._dataset[:, rows]).T

    def __array__(self, dtype: Any = None, copy: Any = None) -> np.ndarray:
        value = np.asarray(self._dataset[()]).T
        return value if dtype is None else value.astype(dtype)


def _h5_value(f: Any, obj: Any, name: str) -> Any:
    import h5py

    if isinstance(obj, h5py.Group):
        raise ImportFormatError(f"{name}: MATLAB structs are not supported (save plain arrays)")
    kind = _h5_class(obj)
    if obj.attrs.get("MATLAB_empty", 0):
        return np.zeros((0,)) if kind != "char" else np.asarray([], dtype=str)
    if kind == "char":
        codes = np.asarray(obj[()]).T  # MATLAB (rows, length) char matrix
        codes = np.atleast_2d(codes)
        return np.asarray(["".join(map(chr, row)).rstrip() for row in codes], dtype=str)
    if kind == "cell":
        refs = np.asarray(obj[()]).T.ravel()
        items = [_h5_value(f, f[ref], name) for ref in refs]
        return np.asarray(
            [str(np.asarray(item).ravel()[0]) if np.size(item) else "" for item in items]
        )
    if obj.dtype.kind in "SO":  # plain HDF5 strings (not written by MATLAB)
        value = np.asarray(obj[()])
        decode = np.vectorize(
            lambda s: s.decode() if isinstance(s, bytes) else str(s), otypes=[str]
        )
        return decode(value) if value.size else np.asarray([], dtype=str)
    return _MatlabMatrix(obj)


def _normalise(path: Path, key: str, value: Any) -> Any:
    """MATLAB's everything-is-a-matrix -> the shapes the formats expect, by the key's role."""
    if key in _LAZY_KEYS:
        return value
    value = np.asarray(value)
    if value.dtype.hasobject:  # v5 cell array of strings
        value = np.asarray([_cell_string(path, key, item) for item in value.ravel()], dtype=str)
    if key in _STRING_KEYS:
        if value.dtype.kind != "U":
            raise ImportFormatError(f"{path.name}: {key}: expected strings, got {value.dtype}")
        return np.char.rstrip(value.ravel())
    if key == "meta":
        if value.dtype.kind != "U" or value.size != 1:
            raise ImportFormatError(f"{path.name}: meta: expected one JSON string")
        return np.asarray(str(value.ravel()[0]))
    if key in _SCALAR_KEYS:
        if value.size != 1:
            raise ImportFormatError(
                f"{path.name}: {key}: expected a scalar, got shape {value.shape}"
            )
        return value.reshape(())
    if key in _VECTOR_KEYS:
        if value.ndim > 2 or (value.ndim == 2 and min(value.shape) > 1):
            raise ImportFormatError(
                f"{path.name}: {key}: expected a vector, got shape {value.shape}"
            )
        return value.ravel()
    return value


def _cell_string(path: Path, key: str, item: Any) -> str:
    item = np.asarray(item)
    if item.size == 0:
        return ""
    if item.dtype.kind != "U":
        raise ImportFormatError(f"{path.name}: {key}: cell entries must be strings")
    return str(item.ravel()[0])


def _integral(path: Path, key: str, value: Any) -> np.ndarray:
    value = np.asarray(value)
    if value.dtype.kind == "f":
        if not np.all(np.isfinite(value)) or np.any(value != np.round(value)):
            raise ImportFormatError(f"{path.name}: {key}: expected whole numbers")
        value = value.astype(np.int64)
    return value


def _json_object(path: Path, value: Any) -> dict[str, Any]:
    import json

    try:
        meta = json.loads(str(value))
    except json.JSONDecodeError as exc:
        raise ImportFormatError(f"{path.name}: meta: not valid JSON: {exc}") from None
    if not isinstance(meta, dict):
        raise ImportFormatError(f"{path.name}: meta: expected a JSON object")
    return meta


# -- NinaPro --------------------------------------------------------------------------------
def import_ninapro(
    path: str | os.PathLike[str],
    *,
    emg_rate_hz: float | None = None,
    mapping: Mapping[int, tuple[str, Mapping[str, float]]] | None = None,
    memory_bytes: int | None = DEFAULT_MEMORY_BYTES,
) -> Session:
    """A NinaPro DB1/DB2 exercise file -> Session at 30 Hz with all six DOFs.

    Reads ``emg``, ``restimulus`` and ``rerepetition`` (and ``subject``, ``exercise``,
    ``frequency`` when present).

    - **Rate.** ``emg_rate_hz``, else the file's ``frequency``, else 100 Hz for 10 electrodes
      (DB1) and 2 kHz for 12 (DB2).
    - **Features.** At 100 Hz the EMG is DB1's rectified RMS envelope already: it is kept and
      resampled to 30 Hz by ``resample_poly(x, 3, 10)`` (output sample j is the instant
      j/30 s). At any other rate the EMG is raw and becomes MAV features
      (:func:`~handtune.features.emg_features`: C single-ended + C(C-1)/2 pairs).
    - **Trials** are the runs of one nonzero ``restimulus`` code in the label taken at the 30 Hz
      frames (nearest raw sample, never a resampled label).
    - **Cue.** Over each trial the code's DOFs get a step to their cue value (+1 flexion,
      abduction, pronation; -1 the opposite), 0 elsewhere; ``mapping`` gives code ->
      (label, {DOF: value}). The default is DB1 exercise 1 (:data:`NINAPRO_DB1_E1`), where codes
      5-8 (ring, little) stay trials with an all-zero cue. Other exercises need a ``mapping``.

    ``memory_bytes`` bounds what the import allocates (docs/formats.md, "Memory budget").

    Raises:
        ImportFormatError: a key is missing or malformed, or there is no mapping for the exercise.
        TooLarge: the import would need more than ``memory_bytes``.
    """
    path = Path(path)
    with _mat_variables(path, lambda names: set(names) & _NINAPRO_KEYS, memory_bytes) as (
            variables, plan):
        _plan_ninapro(path, variables, plan, emg_rate_hz)
        data = {k: np.asarray(v) for k, v in variables.items() if k in _NINAPRO_KEYS}
    for key in ("emg", "restimulus"):
        if key not in data:
            raise ImportFormatError(f"{path.name}: {key}: missing key (not a NinaPro file?)")
    emg = data["emg"].astype(np.float64)
    if emg.ndim != 2:
        raise ImportFormatError(f"{path.name}: emg: expected (N, electrodes), got {emg.shape}")
    label = data["restimulus"].ravel()
    if len(label) != len(emg):
        raise ImportFormatError(
            f"{path.name}: restimulus: {len(label)} samples but emg has {len(emg)}"
        )
    exercise = _int_or_none(data.get("exercise"))
    database = "DB1" if emg.shape[1] == 10 else "DB2" if emg.shape[1] == 12 else "NinaPro"
    rate = _ninapro_rate(path, emg, data, emg_rate_hz)
    if mapping is None:
        if (database, exercise) != ("DB1", 1):
            raise ImportFormatError(
                f"{path.name}: no DOF mapping for {database} exercise {exercise}; pass "
                "mapping={code: (label, {dof: cue})}"
            )
        mapping = NINAPRO_DB1_E1
    for code, (_, cue) in mapping.items():
        for dof in cue:
            if dof not in DOF_NAMES:
                raise ImportFormatError(f"mapping: code {code}: unknown DOF {dof!r}")

    if rate == 100.0:
        features = scipy.signal.resample_poly(emg, 3, 10, axis=0)
        # output sample j is the instant j/30 s = input sample j * 10/3
        index = np.round(np.arange(len(features)) * 10.0 / 3.0).astype(np.int64)
        names = [f"emg{i}" for i in range(emg.shape[1])]
        how = "RMS envelope kept, resampled 100 -> 30 Hz by resample_poly(x, 3, 10)"
    else:
        features = emg_features(emg, rate)
        index = FrameSchedule(rate).end(np.arange(len(features))) - 1  # each frame's last sample
        names = emg_feature_names(emg.shape[1])
        how = f"raw EMG at {rate:g} Hz -> MAV features (handtune.features.emg_features)"
    frame_label = label[np.minimum(index, len(label) - 1)].astype(np.int64)

    change = np.flatnonzero(np.diff(frame_label) != 0) + 1
    starts = np.concatenate([[0], change])
    stops = np.concatenate([change, [len(frame_label)]])
    runs = [(a, b) for a, b in zip(starts, stops, strict=True) if frame_label[a] != 0]
    unknown = sorted({int(frame_label[a]) for a, _ in runs} - set(mapping))
    if unknown:
        raise ImportFormatError(f"{path.name}: restimulus: code {unknown[0]} is not in the mapping")
    kinematics = np.zeros((len(features), len(DOF_NAMES)))
    movements = []
    for a, b in runs:
        name, cue = mapping[int(frame_label[a])]
        for dof, value in cue.items():
            kinematics[a:b, DOF_NAMES.index(dof)] = np.clip(value, -1.0, 1.0)
        movements.append(name)
    repetition = data.get("rerepetition")
    meta = {
        "source": f"NinaPro {database}",
        "file": path.name,
        "subject": _int_or_none(data.get("subject")),
        "exercise": exercise,
        "citation": NINAPRO_CITATION,
        "emg_rate_hz": rate,
        "features": how,
        "cue": "step to the mapped DOF value over each restimulus run",
    }
    if repetition is not None and len(repetition.ravel()) == len(label):
        meta["trial_repetitions"] = [
            int(repetition.ravel()[min(index[a], len(label) - 1)]) for a, _ in runs
        ]
    if not runs:
        raise ImportFormatError(f"{path.name}: restimulus: no movement (all codes are 0)")
    features = np.ascontiguousarray(features, dtype=np.float64)
    features.flags.writeable = False  # the Session owns it as it is, without a private copy
    return Session(
        features=features,
        kinematics=kinematics,
        rate_hz=float(FRAME_RATE_HZ),
        trial_bounds=np.asarray(runs, dtype=np.int64),
        channel_kinds=("emg",) * features.shape[1],
        dof_names=DOF_NAMES,
        channel_names=tuple(names),
        trial_movements=tuple(movements),
        meta=meta,
    )


_NINAPRO_KEYS = {"emg", "restimulus", "rerepetition", "subject", "exercise", "frequency"}


def _plan_ninapro(path: Path, variables: dict[str, Any], plan: MemoryPlan,
                  given: float | None) -> None:
    """What :func:`import_ninapro` allocates beyond reading the file: the float64 EMG, the
    30 Hz features (RMS envelope kept, or MAV features with pairs), the labels, the cue."""
    emg = variables.get("emg")
    if emg is None or len(np.shape(emg)) != 2:
        return  # the import names the problem
    n, c = (int(x) for x in np.shape(emg))
    plan.add("emg", 8 * n * c, f"the float64 EMG ({n} x {c})")
    rate = float(given) if given else 100.0 if c == 10 else 2000.0
    frequency = variables.get("frequency")
    if not given and frequency is not None and np.size(frequency) == 1:
        try:
            rate = float(np.asarray(frequency).ravel()[0])
        except (TypeError, ValueError):
            pass
    if not np.isfinite(rate) or rate <= 0:
        return
    t = int(n * FRAME_RATE_HZ / rate) + 2
    f = c if rate == 100.0 else c + c * (c - 1) // 2
    plan.add("emg", 2 * 8 * t * f + 8 * n * 3,
             f"the 30 Hz features ({t} frames x {f} columns) and the labels")
    plan.add("restimulus", 8 * t * len(DOF_NAMES) + f * (PY_STR_BYTES + 32),
             "the cue and the channel names")
    plan.check()


def _ninapro_rate(path: Path, emg: np.ndarray, data: dict, given: float | None) -> float:
    if given is not None:
        rate = float(given)
    elif "frequency" in data and data["frequency"].size == 1:
        rate = float(data["frequency"].ravel()[0])
    elif emg.shape[1] == 10:
        rate = 100.0
    elif emg.shape[1] == 12:
        rate = 2000.0
    else:
        raise ImportFormatError(
            f"{path.name}: emg: {emg.shape[1]} electrodes is neither DB1 (10) nor DB2 (12); "
            "pass emg_rate_hz"
        )
    if not np.isfinite(rate) or rate <= 0:
        raise ImportFormatError(f"{path.name}: emg rate {rate} Hz is not a positive number")
    return rate


def _int_or_none(value: Any) -> int | None:
    if value is None or np.size(value) != 1:
        return None
    return int(np.asarray(value).ravel()[0])
