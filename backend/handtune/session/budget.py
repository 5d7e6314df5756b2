"""The memory budget of reading a session: what a load or an import will allocate, added up
from the declared shapes before anything is allocated.

:class:`MemoryPlan` collects the items and refuses a plan beyond the budget with
:class:`TooLarge` (the API answers 413); :func:`plan_format1` is the plan of reading format-1
arrays, which the loader and the ``.mat`` importer share. See ``docs/design.md``, "Training
session file (format 1)", and ``docs/formats.md``, "Memory budget".
"""

from __future__ import annotations

import numpy as np

from .checks import MAX_META_CHARS, MAX_NAME_CHARS, SessionError

__all__ = [
    "DEFAULT_MAX_BYTES", "DEFAULT_MEMORY_BYTES", "PY_STR_BYTES", "MemoryPlan", "TooLarge",
    "human_bytes", "plan_format1",
]

DEFAULT_MAX_BYTES = 2 * 1024**3  # decompressed arrays; a standard session is ~75 MB
# What one import (or load) may allocate, derived arrays included (docs/formats.md, "Memory
# budget"): the arrays as read, their float64 copies, Python strings, computed features.
DEFAULT_MEMORY_BYTES = 2 * 1024**3
# Python's cost of one short str in a tuple (object header, characters, the tuple's slot),
# beyond its characters: what a (C,) string array becomes in a Session.
PY_STR_BYTES = 64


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
