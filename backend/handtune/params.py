"""The clinician's parameter model: per DOF, a [positive, negative] threshold and gain, a
control mode and an enable switch, and the optional output stages (one field each, from the
stage registry, :mod:`handtune.decoder.stages`), one frozen :class:`ParamSet` per version
(docs/design.md, "Output modification", "Output stages" and "Control").

This module is the one place for the parameters' defaults, modes and bounds: the store persists
a :class:`ParamSet`, the API's schemas and ``GET /api/limits`` derive from :func:`limits`, the
live loop's snapshots and the decoder file are built from it. ``modify`` sees a set as two
(D, 2) arrays, a disabled DOF with gains 0 (:func:`handtune.decoder.effective_gains`). Every
leaf has a dotted path, e.g. ``"thumb_flex.threshold.pos"``, used in the audit log.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Collection, Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from .decoder import DEFAULT_GAIN, DEFAULT_THRESHOLD, default_parameters, effective_gains
from .decoder import stages as registry
from .decoder.stages.leak import DEFAULT_LEAK, LEAK_MAX  # noqa: F401 - the control's, from here

if TYPE_CHECKING:  # only a type here; the parameter model imports with numpy alone
    from .decoder import Decoder

THRESHOLD_MAX = 0.95  # exclusive: (x - t)/(1 - t) needs t < 1; beyond 0.95 nothing ever moves
GAIN_MAX = 10.0
POSITION = "position"
VELOCITY = "velocity"
LEAKY = "leaky"  # velocity control whose command leaks back to rest at `leak` per second
LATCHING = "latching"  # position control holding the furthest deflection until reversed
MODES = (POSITION, VELOCITY, LEAKY, LATCHING)
DEFAULT_MODE = POSITION
DIRECTIONS = ("pos", "neg")
FIELDS = ("threshold", "gain")


def _stage_limits(stage: registry.Stage) -> dict[str, Any]:
    if stage.kind != "number":
        return {"default": stage.default}
    out: dict[str, Any] = {"min": stage.minimum, "max": stage.maximum,
                           "min_exclusive": stage.min_exclusive,
                           "max_exclusive": stage.max_exclusive, "default": stage.default}
    if stage.nullable:
        out["off"] = None
    return out


def limits() -> dict[str, Any]:
    """The bounds every parameter value must keep, as the API reports them to the page
    (``GET /api/limits``): thresholds in [0, 0.95), gains in [0, 10], the modes, each
    stage's limits by its name, ``stages`` their names and ``stage_registry`` their
    descriptions (the page builds its stage controls from them)."""
    return {
        "threshold": {"min": 0.0, "max": THRESHOLD_MAX, "max_exclusive": True,
                      "default": DEFAULT_THRESHOLD},
        "gain": {"min": 0.0, "max": GAIN_MAX, "max_exclusive": False, "default": DEFAULT_GAIN},
        "modes": list(MODES),
        "default_mode": DEFAULT_MODE,
        "directions": list(DIRECTIONS),
        **{s.name: _stage_limits(s) for s in registry.stages()},
        "stages": list(registry.names()),
        "stage_registry": [s.describe() for s in registry.stages()],
    }


class ParamsError(ValueError):
    """An invalid parameter value; ``path`` names the field (e.g. ``dofs[2].gain.neg``)."""

    def __init__(self, path: str, message: str):
        super().__init__(f"{path}: {message}")
        self.path = path


@dataclasses.dataclass(frozen=True)
class Pair:
    """A [positive, negative] direction pair."""

    pos: float
    neg: float

    def to_dict(self) -> dict[str, float]:
        return {"pos": self.pos, "neg": self.neg}


@dataclasses.dataclass(frozen=True)
class DofParams:
    """One DOF. Its stage values (docs/design.md, "Output stages") are read by the stage's
    name, ``dof.<stage>`` (the stage's default, off, unless set); ``stages`` holds the
    (name, value) pairs away from their defaults, so a set without stages equals one
    stored before they existed."""

    name: str
    threshold: Pair
    gain: Pair
    mode: str = DEFAULT_MODE
    enabled: bool = True
    stages: tuple[tuple[str, Any], ...] = ()

    def __getattr__(self, name: str) -> Any:
        if name.startswith("__") or name == "stages":  # not set yet (copy, unpickling)
            raise AttributeError(name)
        try:
            return self.stage(name)
        except ValueError:
            raise AttributeError(name) from None

    def stage(self, name: str) -> Any:
        """A stage's value (its default unless set); ValueError for an unknown stage."""
        default = registry.get(name).default
        return dict(self.stages).get(name, default)

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "threshold": self.threshold.to_dict(),
            "gain": self.gain.to_dict(),
            "mode": self.mode,
            "enabled": self.enabled,
            **{s.name: self.stage(s.name) for s in registry.stages()},
        }


