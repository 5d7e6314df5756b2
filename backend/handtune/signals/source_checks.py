"""What the monitor and a recording check of their source, continuously: every definition in
one place (docs/design.md, "Source checks").

Per stream (an LSL stream has the sender's timestamps; a simulator or replay only arrival):

- **gap**: two consecutive samples' timestamps more than :data:`GAP_S` apart, i.e. by the
  declared (nominal) rate ``round(dt * rate) - 1`` samples never came (the sender stopped, or
  the inlet's buffer overflowed). The missing samples are filled with NaN so that the frame
  clock of every stream stays the same; the fill is non-finite, so no frame it touches is kept.
- **non-finite**: a sample with NaN or +-inf in any channel (raw), a frame with one (feature
  frames). A frame is *bad* when its 300 ms window touched such a sample or a gap's fill
  (the extractors' ``last_bad_``); a feature frame right after a gap is bad too.
- **stall**: a pull finds no new sample and none has come for :data:`STALL_S` (the receiver's
  clock: our own thread being late never counts, the next pull then finds the samples).
- **rate**: the nominal rate the stream announces now (LSL's resolver, looked at every
  :data:`RECHECK_S` and whenever samples come back) is not the one the recording started with,
  or the effective rate, samples per second of the sender's timestamps over the last
  :data:`RATE_WINDOW_S` of samples without a gap, is off the nominal by more than
  :data:`RATE_TOLERANCE`.
- **clock**: a sample's timestamp before the one before it (the sender restarted or reset its
  clock): the frames that follow cannot be placed against the ones before; the effective rate
  is measured again from there.
- **channels**: the channel count the stream announces now is not the one it started with
  (liblsl then delivers nothing: it looks like a stall, with this reason).
- **frame rate** (``kind: lsl``, 30 Hz feature frames): a stream whose nominal rate is not
  within :data:`FRAME_RATE_TOLERANCE` of 30 Hz is refused when the source opens.
- **timeout**: no sample for ``source_timeout_s`` (default :data:`DEFAULT_SOURCE_TIMEOUT_S`,
  within :data:`SOURCE_TIMEOUT_RANGE_S`, a recording's setting): the recording fails.

A running recording meeting a gap, a stall, non-finite samples, a changed rate or channel
count throws away the trial in progress and pauses, the reason kept (``reason``) for the
clinician: redo, resume or cancel. Resume is refused while the source is stalled or its rate
or channel count differs (:meth:`SourceWatch.blocking`). A virtual-clock recording, which no
one watches, fails instead.
"""

from __future__ import annotations

import collections
import dataclasses
from typing import Any

import numpy as np

GAP_S = 0.25  # a jump this long between two timestamps is samples that never came
STALL_S = 1.0  # no sample for this long: stalled
RATE_TOLERANCE = 0.05  # effective vs nominal rate, relative
RATE_WINDOW_S = 2.0  # the effective rate is measured over this much of the sender's time
RECHECK_S = 2.0  # how often the announced rate and channel count are compared
FRAME_RATE_HZ = 30.0
FRAME_RATE_TOLERANCE = 0.1  # kind lsl: a nominal rate within 27 - 33 Hz
DEFAULT_SOURCE_TIMEOUT_S = 60.0
SOURCE_TIMEOUT_RANGE_S = (2.0, 900.0)
NO_DATA = "no_data"  # the channels' flag while the source is stalled
CHECKS = ("gap", "nonfinite", "stall", "rate", "clock", "channels", "timeout")


@dataclasses.dataclass(frozen=True)
class SourceProblem:
    """One finding: ``check`` (one of :data:`CHECKS`), the ``stream`` it concerns and a
    ``message`` for the clinician."""

    check: str
    stream: str
    message: str

    def to_dict(self) -> dict[str, Any]:
        return {"check": self.check, "stream": self.stream, "message": self.message}


