"""Safety rules of the live loop (docs/design.md, "Safety rules").

The hand never moves on bad input:

- A *bad frame* — non-finite, of the wrong length, or *implausible* (a channel the filter reads
  beyond its plausible range: the training session's range widened by ``plausible_margin``
  times its span on each side, :func:`plausible_bounds`) — is never fed to the filter. The
  command is held for up to ``hold_ticks`` bad frames in a row, then ramps to rest at
  ``1 / ramp_s`` per second. A bad frame never moves the hand toward rest and back, so bad
  frames alternating with good ones cannot make it oscillate.
- When bad frames keep coming — more than ``fault_share`` of the last ``fault_window_s`` of
  ticks — the loop *latches a fault*: every command ramps to rest and stays there, whatever the
  input, until the clinician resumes (:meth:`Safety.resume`) or stops; the reason is reported.
  After a resume the commands ramp back from rest to what the decoder says (no jump).
- A source silent for up to ``stall_ticks`` ticks holds the command (the hand stays still);
  silent for longer, every command ramps to rest.
- Every command leaving the loop is finite and in [-1, 1].
"""

from __future__ import annotations

import dataclasses
import enum

import numpy as np

DEFAULT_STALL_TICKS = 5
DEFAULT_HOLD_TICKS = 3  # bad frames in a row that hold the command (100 ms at 30 Hz)
DEFAULT_RAMP_S = 0.5  # from full deflection to rest
DEFAULT_FAULT_WINDOW_S = 1.0
DEFAULT_FAULT_SHARE = 0.2
DEFAULT_PLAUSIBLE_MARGIN = 1.0  # spans of the training range allowed beyond it on each side


class Verdict(enum.Enum):
    """What the loop does with one tick's frame."""

    OK = "ok"  # decode it
    NONFINITE = "nonfinite"  # a bad frame: hold, then ramp
    IMPLAUSIBLE = "implausible"  # a bad frame: hold, then ramp
    WRONG_LENGTH = "wrong_length"  # a bad frame: hold, then ramp
    SILENT = "silent"  # hold the command
    STALLED = "stalled"  # ramp to rest


BAD_FRAMES = (Verdict.NONFINITE, Verdict.IMPLAUSIBLE, Verdict.WRONG_LENGTH)


@dataclasses.dataclass(frozen=True)
class SafetyConfig:
    """The rules' thresholds (see the module's docstring)."""

    stall_ticks: int = DEFAULT_STALL_TICKS
    hold_ticks: int = DEFAULT_HOLD_TICKS
    ramp_s: float = DEFAULT_RAMP_S
    fault_window_s: float = DEFAULT_FAULT_WINDOW_S
    fault_share: float = DEFAULT_FAULT_SHARE
    plausible_margin: float = DEFAULT_PLAUSIBLE_MARGIN

    def __post_init__(self) -> None:
        if int(self.stall_ticks) < 0:
            raise ValueError(f"stall_ticks: expected >= 0, got {self.stall_ticks}")
        if not 0 <= int(self.hold_ticks) <= 5:
            raise ValueError(f"hold_ticks: expected 0 to 5, got {self.hold_ticks}")
        for name in ("ramp_s", "fault_window_s"):
            value = getattr(self, name)
            if not np.isfinite(value) or value <= 0:
                raise ValueError(f"{name}: expected a positive number, got {value}")
        if not 0 <= self.fault_share < 1:
            raise ValueError(f"fault_share: expected a value in [0, 1), got {self.fault_share}")
        if not np.isfinite(self.plausible_margin) or self.plausible_margin < 0:
            raise ValueError(f"plausible_margin: expected >= 0, got {self.plausible_margin}")


@dataclasses.dataclass(frozen=True)
class FaultCounts:
    """Counters since the loop started."""

    nonfinite_frames: int = 0
    implausible_frames: int = 0  # a channel the filter reads beyond its plausible range
    wrong_length_frames: int = 0
    silent_ticks: int = 0  # ticks without a frame (held or ramping)
    stalls: int = 0  # episodes of silence longer than stall_ticks
    source_errors: int = 0  # exceptions raised by the source's read
    faults: int = 0  # times the loop latched a fault (bad frames kept coming)
    nonfinite_commands: int = 0  # must stay 0: a non-finite value reached the last guard


def plausible_bounds(input_range: np.ndarray, margin: float) -> tuple[np.ndarray, np.ndarray]:
    """(lower, upper) of each channel: its [min, max] over the training samples (``input_range``
    (k, 2)) widened by ``margin`` times its span on each side."""
    input_range = np.asarray(input_range, dtype=np.float64)
    span = np.maximum(input_range[:, 1] - input_range[:, 0], 1e-9)
    return input_range[:, 0] - margin * span, input_range[:, 1] + margin * span


