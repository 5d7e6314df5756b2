"""Control of each DOF (docs/design.md, "Control"; George et al., sec. 2.11): position,
velocity, leaky and latching.

The command is the hand's position in [-1, 1]. A position DOF takes the modified output as its
command; a velocity DOF integrates it, ``command += output * top_speed * dt``, so an output of 1
drives the DOF through ``top_speed`` full ranges per second. A leaky DOF integrates with a
leak back to rest, ``command += (output * top_speed - leak * command) * dt`` (steady state
``output * top_speed / leak``: with leak = top_speed, a position command smoothed with time
constant 1/leak); a latching DOF follows the output away from rest and holds the furthest
deflection when the output falls back (a grip stays closed without effort) until an output
of the other sign takes the command there.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

import numpy as np

from ..decoder import effective_gains, state_bounds
from ..decoder import stages as registry
from ..params import DEFAULT_LEAK, LATCHING, LEAKY, MODES, POSITION, VELOCITY, ParamSet

__all__ = ["LATCHING", "LEAKY", "MODES", "POSITION", "VELOCITY", "LiveParams", "control_step",
           "latching_step"]

DEFAULT_TOP_SPEED = 1.0  # full ranges per second at output 1


def latching_step(command: np.ndarray, output: np.ndarray) -> np.ndarray:
    """Latching control: the output where it leads further from rest than the command in
    the command's direction (or the command is at rest), or has the other sign; else the
    command is held (an output of 0, or one falling back towards rest)."""
    further = (output != 0.0) & (
        (command == 0.0) | ((np.sign(output) == np.sign(command))
                            & (np.abs(output) > np.abs(command))))
    reversed_ = (output != 0.0) & (command != 0.0) & (np.sign(output) != np.sign(command))
    return np.where(further | reversed_, output, command)


def control_step(
    command: np.ndarray,
    output: np.ndarray,
    velocity: np.ndarray,
    top_speed: float,
    dt: float,
    *,
    leaky: np.ndarray | None = None,
    latching: np.ndarray | None = None,
    leak: np.ndarray | float = DEFAULT_LEAK,
) -> np.ndarray:
    """One tick of control.

    Args:
        command: (D,) previous command.
        output: (D,) modified decoder output in [-1, 1].
        velocity: (D,) bool, True where the DOF is velocity-controlled.
        top_speed: full ranges per second at |output| = 1.
        dt: tick period in seconds.
        leaky, latching: (D,) bool, True where the DOF is in that mode (None: none is).
        leak: the leaky DOFs' leak rate (1/s), scalar or (D,).

    Returns:
        (D,) new command, finite and clipped to [-1, 1].
    """
    integrated = command + output * (top_speed * dt)
    new = np.where(velocity, integrated, output)
    if leaky is not None and np.any(leaky):
        leaked = command + (output * top_speed - leak * command) * dt
        new = np.where(leaky, leaked, new)
    if latching is not None and np.any(latching):
        new = np.where(latching, latching_step(command, output), new)
    # A non-finite value never reaches the hand; safety.py counts the cause. NaN -> 0, and
    # +-inf clip to +-1: nan_to_num then clip, in a third of their time (this runs per tick).
    return np.where(np.isnan(new), 0.0, np.minimum(np.maximum(new, -1.0), 1.0))


@dataclasses.dataclass(frozen=True, eq=False)
class LiveParams:
    """The parameters one tick uses, as an immutable snapshot; the loop swaps whole snapshots.

    Attributes:
        thresholds: (D, 2) [positive, negative] thresholds.
        gains: (D, 2) [positive, negative] gains, already zeroed for disabled DOFs.
        velocity: (D,) bool, True where the DOF is velocity-controlled.
        top_speed: full ranges per second for velocity DOFs at output 1.
        version: an opaque label of where the snapshot came from (a parameter version id).
        leaky, latching: (D,) bool, True where the DOF is in that mode (None: none).
        stages: every registered stage's (D,) array by name (a name absent: off; the array
            forms of :meth:`~handtune.decoder.stages.Stage.to_array`), read-only; a stage's
            array is also ``params.<name>`` (``params.leak``: the leaky DOFs' rates).

    ``staged`` tells whether any output stage or leaky / latching mode is on; without, a
    tick is exactly ``modify`` then ``control_step`` as before stages existed.
    """

    thresholds: np.ndarray
    gains: np.ndarray
    velocity: np.ndarray
    top_speed: float = DEFAULT_TOP_SPEED
    version: str | int | None = None
    leaky: np.ndarray | None = None
    latching: np.ndarray | None = None
    stages: Mapping[str, np.ndarray] | None = None

    def __getattr__(self, name: str) -> Any:
        if name.startswith("__") or name == "stages":  # not set yet (copy, unpickling)
            raise AttributeError(name)
        stages = self.__dict__.get("stages") or {}
        if name in stages:
            return stages[name]
        raise AttributeError(name)

    def __post_init__(self) -> None:
        thresholds = np.array(self.thresholds, dtype=np.float64)
        gains = np.array(self.gains, dtype=np.float64)
        if thresholds.ndim != 2 or thresholds.shape[1] != 2:
            raise ValueError(f"thresholds: expected shape (D, 2), got {thresholds.shape}")
        d = thresholds.shape[0]
        if gains.shape != (d, 2):
            raise ValueError(f"gains: expected shape ({d}, 2), got {gains.shape}")
        if not np.all(np.isfinite(thresholds)) or np.any((thresholds < 0) | (thresholds >= 1)):
            raise ValueError("thresholds: must be finite and in [0, 1)")
        state_bounds(gains)  # validates gains: finite and >= 0
        velocity = np.array(self.velocity, dtype=bool)
        if velocity.shape != (d,):
            raise ValueError(f"velocity: expected shape ({d},), got {velocity.shape}")
        top_speed = float(self.top_speed)
        if not np.isfinite(top_speed) or top_speed <= 0:
            raise ValueError(f"top_speed: expected a positive number, got {self.top_speed}")
        modes = {name: self._array(name, getattr(self, name), d, False, bool)
                 for name in ("leaky", "latching")}
        if np.any((velocity.astype(int) + modes["leaky"] + modes["latching"]) > 1):
            raise ValueError("modes: a DOF has one mode (velocity, leaky or latching)")
        stages = self._stages(d)
        for name, value in (("thresholds", thresholds), ("gains", gains), ("velocity", velocity),
                            *modes.items()):
            value.flags.writeable = False
            object.__setattr__(self, name, value)
        object.__setattr__(self, "stages", stages)  # plain: pickled to the live process
        object.__setattr__(self, "top_speed", top_speed)
        object.__setattr__(self, "staged", bool(
            modes["leaky"].any() or modes["latching"].any()
            or any(s.is_on(stages[s.name]).any() for s in registry.stages()
                   if s.where != "mode")))

    @staticmethod
    def _array(name: str, value: Any, d: int, fill: float, dtype: type) -> np.ndarray:
        out = np.full(d, fill, dtype=dtype) if value is None else np.array(value, dtype=dtype)
        if out.shape != (d,):
            raise ValueError(f"{name}: expected shape ({d},), got {out.shape}")
        return out

    def _stages(self, d: int) -> dict[str, np.ndarray]:
        """Every registered stage's (D,) array, checked against its limits (off if absent)."""
        given = dict(self.stages or {})
        unknown = sorted(set(given) - set(registry.names()))
        if unknown:
            raise ValueError(f"stages: unknown stage {unknown[0]!r}")
        out = {}
        for stage in registry.stages():
            array = self._array(stage.name, given.get(stage.name), d, stage.fill, stage.dtype)
            stage.check_array(array)
            array.flags.writeable = False
            out[stage.name] = array
        return out

    @property
    def n_dofs(self) -> int:
        return self.thresholds.shape[0]

    @classmethod
    def build(
        cls,
        thresholds: np.ndarray,
        gains: np.ndarray,
        *,
        enabled: np.ndarray | None = None,
        modes: list[str] | tuple[str, ...] | None = None,
        top_speed: float = DEFAULT_TOP_SPEED,
        version: str | int | None = None,
        stages: dict[str, np.ndarray] | None = None,
    ) -> LiveParams:
        """From the stored form: gains of disabled DOFs are zeroed (their output is 0), and
        ``modes`` is one of :data:`MODES` per DOF (all position if None); ``stages`` the
        stage arrays (:meth:`ParamSet.stage_arrays`), None: all off."""
        gains = np.asarray(gains, dtype=np.float64)
        d = gains.shape[0] if gains.ndim == 2 else 0
        if enabled is not None:
            gains = effective_gains(gains, np.asarray(enabled, dtype=bool))
        if modes is None:
            modes = [POSITION] * d
        modes = list(modes)
        bad = [m for m in modes if m not in MODES]
        if bad:
            raise ValueError(f"modes: expected {', '.join(MODES)} per DOF, got {bad}")
        velocity = np.array([m == VELOCITY for m in modes], dtype=bool)
        leaky = np.array([m == LEAKY for m in modes], dtype=bool)
        latching = np.array([m == LATCHING for m in modes], dtype=bool)
        return cls(thresholds, gains, velocity, top_speed=top_speed, version=version,
                   leaky=leaky, latching=latching, stages=stages)

    @classmethod
    def from_params(cls, params: ParamSet, *, top_speed: float = DEFAULT_TOP_SPEED) -> LiveParams:
        """A stored parameter version as the loop's snapshot (labelled with its version)."""
        thresholds, gains, _, modes = params.arrays()
        return cls.build(thresholds, gains, modes=modes, top_speed=top_speed,
                         version=params.version, stages=params.stage_arrays())

    @classmethod
    def kalman(cls, n_dofs: int, version: str | int | None = "kf") -> LiveParams:
        """The unmodified Kalman filter: no thresholds, unit gains, position control."""
        return cls(
            np.zeros((n_dofs, 2)), np.ones((n_dofs, 2)), np.zeros(n_dofs, bool), version=version
        )

    def with_(self, **changes: object) -> LiveParams:
        """A copy with some fields replaced."""
        return dataclasses.replace(self, **changes)
