"""Position / velocity control of each DOF (docs/design.md, "Control"; George et al., sec. 2.11).

The command is the hand's position in [-1, 1]. A position DOF takes the modified output as its
command; a velocity DOF integrates it, ``command += output * top_speed * dt``, so an output of 1
drives the DOF through ``top_speed`` full ranges per second.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..decoder import effective_gains, state_bounds
from ..params import MODES, POSITION, VELOCITY, ParamSet

__all__ = ["MODES", "POSITION", "VELOCITY", "LiveParams", "control_step"]

DEFAULT_TOP_SPEED = 1.0  # full ranges per second at output 1


def control_step(
    command: np.ndarray,
    output: np.ndarray,
    velocity: np.ndarray,
    top_speed: float,
    dt: float,
) -> np.ndarray:
    """One tick of control.

    Args:
        command: (D,) previous command.
        output: (D,) modified decoder output in [-1, 1].
        velocity: (D,) bool, True where the DOF is velocity-controlled.
        top_speed: full ranges per second at |output| = 1.
        dt: tick period in seconds.

    Returns:
        (D,) new command, finite and clipped to [-1, 1].
    """
    integrated = command + output * (top_speed * dt)
    new = np.where(velocity, integrated, output)
    # A non-finite value never reaches the hand; safety.py counts the cause.
    return np.clip(np.nan_to_num(new, nan=0.0, posinf=1.0, neginf=-1.0), -1.0, 1.0)


@dataclasses.dataclass(frozen=True, eq=False)
class LiveParams:
    """The parameters one tick uses, as an immutable snapshot; the loop swaps whole snapshots.

    Attributes:
        thresholds: (D, 2) [positive, negative] thresholds.
        gains: (D, 2) [positive, negative] gains, already zeroed for disabled DOFs.
        velocity: (D,) bool, True where the DOF is velocity-controlled.
        top_speed: full ranges per second for velocity DOFs at output 1.
        version: an opaque label of where the snapshot came from (a parameter version id).
    """

    thresholds: np.ndarray
    gains: np.ndarray
    velocity: np.ndarray
    top_speed: float = DEFAULT_TOP_SPEED
    version: str | int | None = None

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
        for name, value in (("thresholds", thresholds), ("gains", gains), ("velocity", velocity)):
            value.flags.writeable = False
            object.__setattr__(self, name, value)
        object.__setattr__(self, "top_speed", top_speed)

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
    ) -> LiveParams:
        """From the stored form: gains of disabled DOFs are zeroed (their output is 0), and
        ``modes`` is a ``"position"`` / ``"velocity"`` string per DOF (all position if None)."""
        gains = np.asarray(gains, dtype=np.float64)
        d = gains.shape[0] if gains.ndim == 2 else 0
        if enabled is not None:
            gains = effective_gains(gains, np.asarray(enabled, dtype=bool))
        if modes is None:
            velocity = np.zeros(d, dtype=bool)
        else:
            modes = list(modes)
            bad = [m for m in modes if m not in MODES]
            if bad:
                raise ValueError(f"modes: expected {' or '.join(MODES)} per DOF, got {bad}")
            velocity = np.array([m == VELOCITY for m in modes], dtype=bool)
        return cls(thresholds, gains, velocity, top_speed=top_speed, version=version)

    @classmethod
    def from_params(cls, params: ParamSet, *, top_speed: float = DEFAULT_TOP_SPEED) -> LiveParams:
        """A stored parameter version as the loop's snapshot (labelled with its version)."""
        thresholds, gains, _, modes = params.arrays()
        return cls.build(thresholds, gains, modes=modes, top_speed=top_speed,
                         version=params.version)

    @classmethod
    def kalman(cls, n_dofs: int, version: str | int | None = "kf") -> LiveParams:
        """The unmodified Kalman filter: no thresholds, unit gains, position control."""
        return cls(
            np.zeros((n_dofs, 2)), np.ones((n_dofs, 2)), np.zeros(n_dofs, bool), version=version
        )

    def with_(self, **changes: object) -> LiveParams:
        """A copy with some fields replaced."""
        return dataclasses.replace(self, **changes)