@dataclasses.dataclass(frozen=True)
class ParamSet:
    """One version of a decoder's parameters, DOFs in the decoder's order."""

    version: int
    dofs: tuple[DofParams, ...]

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(d.name for d in self.dofs)

    def to_dict(self) -> dict[str, Any]:
        return {"version": self.version, "dofs": [d.to_dict() for d in self.dofs]}

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, tuple[str, ...]]:
        """(thresholds (D, 2), effective gains (D, 2), enabled (D,), modes (D,)): the arrays
        ``modify``, ``state_bounds`` and the live control use; disabled DOFs have gains 0."""
        thresholds = np.array([[d.threshold.pos, d.threshold.neg] for d in self.dofs])
        gains = np.array([[d.gain.pos, d.gain.neg] for d in self.dofs])
        enabled = np.array([d.enabled for d in self.dofs], dtype=bool)
        return thresholds, effective_gains(gains, enabled), enabled, tuple(d.mode for d in self.dofs)

    def tuned_stages(self) -> dict[str, Any] | None:
        """The optimiser's (tunable) stages of this set in JSON form (``{name: [value per
        DOF]}``, every tunable stage), None when all are at their defaults on every DOF."""
        tunable = registry.tunable_names()
        if not any(name in tunable for d in self.dofs for name, _ in d.stages):
            return None
        return {name: [d.stage(name) for d in self.dofs] for name in tunable}

    def stage_arrays(self) -> dict[str, np.ndarray]:
        """Every stage as a (D,) array (:meth:`~handtune.decoder.stages.Stage.to_array`: NaN
        where a nullable stage is off, a linked DOF's leader index or -1)."""
        return {s.name: s.to_array([d.stage(s.name) for d in self.dofs], self.names)
                for s in registry.stages()}

    def leaves(self) -> dict[str, Any]:
        """Every leaf by dotted path: ``{"thumb_flex.threshold.pos": 0.2, ...}``."""
        out: dict[str, Any] = {}
        for d in self.dofs:
            for field in ("threshold", "gain"):
                pair = getattr(d, field)
                for direction in DIRECTIONS:
                    out[f"{d.name}.{field}.{direction}"] = getattr(pair, direction)
            out[f"{d.name}.mode"] = d.mode
            out[f"{d.name}.enabled"] = d.enabled
            for stage in registry.stages():
                out[f"{d.name}.{stage.name}"] = d.stage(stage.name)
        return out


def diff(old: ParamSet, new: ParamSet) -> list[tuple[str, Any, Any]]:
    """(path, old, new) for every leaf that differs, in DOF order (same DOFs assumed)."""
    changed = [
        (ParamSet(0, (a,)).leaves(), ParamSet(0, (b,)).leaves())
        for a, b in zip(old.dofs, new.dofs, strict=True)
        if a != b
    ]
    return [
        (path, before.get(path), value)
        for before, after in changed
        for path, value in after.items()
        if before.get(path) != value
    ]


# -- construction and validation -------------------------------------------------------------
def _number(path: str, value: Any, upper: float, upper_inclusive: bool) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ParamsError(path, f"expected a number, got {type(value).__name__}")
    value = float(value)
    if not math.isfinite(value):
        raise ParamsError(path, f"must be finite, got {value}")
    if value < 0:
        raise ParamsError(path, f"must be >= 0, got {value}")
    if value > upper or (value == upper and not upper_inclusive):
        raise ParamsError(path, f"must be {'<=' if upper_inclusive else '<'} {upper}, got {value}")
    return value


def _pair(path: str, value: Any, upper: float, upper_inclusive: bool) -> Pair:
    if not isinstance(value, Mapping):
        raise ParamsError(path, "expected an object {pos, neg}")
    extra = sorted(set(value) - set(DIRECTIONS))
    if extra:
        raise ParamsError(f"{path}.{extra[0]}", "unknown field (expected pos and neg)")
    for direction in DIRECTIONS:
        if direction not in value:
            raise ParamsError(f"{path}.{direction}", "missing")
    return Pair(
        *(_number(f"{path}.{d}", value[d], upper, upper_inclusive) for d in DIRECTIONS)
    )


