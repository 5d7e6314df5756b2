"""The output-stage registry (docs/design.md, "Output stages"): one :class:`Stage` per stage,
in the order their JSON keys appear, which every consumer reads — the parameter model, the
API's schemas and ``GET /api/limits``, the CLI's stage flags, the page, the live tick, the
offline scorer and the optimiser. Adding a stage is one module that calls :func:`register`.

A stage acts at one place of the chain (:data:`WHERE`): on the thresholds before ``modify``
(``"thresholds"``), on the modified output (``"output"``), on the command after control
(``"command"``), or it is a parameter a control mode reads (``"mode"``: acts nowhere itself).
Stages of one place run in registry order, except that a stage with ``before`` runs just
before the stage it names (its JSON key still comes after). Numpy only: the home runtime
imports this.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

if TYPE_CHECKING:
    from .context import DofContext

WHERE = ("thresholds", "output", "command", "mode")  # chain order


class Term(Protocol):
    """One DOF's objective term as a function of a stage's search variable."""

    def __call__(self, v: float) -> float: ...


class Ticker(Protocol):
    """A stage's per-tick form in the live loop (owned by the loop thread)."""

    def reset(self) -> None: ...

    def follow(self, value: np.ndarray) -> None: ...

    def step(self, value: np.ndarray, values: np.ndarray, **context: Any) -> np.ndarray: ...


@dataclasses.dataclass(frozen=True)
class Tuning:
    """How the optimiser tunes a stage per DOF, after the DOF's gains: a bounded Brent search
    of ``term(context)`` over ``bounds`` from ``start``; ``value`` maps the search variable to
    the stage's value. A term with an ``off()`` method keeps the stage off unless the found
    value beats it. ``back_off`` is one step of yielding for reach (evaluate/reach.py): the
    next, weaker value, the stage's off value when done."""

    bounds: tuple[float, float]
    start: float
    term: Callable[[DofContext], Term | None]
    back_off: Callable[[float], float]
    value: Callable[[float], float] = float
    xatol: float | None = None  # None: the optimiser's own
    # > 0: the stage couples the DOFs (one DOF's value changes the others' outputs), so it is
    # tuned after every DOF's turn, on the whole objective (the term's context has
    # ``objective`` and ``stage_arrays``: see :class:`WholeTerm`), DOF by DOF, this many
    # times over; a value found is kept only if it beats the DOF's value so far.
    sweeps: int = 0


def halving(floor: float) -> Callable[[float], float]:
    """A ``Tuning.back_off`` that halves the value, and switches it off (0) once half of it
    would fall below ``floor``."""
    def back_off(value: float) -> float:
        half = 0.5 * float(value)
        return half if half >= floor else 0.0
    return back_off


def values_on(name: str, values: np.ndarray | None, y: np.ndarray) -> np.ndarray | None:
    """A stage's (D,) values for a stream ``y`` (..., D) as float64, or None when it is off
    there (None, or no value above 0); a ValueError naming the stage on a wrong length."""
    if values is None or not np.any(np.asarray(values) > 0.0):
        return None
    values = np.asarray(values, dtype=np.float64)
    if values.shape != y.shape[-1:]:
        raise ValueError(f"{name}: expected {y.shape[-1]} values, got {values.shape}")
    return values


