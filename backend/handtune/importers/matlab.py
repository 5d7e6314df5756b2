"""MATLAB files read under a memory budget: the variables an importer asks for, checked
before they are read.

:func:`mat_variables` opens a ``.mat`` of either version and yields the variables an importer
picks with the :class:`~handtune.session.MemoryPlan` of reading them, checked first: version 5
files are scanned tag by tag (:mod:`.mat5`: what a cell's entries, char data or a
compressed variable will allocate) and then read by :func:`scipy.io.loadmat`; version 7.3
(HDF5) files by h5py, from the sizes their datasets declare, with MATLAB's column-major layout
undone and the raw signals left as lazy, row-sliceable matrices. :func:`normalise` turns
MATLAB's everything-is-a-matrix into the shapes the formats expect, by the key's role;
:func:`eventual` says what it will make of a variable without reading it. See
``docs/design.md``, "Architecture" (``importers``), and ``docs/formats.md``, "Other importers"
and "Memory budget".
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import scipy.io

from handtune.importers.errors import ImportFormatError
from handtune.session import (
    DEFAULT_MAX_BYTES,
    MAX_NAME_CHARS,
    PY_STR_BYTES,
    MemoryPlan,
    TooLarge,
)

from . import mat5

__all__ = ["MAX_MAT_BYTES", "eventual", "mat_variables", "normalise"]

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


def eventual(value: Any) -> tuple[tuple[int, ...], np.dtype]:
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
def mat_variables(
    path: Path, keys: Callable[[list[str]], set[str]], memory_bytes: int | None,
) -> Iterator[tuple[dict[str, Any], MemoryPlan]]:
    """The variables ``keys(names)`` picks from the file's variable names (it may refuse
    names), with the :class:`~handtune.session.MemoryPlan` of reading them, checked: v5
    variables are read whole by ``scipy.io.loadmat``, and what each allocates (a cell's
    entries, char data as 4-byte characters, a compressed variable expanded) is found from
    the file's tags first (:mod:`.mat5`); v7.3 matrices are lazy, row-sliceable views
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


def normalise(path: Path, key: str, value: Any) -> Any:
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