def check_source_timeout(value: float) -> float:
    """``source_timeout_s`` checked against :data:`SOURCE_TIMEOUT_RANGE_S`."""
    lo, hi = SOURCE_TIMEOUT_RANGE_S
    if not (np.isfinite(value) and lo <= value <= hi):
        raise ValueError(f"source_timeout_s: expected {lo:g} to {hi:g} s, got {value}")
    return float(value)


def check_frame_rate(name: str, rate_hz: float) -> None:
    """Refuse a ``kind: lsl`` stream that is not ~30 Hz feature frames (ValueError)."""
    if abs(rate_hz - FRAME_RATE_HZ) > FRAME_RATE_TOLERANCE * FRAME_RATE_HZ:
        shown = "irregular (0)" if rate_hz == 0 else f"{rate_hz:g} Hz"
        raise ValueError(f"LSL stream {name!r}: nominal rate {shown}, not the 30 Hz feature "
                         f"frames of the 'lsl' source (within {FRAME_RATE_TOLERANCE:.0%}); a "
                         "raw EMG or neural stream is the 'lsl-raw' source")


class StreamWatch:
    """The timestamp checks of one LSL stream: gaps and the effective rate.

    Args:
        name: the stream's name (in messages).
        rate_hz: its nominal rate when the source opened.
        n_channels: its channel count then.
    """

    def __init__(self, name: str, rate_hz: float, n_channels: int):
        self.name, self.rate_hz, self.n_channels = name, float(rate_hz), int(n_channels)
        self.last_ts: float | None = None
        self.gaps = 0
        self.missing = 0  # samples that never came (by the nominal rate)
        self.effective_hz: float | None = None
        self.announced: tuple[float, int] | None = None  # (rate, channels) announced now
        self._run: collections.deque[tuple[float, int]] = collections.deque()  # (ts, count)
        self._count = 0
        self._rate_off = False

    def timestamps(self, ts: np.ndarray) -> tuple[list[tuple[int, int]], list[SourceProblem]]:
        """A chunk's timestamps -> the gaps in it (index of the first sample after the gap,
        samples missing before it) and the problems found (gap, rate)."""
        ts = np.asarray(ts, dtype=np.float64)
        if not len(ts):
            return [], []
        problems: list[SourceProblem] = []
        gaps: list[tuple[int, int]] = []
        # steps within the chunk, and from the last chunk's last sample (if any)
        before = ts[0] if self.last_ts is None else self.last_ts
        steps = np.diff(np.concatenate([[before], ts]))
        for j in np.flatnonzero(steps > GAP_S):
            missing = max(round(steps[j] * self.rate_hz) - 1, 0)
            gaps.append((int(j), missing))
            self.gaps += 1
            self.missing += missing
            problems.append(SourceProblem(
                "gap", self.name, f"gap: {steps[j]:.2f} s of stream {self.name!r} never came "
                f"({missing} samples at {self.rate_hz:g} Hz)"))
        back = np.flatnonzero(steps < 0)
        if len(back):
            j = int(back[0])
            problems.append(SourceProblem(
                "clock", self.name, f"clock: the timestamps of stream {self.name!r} went back "
                f"{-steps[j]:.3f} s (the sender restarted or reset its clock)"))
        cuts = [j for j, _ in gaps] + [int(j) for j in back]
        start = max(cuts) if cuts else 0
        if cuts:  # the effective rate is measured again from the first sample after a cut
            self._run.clear()
            self._count = 0
        self._count += len(ts) - start
        self._run.append((float(ts[start]), self._count - (len(ts) - start)))
        self._run.append((float(ts[-1]), self._count - 1))
        self.last_ts = float(ts[-1])
        problem = self._effective()
        if problem is not None:
            problems.append(problem)
        return gaps, problems

    def _effective(self) -> SourceProblem | None:
        run = self._run
        while len(run) > 2 and run[-1][0] - run[1][0] >= RATE_WINDOW_S:
            run.popleft()
        (t0, n0), (t1, n1) = run[0], run[-1]
        if t1 - t0 < RATE_WINDOW_S:
            return None
        self.effective_hz = (n1 - n0) / (t1 - t0)
        off = abs(self.effective_hz / self.rate_hz - 1.0) > RATE_TOLERANCE
        was, self._rate_off = self._rate_off, off
        if off and not was:
            return SourceProblem("rate", self.name, self.rate_message())
        return None

    def rate_message(self) -> str:
        return (f"rate: stream {self.name!r} delivers {self.effective_hz:.1f} samples/s by "
                f"its timestamps, the recording started at {self.rate_hz:g} Hz")

    def announce(self, rate_hz: float, n_channels: int) -> list[SourceProblem]:
        """What the stream announces now (its resolved StreamInfo) -> changed rate or
        channel count, once per change."""
        now = (float(rate_hz), int(n_channels))
        if now == self.announced:
            return []
        self.announced = now
        out = []
        if now[0] != self.rate_hz:
            out.append(SourceProblem("rate", self.name, f"rate: stream {self.name!r} now "
                                     f"announces {now[0]:g} Hz, the recording started at "
                                     f"{self.rate_hz:g} Hz"))
        if now[1] != self.n_channels:
            out.append(SourceProblem("channels", self.name, f"channels: stream {self.name!r} "
                                     f"now has {now[1]} channels, the recording started with "
                                     f"{self.n_channels}"))
        return out

    def blocking(self) -> str | None:
        """Why the stream cannot be recorded from now (a changed rate or channel count)."""
        if self.announced is not None and self.announced[0] != self.rate_hz:
            return (f"stream {self.name!r} announces {self.announced[0]:g} Hz, not "
                    f"{self.rate_hz:g} Hz")
        if self.announced is not None and self.announced[1] != self.n_channels:
            return (f"stream {self.name!r} has {self.announced[1]} channels, not "
                    f"{self.n_channels}")
        if self._rate_off:
            return self.rate_message().removeprefix("rate: ")
        return None

    def to_dict(self) -> dict[str, Any]:
        return {"gaps": self.gaps, "missing_samples": self.missing,
                "effective_rate_hz": (None if self.effective_hz is None
                                      else round(self.effective_hz, 3)),
                "announced_rate_hz": None if self.announced is None else self.announced[0],
                "announced_channels": None if self.announced is None else self.announced[1]}