def dof_from_dict(path: str, value: Any) -> DofParams:
    """Validate one DOF's JSON object (thresholds in [0, 0.95), gains in [0, 10], finite)."""
    if not isinstance(value, Mapping):
        raise ParamsError(path, "expected an object")
    allowed = {"name", "threshold", "gain", "mode", "enabled", *registry.names()}
    extra = sorted(set(value) - allowed)
    if extra:
        raise ParamsError(f"{path}.{extra[0]}", "unknown field")
    for key in ("name", "threshold", "gain"):
        if key not in value:
            raise ParamsError(f"{path}.{key}", "missing")
    mode = value.get("mode", DEFAULT_MODE)
    if mode not in MODES:
        raise ParamsError(f"{path}.mode", f"expected one of {list(MODES)}, got {mode!r}")
    enabled = value.get("enabled", True)
    if not isinstance(enabled, bool):
        raise ParamsError(f"{path}.enabled", f"expected true or false, got {enabled!r}")
    if not isinstance(value["name"], str):
        raise ParamsError(f"{path}.name", "expected a string")
    threshold = _pair(f"{path}.threshold", value["threshold"], THRESHOLD_MAX, False)
    gain = _pair(f"{path}.gain", value["gain"], GAIN_MAX, True)
    stages = []
    for stage in registry.stages():
        try:
            parsed = stage.parse(value.get(stage.name, stage.default))
        except ValueError as exc:
            raise ParamsError(f"{path}.{stage.name}", str(exc)) from None
        if parsed != stage.default:  # only what differs: a set without stages stays equal
            stages.append((stage.name, parsed))
    return DofParams(
        name=value["name"],
        threshold=threshold,
        gain=gain,
        mode=mode,
        enabled=enabled,
        stages=tuple(stages),
    )


def _check_sets(dofs: Sequence[DofParams], paths: Sequence[str]) -> None:
    """The stages whose value depends on the other DOFs' (a link names another DOF of the
    set, not itself linked), by each stage's own check."""
    names = [d.name for d in dofs]
    for stage in registry.stages():
        if stage.check_set is None:
            continue
        wrong = stage.check_set([d.stage(stage.name) for d in dofs], names)
        if wrong is not None:
            raise ParamsError(f"{paths[wrong[0]]}.{stage.name}", wrong[1])


def params_from_dicts(version: int, dofs: Sequence[Any], dof_names: Sequence[str]) -> ParamSet:
    """A whole set from JSON objects: every DOF of ``dof_names`` exactly once, any order;
    the result is in ``dof_names`` order."""
    if isinstance(dofs, (str, bytes)) or not isinstance(dofs, Sequence):
        raise ParamsError("dofs", "expected an array")
    by_name: dict[str, DofParams] = {}
    for i, item in enumerate(dofs):
        dof = dof_from_dict(f"dofs[{i}]", item)
        if dof.name not in dof_names:
            raise ParamsError(
                f"dofs[{i}].name", f"unknown DOF {dof.name!r} (this decoder has {list(dof_names)})"
            )
        if dof.name in by_name:
            raise ParamsError(f"dofs[{i}].name", f"DOF {dof.name!r} is given twice")
        by_name[dof.name] = dof
    missing = [n for n in dof_names if n not in by_name]
    if missing:
        raise ParamsError("dofs", f"missing DOF {missing[0]!r} (every DOF must be given)")
    ordered = tuple(by_name[n] for n in dof_names)
    given = {d.name: f"dofs[{i}]" for i, d in enumerate(by_name.values())}
    _check_sets(ordered, [given[d.name] for d in ordered])
    return ParamSet(version, ordered)