class Safety:
    """Per-loop safety state (owned by the loop thread; not thread-safe by design, except
    :meth:`resume`, which only sets a flag the loop thread acts on).

    Args:
        n_channels: expected frame length C.
        dt: tick period in seconds.
        config: thresholds of the rules.
        watched: (k,) indices of the channels whose plausibility is checked (the filter's).
        input_range: (k, 2) training [min, max] of those channels; None: no plausibility check
            (decoder files older than it), only non-finite values are bad.
    """

    def __init__(self, n_channels: int, dt: float, config: SafetyConfig | None = None, *,
                 watched: np.ndarray | None = None, input_range: np.ndarray | None = None):
        self.n_channels = int(n_channels)
        self.dt = float(dt)
        self.config = config or SafetyConfig()
        self._watched = None if watched is None else np.asarray(watched, dtype=np.int64)
        self._bounds = (None if input_range is None or self._watched is None
                        else plausible_bounds(input_range, self.config.plausible_margin))
        self._silent_run = 0
        self._bad_run = 0
        self._window = np.zeros(max(1, round(self.config.fault_window_s / self.dt)), dtype=bool)
        self._window_index = 0
        self._fault: str | None = None
        self._resume_requested = False
        self._counts = dict(dataclasses.asdict(FaultCounts()))

    @property
    def ramp_step(self) -> float:
        """Largest change of a command per tick while ramping to rest (or back after a
        resume)."""
        return self.dt / self.config.ramp_s

    @property
    def fault(self) -> str | None:
        """Why the loop holds the hand at rest, or None."""
        return self._fault

    @property
    def bad_run(self) -> int:
        """Bad frames in a row up to now."""
        return self._bad_run

    def check(self, frame: np.ndarray | None) -> tuple[Verdict, np.ndarray | None]:
        """Classify one tick's frame (None = the source had nothing), count faults and latch a
        fault when bad frames keep coming.

        Returns the verdict and, for ``OK``, the frame as a (C,) float64 array.
        """
        verdict, array = self._classify(frame)
        if verdict is not Verdict.SILENT and verdict is not Verdict.STALLED:
            self._bad_run = self._bad_run + 1 if verdict in BAD_FRAMES else 0
        self._window[self._window_index] = verdict in BAD_FRAMES
        self._window_index = (self._window_index + 1) % len(self._window)
        bad = int(self._window.sum())
        if self._fault is None and bad > self.config.fault_share * len(self._window):
            self._counts["faults"] += 1
            self._fault = (
                f"{bad} of the last {len(self._window)} ticks brought a bad frame "
                f"(more than {self.config.fault_share:.0%}): {verdict.value.replace('_', ' ')} "
                "input"
            )
        return verdict, array

    def _classify(self, frame: np.ndarray | None) -> tuple[Verdict, np.ndarray | None]:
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
        except (TypeError, ValueError, OverflowError):
            self._counts["nonfinite_frames"] += 1
            return Verdict.NONFINITE, None
        if array.shape != (self.n_channels,):
            self._counts["wrong_length_frames"] += 1
            return Verdict.WRONG_LENGTH, None
        if not np.all(np.isfinite(array)):
            self._counts["nonfinite_frames"] += 1
            return Verdict.NONFINITE, None
        if self._bounds is not None:
            read = array[self._watched]
            if np.any(read < self._bounds[0]) or np.any(read > self._bounds[1]):
                self._counts["implausible_frames"] += 1
                return Verdict.IMPLAUSIBLE, None
        return Verdict.OK, array

    def holds(self) -> bool:
        """Whether the current run of bad frames is still short enough to hold the command."""
        return self._bad_run <= self.config.hold_ticks

    def source_error(self) -> tuple[Verdict, np.ndarray | None]:
        """The source raised: count it and treat the tick as silent."""
        self._counts["source_errors"] += 1
        return self.check(None)

    def request_resume(self) -> bool:
        """Ask the loop thread to clear a latched fault on its next tick; False when there is
        none."""
        if self._fault is None:
            return False
        self._resume_requested = True
        return True

    def take_resume(self) -> bool:
        """In the loop thread: clear a requested resume (the fault and the window of bad
        frames); True when the commands must now ramp back from rest."""
        if not self._resume_requested:
            return False
        self._resume_requested = False
        self._fault = None
        self._window[:] = False
        self._bad_run = 0
        return True

    def ramp(self, command: np.ndarray) -> np.ndarray:
        """Move every command toward 0 by at most :attr:`ramp_step`."""
        left = np.abs(command) - self.ramp_step
        # Snap rounding residue (1 - 15 * (1/15) is not 0 in floating point) to rest.
        return np.sign(command) * np.where(left > 1e-9, left, 0.0)

    def limit_rate(self, command: np.ndarray, wanted: np.ndarray) -> tuple[np.ndarray, bool]:
        """Move ``command`` toward ``wanted`` by at most :attr:`ramp_step`; also whether it
        has arrived."""
        step = np.clip(wanted - command, -self.ramp_step, self.ramp_step)
        return command + step, bool(np.all(np.abs(wanted - command) <= self.ramp_step))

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