@dataclasses.dataclass(frozen=True)
class Stage:
    """One output stage (or a mode's parameter): its JSON key, page label, place in the
    chain, per-DOF parameter with its limits and off value, and its forms.

    ``default`` is the JSON value when absent (the off value, except a mode parameter's);
    ``nullable``: JSON null is allowed and means off (NaN in arrays). ``kind`` ``"dof"``: the
    value names another DOF (an index in arrays, -1 off). ``batch`` works on (T, D) arrays
    and (D,) ticks alike: for ``"thresholds"`` ``batch(x, thresholds, gains, values)`` gives
    the thresholds (..., D, 2); for ``"output"`` / ``"command"`` ``batch(y, values)`` the new
    stream. ``ticker(n_dofs)`` makes the stage's per-tick object when it keeps state (None:
    ``batch`` per tick). ``check_set(values, names)``: (index, message) of a DOF whose value
    is wrong given the others, or None."""

    name: str
    label: str
    where: str
    description: str
    default: float | str | None = None
    minimum: float | None = None
    maximum: float | None = None
    min_exclusive: bool = False
    max_exclusive: bool = False
    nullable: bool = False
    kind: str = "number"
    heading: str = ""  # a table column's short heading (CLI, page)
    batch: Callable[..., np.ndarray] | None = None
    ticker: Callable[[int], Ticker] | None = None
    tuning: Tuning | None = None
    check_set: Callable[[Sequence[Any], Sequence[str]], tuple[int, str] | None] | None = None
    validate: Callable[[np.ndarray], None] | None = None  # a (D,) array's own check
    before: str | None = None  # chain order: runs just before this stage of its place
    # What its batch and ticker read beside the stream and values, by keyword, from the
    # decoder's per-sample inputs (e.g. ``"activity"``: the movement gate's, (..., D, 2)).
    inputs: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if self.where not in WHERE:
            raise ValueError(f"stage {self.name}: where must be one of {WHERE}")

    # -- values -----------------------------------------------------------------------------
    @property
    def fill(self) -> float:
        """The array value of a DOF left at the default (off)."""
        if self.kind == "dof":
            return -1
        return math.nan if self.default is None else float(self.default)

    @property
    def dtype(self) -> type:
        return np.int64 if self.kind == "dof" else np.float64

    def parse(self, value: Any) -> Any:
        """One DOF's JSON value checked (ValueError naming what is wrong)."""
        if value is None:
            if self.nullable:
                return None
            raise ValueError("expected a number, got NoneType")
        if self.kind == "dof":
            if not isinstance(value, str):
                raise ValueError("expected a DOF name or null")
            return value
        if isinstance(value, bool) or not isinstance(value, (int, float, np.integer,
                                                               np.floating)):
            # a ValueError, not a TypeError: pydantic answers it as a 422 at the field
            raise ValueError(f"expected a number{' or null' if self.nullable else ''}, "  # noqa: TRY004
                             f"got {type(value).__name__}")
        try:
            value = float(value)
        except OverflowError:  # a huge JSON integer
            raise ValueError("must be finite, got a huge number") from None
        if not math.isfinite(value):
            raise ValueError(f"must be finite, got {value}")
        low, high = self.minimum, self.maximum
        if low is not None and (value < low or (value == low and self.min_exclusive)):
            off = " (null switches it off)" if self.nullable else ""
            raise ValueError(f"must be {'>' if self.min_exclusive else '>='} {low:g}{off}, "
                             f"got {value}")
        if high is not None and (value > high or (value == high and self.max_exclusive)):
            raise ValueError(f"must be {'<' if self.max_exclusive else '<='} {high:g}, "
                             f"got {value}")
        return value

    def to_array(self, values: Sequence[Any], names: Sequence[str] = ()) -> np.ndarray:
        """(D,) array of JSON values (None: the fill; a DOF name: its index)."""
        if self.kind == "dof":
            return np.array([-1 if v is None else list(names).index(v) for v in values],
                            dtype=np.int64)
        return np.array([self.fill if v is None else float(v) for v in values],
                        dtype=np.float64)

    def to_json(self, array: np.ndarray, names: Sequence[str] = ()) -> list[Any]:
        """The JSON values of a (D,) array (NaN: null; an index: the DOF's name)."""
        if self.kind == "dof":
            return [None if i < 0 else names[int(i)] for i in np.asarray(array)]
        return [None if not math.isfinite(v) else float(v)
                for v in np.asarray(array, dtype=np.float64).tolist()]

    def is_on(self, array: np.ndarray) -> np.ndarray:
        """(D,) bool: where the stage does something."""
        array = np.asarray(array)
        if self.kind != "dof" and self.default is None:
            return ~np.isnan(array)
        return array != self.fill

    def check_array(self, array: np.ndarray) -> None:
        """ValueError unless every value of a (D,) array is the fill or within the limits."""
        if self.validate is not None:
            self.validate(array)
            return
        if self.kind == "dof":
            return
        values = np.asarray(array, dtype=np.float64)
        given = values[~np.isnan(values)] if self.nullable else values
        ok = np.isfinite(given)
        if self.minimum is not None:
            ok &= (given > self.minimum) if self.min_exclusive else (given >= self.minimum)
        if self.maximum is not None:
            ok &= (given < self.maximum) if self.max_exclusive else (given <= self.maximum)
        if not ok.all():
            raise ValueError(f"{self.name}: must be {'NaN (off) or ' * self.nullable}in "
                             f"{self.interval()}")

    def interval(self) -> str:
        return (f"{'(' if self.min_exclusive else '['}{self.minimum:g}, {self.maximum:g}"
                f"{')' if self.max_exclusive else ']'}")

    def describe(self) -> dict[str, Any]:
        """The JSON description the page builds its controls from (``GET /api/limits``)."""
        out: dict[str, Any] = {"name": self.name, "label": self.label, "where": self.where,
                               "kind": self.kind, "default": self.default,
                               "nullable": self.nullable, "description": self.description,
                               "heading": self.heading or self.name,
                               "tunable": self.tuning is not None}
        if self.kind == "number":
            out.update(min=self.minimum, max=self.maximum, min_exclusive=self.min_exclusive,
                       max_exclusive=self.max_exclusive, off=self.default)
        return out