def patched(current: ParamSet, dof: str, patch: Mapping[str, Any], version: int) -> ParamSet:
    """``current`` with a partial update of one DOF, e.g. ``{"threshold": {"pos": 0.3}}``."""
    names = current.names
    if dof not in names:
        raise ParamsError("dof", f"unknown DOF {dof!r} (this decoder has {list(names)})")
    index = names.index(dof)
    merged = current.dofs[index].to_dict()
    extra = sorted(set(patch) - {*FIELDS, "mode", "enabled", *registry.names()})
    if extra:
        raise ParamsError(extra[0], "unknown field")
    for key, value in patch.items():
        if key in FIELDS:
            if not isinstance(value, Mapping):
                raise ParamsError(key, "expected an object {pos?, neg?}")
            unknown = sorted(set(value) - set(DIRECTIONS))
            if unknown:
                raise ParamsError(f"{key}.{unknown[0]}", "unknown field (expected pos or neg)")
            merged[key] = {**merged[key], **value}
        else:
            merged[key] = value
    try:
        new = dof_from_dict("", merged)
    except ParamsError as exc:  # name the field as the patch body has it
        path = exc.path.lstrip(".")
        raise ParamsError(path, str(exc).split(": ", 1)[1]) from None
    dofs = list(current.dofs)
    dofs[index] = new
    _check_sets(dofs, ["" if i == index else f"dofs[{i}]" for i in range(len(dofs))])
    return ParamSet(version, tuple(dofs))


def from_arrays(
    version: int,
    dof_names: Sequence[str],
    thresholds: np.ndarray,
    gains: np.ndarray,
    enabled: Sequence[bool] | None = None,
    modes: Sequence[str] | None = None,
) -> ParamSet:
    """A set from (D, 2) arrays (an optimiser result, a decoder file), validated."""
    thresholds = np.asarray(thresholds, dtype=np.float64)
    gains = np.asarray(gains, dtype=np.float64)
    d = len(dof_names)
    if thresholds.shape != (d, 2) or gains.shape != (d, 2):
        raise ParamsError("thresholds", f"expected shape ({d}, 2) for thresholds and gains")
    dofs = [
        {
            "name": name,
            "threshold": {"pos": float(thresholds[i, 0]), "neg": float(thresholds[i, 1])},
            "gain": {"pos": float(gains[i, 0]), "neg": float(gains[i, 1])},
            "mode": DEFAULT_MODE if modes is None else modes[i],
            "enabled": True if enabled is None else bool(enabled[i]),
        }
        for i, name in enumerate(dof_names)
    ]
    return params_from_dicts(version, dofs, dof_names)


def with_arrays(current: ParamSet, thresholds: np.ndarray, gains: np.ndarray,
                stages: Mapping[str, Any] | None = None) -> ParamSet:
    """``current`` with new (D, 2) thresholds and gains; modes, enable switches and stages
    kept, except the tuned stages in ``stages`` (an optimiser's ``{name: [value per DOF]}``
    of tunable stages)."""
    new = from_arrays(
        current.version, current.names, thresholds, gains,
        enabled=[d.enabled for d in current.dofs], modes=[d.mode for d in current.dofs],
    )
    tuned = dict(stages or {})
    tunable = registry.tunable_names()
    unknown = sorted(set(tuned) - set(tunable))
    if unknown:
        raise ParamsError(f"stages.{unknown[0]}",
                          f"unknown stage (expected {', '.join(tunable)})")
    dofs = []
    for i, (old, dof) in enumerate(zip(current.dofs, new.dofs)):
        merged = {**old.to_dict(), "threshold": dof.threshold.to_dict(),
                  "gain": dof.gain.to_dict()}
        for key, values in tuned.items():
            if values is None:
                continue
            if len(values) != len(current.dofs):
                raise ParamsError(f"stages.{key}", f"expected {len(current.dofs)} values")
            merged[key] = values[i]
        dofs.append(merged)
    return params_from_dicts(current.version, dofs, current.names)


def defaults_for(decoder: Decoder) -> ParamSet:
    """Version 1: the MKF defaults after training (t = 0.2, g = 1 on every cued direction,
    g = 0 on the others); a DOF that no training trial cues in either direction starts
    disabled."""
    thresholds, gains = default_parameters(decoder.cued_)
    enabled = np.asarray(decoder.cued_, dtype=bool).any(axis=1)
    return from_arrays(1, decoder.dof_names_, thresholds, gains, enabled=enabled)


def require_inputs(params: ParamSet, provided: Collection[str]) -> None:
    """ParamsError at the field of the first stage on in ``params`` that reads an input the
    decoder does not provide (``provided``: its stepper's; the movement gate of a decoder
    file older than it)."""
    missing = registry.missing_input(params.stage_arrays(), provided)
    if missing is not None:
        stage, d, name = missing
        raise ParamsError(f"dofs[{d}].{stage.name}", registry.no_input(stage, name))
