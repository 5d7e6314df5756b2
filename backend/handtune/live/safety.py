"""Safety rules of the live loop (docs/design.md, "Safety rules"; issue 6, "Safety").

- A non-finite or wrong-length frame yields rest for that tick (output 0: position DOFs at rest,
  velocity DOFs still) and is counted; the filter does not see it.
- A source silent for up to ``stall_ticks`` ticks holds the command (the hand stays still);
  silent for longer, every command ramps to rest at ``1 / ramp_s`` per second.
- Every command leaving the loop is finite and in [-1, 1].
"""

from __future__ import annotations

import dataclasses
import enum

import numpy as np

DEFAULT_STALL_TICKS = 5
DEFAULT_RAMP_S = 0.5  # from full deflection to rest


class Verdict(enum.Enum):
    """What the loop does with one tick's frame."""

    OK = "ok"  # decode it
    NONFINITE = "nonfinite"  # rest for this tick
    WRONG_LENGTH = "wrong_length"  # rest for this tick
    SILENT = "silent"  # hold the command
    STALLED = "stalled"  # ramp to rest


@dataclasses.dataclass(frozen=True)
class SafetyConfig:
    """``stall_ticks``: silent ticks tolerated before the ramp; ``ramp_s``: seconds from full
    deflection to rest."""

    stall_ticks: int = DEFAULT_STALL_TICKS
    ramp_s: float = DEFAULT_RAMP_S

    def __post_init__(self) -> None:
        if int(self.stall_ticks) < 0:
            raise ValueError(f"stall_ticks: expected >= 0, got {self.stall_ticks}")
        if not np.isfinite(self.ramp_s) or self.ramp_s <= 0:
            raise ValueError(f"ramp_s: expected a positive number, got {self.ramp_s}")


@dataclasses.dataclass(frozen=True)
class FaultCounts:
    """Counters since the loop started."""

    nonfinite_frames: int = 0
    wrong_length_frames: int = 0
    silent_ticks: int = 0  # ticks without a frame (held or ramping)
    stalls: int = 0  # episodes of silence longer than stall_ticks
    source_errors: int = 0  # exceptions raised by the source's read
    nonfinite_commands: int = 0  # must stay 0: a non-finite value reached the last guard


class Safety:
    """Per-loop safety state (owned by the loop thread; not thread-safe by design).

    Args:
        n_channels: expected frame length C.
        dt: tick period in seconds.
        config: thresholds of the rules.
    """

    def __init__(self, n_channels: int, dt: float, config: SafetyConfig | None = None):
        self.n_channels = int(n_channels)
        self.dt = float(dt)
        self.config = config or SafetyConfig()
        self._silent_run = 0
        self._counts = dict(dataclasses.asdict(FaultCounts()))

    @property
    def ramp_step(self) -> float:
        """Largest change of a command per tick while ramping to rest."""
        return self.dt / self.config.ramp_s

    def check(self, frame: np.ndarray | None) -> tuple[Verdict, np.ndarray | None]:
        """Classify one tick's frame (None = the source had nothing) and count faults.

        Returns the verdict and, for ``OK``, the frame as a (C,) float64 array.
        """
        if frame is None:
            self._silent_run += 1
            self._counts["silent_ticks"] += 1
            if self._silent_run == self.config.stall_ticks + 1:
                self._counts["stalls"] += 1
            if self._silent_run > self.config.stall_ticks:
                return Verdict.STALLED, None
            return Verdict.SILENT, None
        self._silent_run = 0
        try:
            array = np.asarray(frame, dtype=np.float64)
        except (TypeError, ValueError):
            self._counts["nonfinite_frames"] += 1
            return Verdict.NONFINITE, None
        if array.shape != (self.n_channels,):
            self._counts["wrong_length_frames"] += 1
            return Verdict.WRONG_LENGTH, None
        if not np.all(np.isfinite(array)):
            self._counts["nonfinite_frames"] += 1
            return Verdict.NONFINITE, None
        return Verdict.OK, array

    def source_error(self) -> tuple[Verdict, None]:
        """The source raised: count it and treat the tick as silent."""
        self._counts["source_errors"] += 1
        return self.check(None)

    def ramp(self, command: np.ndarray) -> np.ndarray:
        """Move every command toward 0 by at most :attr:`ramp_step`."""
        left = np.abs(command) - self.ramp_step
        # Snap rounding residue (1 - 15 * (1/15) is not 0 in floating point) to rest.
        return np.sign(command) * np.where(left > 1e-9, left, 0.0)

    def guard(self, command: np.ndarray) -> np.ndarray:
        """Last line: finite (non-finite -> rest, counted) and clipped to [-1, 1]."""
        command = np.asarray(command, dtype=np.float64)
        bad = ~np.isfinite(command)
        if bad.any():
            self._counts["nonfinite_commands"] += 1
            command = np.where(bad, 0.0, command)
        return np.clip(command, -1.0, 1.0)

    def counts(self) -> FaultCounts:
        return FaultCounts(**self._counts)