_REGISTRY: dict[str, Stage] = {}


def register(stage: Stage) -> Stage:
    """Add a stage (after the others); its name must be new."""
    if stage.name in _REGISTRY:
        raise ValueError(f"stage {stage.name!r} is registered already")
    _REGISTRY[stage.name] = stage
    return stage


def unregister(name: str) -> None:
    """Remove a stage (a test's own)."""
    _REGISTRY.pop(name, None)


def stages(where: str | None = None) -> tuple[Stage, ...]:
    """The stages in registry order (the JSON order), or those acting at ``where`` in the
    order they run (:func:`chain`)."""
    if where is None:
        return tuple(_REGISTRY.values())
    return tuple(s for s in chain() if s.where == where)


def chain() -> tuple[Stage, ...]:
    """Every stage in the order it acts: by place (:data:`WHERE`), within a place in registry
    order with each stage that has ``before`` moved just ahead of the stage it names."""
    out: list[Stage] = []
    for where in WHERE:
        place = [s for s in _REGISTRY.values() if s.where == where]
        for stage in [s for s in place if s.before is not None]:
            target = next((s for s in place if s.name == stage.before), None)
            if target is not None:
                place.remove(stage)
                place.insert(place.index(target), stage)
        out.extend(place)
    return tuple(out)


def names() -> tuple[str, ...]:
    return tuple(_REGISTRY)


def get(name: str) -> Stage:
    try:
        return _REGISTRY[name]
    except KeyError:
        raise ValueError(f"unknown stage {name!r} (expected one of {names()})") from None


def tunable() -> tuple[Stage, ...]:
    """The stages the optimiser can tune, in chain order (a stage is tuned on the output of
    those before it)."""
    return tuple(s for s in chain() if s.tuning is not None)


def tunable_names() -> tuple[str, ...]:
    """The tunable stages' names in registry order (the JSON and request order)."""
    return tuple(s.name for s in _REGISTRY.values() if s.tuning is not None)


def off_arrays(n_dofs: int) -> dict[str, np.ndarray]:
    """Every stage's (D,) array, all off."""
    return {s.name: np.full(n_dofs, s.fill, dtype=s.dtype) for s in _REGISTRY.values()}