class SourceWatch:
    """Arrival of samples from the whole source: stalls and the timeout.

    Args:
        name: the source (in messages).
    """

    def __init__(self, name: str):
        self.name = name
        self.last: float | None = None  # when samples last came (the receiver's clock)
        self.since: float | None = None  # when the watch (re)started: the stall's origin
        self.stalled = False

    def restart(self, now: float) -> None:
        """Count a stall from ``now`` at the latest (a recording's start)."""
        self.since = now

    def observe(self, n_samples: int, now: float) -> SourceProblem | None:
        """One pull that gave ``n_samples``: a stall problem when one begins."""
        if n_samples:
            self.last, self.stalled = now, False
            return None
        quiet = self.quiet_s(now)
        if quiet is not None and quiet >= STALL_S and not self.stalled:
            self.stalled = True
            return SourceProblem("stall", self.name, f"stall: no samples from {self.name} "
                                 f"for {quiet:.1f} s")
        return None

    def quiet_s(self, now: float) -> float | None:
        """Seconds without a sample (from the watch's start when none came since)."""
        ref = [t for t in (self.last, self.since) if t is not None]
        return None if not ref else now - max(ref)

    def timed_out(self, now: float, timeout_s: float) -> str | None:
        """The failure's message once no sample came for ``timeout_s``."""
        quiet = self.quiet_s(now)
        if quiet is None or quiet < timeout_s:
            return None
        return (f"timeout: no samples from {self.name} for {quiet:.1f} s (source_timeout_s "
                f"{timeout_s:g}); the source did not return, nothing was kept")
