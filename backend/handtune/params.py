"""The clinician's parameter model: per DOF, a [positive, negative] threshold and gain, a
control mode and an enable switch, and the optional output stages (latching filter, DOF
competition, leak of the leaky mode, lock, link), one frozen :class:`ParamSet` per version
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
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from .decoder import DEFAULT_GAIN, DEFAULT_THRESHOLD, default_parameters, effective_gains
from .decoder.stages import COMPETITION_MAX, LATCH_MAX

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
LEAK_MAX = 10.0  # 1/s; at 30 Hz a tick leaks at most a third of the command
DEFAULT_LEAK = 1.0
#: The optional per-DOF stage fields and their defaults (today's behaviour: all off).
STAGE_FIELDS = ("latch", "competition", "leak", "lock", "link")


def limits() -> dict[str, Any]:
    """The bounds every parameter value must keep, as the API reports them to the page
    (``GET /api/limits``): thresholds in [0, 0.95), gains in [0, 10], the modes."""
    return {
        "threshold": {"min": 0.0, "max": THRESHOLD_MAX, "max_exclusive": True,
                      "default": DEFAULT_THRESHOLD},
        "gain": {"min": 0.0, "max": GAIN_MAX, "max_exclusive": False, "default": DEFAULT_GAIN},
        "modes": list(MODES),
        "default_mode": DEFAULT_MODE,
        "directions": list(DIRECTIONS),
        "latch": {"min": 0.0, "max": LATCH_MAX, "min_exclusive": True, "max_exclusive": False,
                  "default": None, "off": None},
        "competition": {"min": 0.0, "max": COMPETITION_MAX, "max_exclusive": False,
                        "default": 0.0},
        "leak": {"min": 0.0, "max": LEAK_MAX, "max_exclusive": False, "default": DEFAULT_LEAK},
        "lock": {"min": -1.0, "max": 1.0, "max_exclusive": False, "default": None},
        "link": {"default": None},
        "stages": list(STAGE_FIELDS),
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
    """One DOF. The stage fields (docs/design.md, "Output stages") default to off: ``latch``
    None (the latching filter's C otherwise), ``competition`` 0, ``leak`` (the leaky mode's
    rate, 1/s), ``lock`` None (a command position in [-1, 1] otherwise), ``link`` None (the
    name of the DOF whose command this one follows otherwise)."""

    name: str
    threshold: Pair
    gain: Pair
    mode: str = DEFAULT_MODE
    enabled: bool = True
    latch: float | None = None
    competition: float = 0.0
    leak: float = DEFAULT_LEAK
    lock: float | None = None
    link: str | None = None

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "threshold": self.threshold.to_dict(),
            "gain": self.gain.to_dict(),
            "mode": self.mode,
            "enabled": self.enabled,
            "latch": self.latch,
            "competition": self.competition,
            "leak": self.leak,
            "lock": self.lock,
            "link": self.link,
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
        """The optimiser's stages of this set in JSON form (``{"latch": [C or None],
        "competition": [c]}``), None when both are off on every DOF."""
        if all(d.latch is None and d.competition == 0 for d in self.dofs):
            return None
        return {"latch": [d.latch for d in self.dofs],
                "competition": [d.competition for d in self.dofs]}

    def stage_arrays(self) -> dict[str, np.ndarray]:
        """The stages as arrays: ``latch`` (D,) C or NaN (off), ``competition`` (D,),
        ``leak`` (D,), ``lock`` (D,) position or NaN, ``link`` (D,) leader index or -1."""
        names = self.names
        nan = float("nan")
        return {
            "latch": np.array([nan if d.latch is None else d.latch for d in self.dofs]),
            "competition": np.array([d.competition for d in self.dofs], dtype=np.float64),
            "leak": np.array([d.leak for d in self.dofs], dtype=np.float64),
            "lock": np.array([nan if d.lock is None else d.lock for d in self.dofs]),
            "link": np.array([-1 if d.link is None else names.index(d.link)
                              for d in self.dofs], dtype=np.int64),
        }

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
            for field in STAGE_FIELDS:
                out[f"{d.name}.{field}"] = getattr(d, field)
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
    allowed = {"name", "threshold", "gain", "mode", "enabled", *STAGE_FIELDS}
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
    latch = value.get("latch")
    if latch is not None:
        latch = _number(f"{path}.latch", latch, LATCH_MAX, True)
        if latch == 0:
            raise ParamsError(f"{path}.latch", "must be > 0 (null switches the latch off)")
    lock = value.get("lock")
    if lock is not None:
        if isinstance(lock, bool) or not isinstance(lock, (int, float, np.integer, np.floating)):
            raise ParamsError(f"{path}.lock", f"expected a number or null, got "
                                              f"{type(lock).__name__}")
        lock = float(lock)
        if not -1.0 <= lock <= 1.0:  # also refuses NaN
            raise ParamsError(f"{path}.lock", f"must be in [-1, 1], got {lock}")
    link = value.get("link")
    if link is not None and not isinstance(link, str):
        raise ParamsError(f"{path}.link", "expected a DOF name or null")
    return DofParams(
        name=value["name"],
        threshold=_pair(f"{path}.threshold", value["threshold"], THRESHOLD_MAX, False),
        gain=_pair(f"{path}.gain", value["gain"], GAIN_MAX, True),
        mode=mode,
        enabled=enabled,
        latch=latch,
        competition=_number(f"{path}.competition", value.get("competition", 0.0),
                            COMPETITION_MAX, True),
        leak=_number(f"{path}.leak", value.get("leak", DEFAULT_LEAK), LEAK_MAX, True),
        lock=lock,
        link=link,
    )


def _check_links(dofs: Sequence[DofParams], paths: Sequence[str]) -> None:
    """A link names another DOF of the set, which is not itself linked (no chains)."""
    names = [d.name for d in dofs]
    for d, path in zip(dofs, paths):
        if d.link is None:
            continue
        if d.link == d.name:
            raise ParamsError(f"{path}.link", "a DOF cannot follow itself")
        if d.link not in names:
            raise ParamsError(f"{path}.link", f"unknown DOF {d.link!r} (this decoder has "
                                              f"{names})")
        if dofs[names.index(d.link)].link is not None:
            raise ParamsError(f"{path}.link", f"{d.link!r} follows another DOF itself; link "
                                              "to a DOF that is not linked")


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
    _check_links(ordered, [given[d.name] for d in ordered])
    return ParamSet(version, ordered)


def patched(current: ParamSet, dof: str, patch: Mapping[str, Any], version: int) -> ParamSet:
    """``current`` with a partial update of one DOF, e.g. ``{"threshold": {"pos": 0.3}}``."""
    names = current.names
    if dof not in names:
        raise ParamsError("dof", f"unknown DOF {dof!r} (this decoder has {list(names)})")
    index = names.index(dof)
    merged = current.dofs[index].to_dict()
    extra = sorted(set(patch) - {*FIELDS, "mode", "enabled", *STAGE_FIELDS})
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
    _check_links(dofs, ["" if i == index else f"dofs[{i}]" for i in range(len(dofs))])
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
    kept, except the tuned stages in ``stages`` (an optimiser's ``{"latch": [C or None per
    DOF], "competition": [c per DOF]}``)."""
    new = from_arrays(
        current.version, current.names, thresholds, gains,
        enabled=[d.enabled for d in current.dofs], modes=[d.mode for d in current.dofs],
    )
    tuned = dict(stages or {})
    unknown = sorted(set(tuned) - {"latch", "competition"})
    if unknown:
        raise ParamsError(f"stages.{unknown[0]}", "unknown stage (expected latch, competition)")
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
