"""A cued recording: the paradigm's cue frame by frame, what the participant did, kept exactly
(docs/design.md, "Signals and recording").

:class:`CuePlan` is the paradigm of George et al. (sections 2.4-2.5) as a list of *units*, one
per trial: ``rest_s`` at rest, then the cue window (a ``ramp_s`` minimum-jerk ramp to the
movement's target, ``hold_s`` hold, a ``ramp_s`` return), and one more ``rest_s`` after the
last. Played without interruption it is :func:`handtune.simulate.cue_trajectory` (the same
trial bounds and labels; the cue to rounding, 1e-13). ``order``: ``blocked`` (every trial of a movement in a row, as the paper did) or
``interleaved`` (rounds of every movement once, in the given order).

:class:`RecordingRun` consumes the source's 30 Hz feature frames one by one and owns the cue:
frame k of the source is recorded with the cue the plan gives it at that moment, and the cue
of the next frame is what the hand shows next (:meth:`RecordingRun.next_cue`). Only whole units
are kept: a **pause** throws away the unit in progress (the hand rests; frames are counted,
not kept) and **resume** starts it again from its rest; **redo** throws away the trial whose
cue last began (the unit in progress if its cue has begun, else the last kept one and the
partial one) and records it again; **cancel** keeps nothing. A problem of the source
(:mod:`.source_checks`: a gap, a stall, non-finite samples, a changed rate or channel count)
**interrupts**: the unit in progress is thrown away as by a pause, and the reason is kept
(``reason``) until the clinician resumes. Every kept frame remembers the source frame it came
from (``source_frames``), so the session's features are the source's, row for row, and its
cue is the one shown for that frame.
"""

from __future__ import annotations

import dataclasses
import datetime
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from ..movements import DOF_NAMES, MOVEMENTS_13, TRAINING, movement_label, movement_target
from ..session import Session
from .raw_writer import RawWriter  # noqa: F401 - importable from here as before
from .source_checks import DEFAULT_SOURCE_TIMEOUT_S, check_source_timeout

ORDERS = ("blocked", "interleaved")
CLOCKS = ("real", "virtual")
RATE_HZ = 30.0
DEFAULT_RAW_MAX_BYTES = 1024**3  # raw signals kept with a recording, at most


def _min_jerk(u: np.ndarray) -> np.ndarray:
    u = np.clip(u, 0.0, 1.0)
    return u**3 * (10.0 - 15.0 * u + 6.0 * u**2)


@dataclasses.dataclass(frozen=True)
class RecordingConfig:
    """What to cue. ``movements``: labels (``"thumb_flex-"``), default the paper's 13;
    ``source_timeout_s``: a source that gives no sample for this long fails the recording."""

    movements: tuple[str, ...] = tuple(label for label, _ in MOVEMENTS_13)
    trials: int = TRAINING.trials  # the paper's training session (movements.TRAINING)
    ramp_s: float = TRAINING.ramp_s
    hold_s: float = TRAINING.hold_s
    rest_s: float = TRAINING.rest_s
    order: str = "blocked"
    rate_hz: float = RATE_HZ
    source_timeout_s: float = DEFAULT_SOURCE_TIMEOUT_S

    def __post_init__(self) -> None:
        if not self.movements:
            raise ValueError("movements: empty")
        for i, label in enumerate(self.movements):
            try:
                movement_target(label)
            except ValueError as exc:
                raise ValueError(f"movements[{i}]: {exc}") from None
        if int(self.trials) != self.trials or self.trials < 1:
            raise ValueError(f"trials: expected a positive integer, got {self.trials}")
        if self.order not in ORDERS:
            raise ValueError(f"order: expected one of {ORDERS}, got {self.order!r}")
        for name in ("ramp_s", "hold_s", "rest_s"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"{name}: expected a finite value >= 0, got {value}")
        if self.ramp_s <= 0:
            raise ValueError("ramp_s: expected a value > 0")
        check_source_timeout(self.source_timeout_s)


class CuePlan:
    """The units of a recording and the cue of each of their frames."""

    def __init__(self, config: RecordingConfig):
        self.config = c = config
        rate = c.rate_hz
        self.n_ramp = max(round(c.ramp_s * rate), 1)
        self.n_hold = round(c.hold_s * rate)
        self.n_rest = round(c.rest_s * rate)
        self.n_window = 2 * self.n_ramp + self.n_hold
        self.unit_frames = self.n_rest + self.n_window
        labels = list(c.movements)
        if c.order == "blocked":
            order = [m for m in labels for _ in range(c.trials)]
        else:
            order = [m for _ in range(c.trials) for m in labels]
        self.labels = [movement_label(movement_target(m)) for m in order]
        self.targets = np.stack([movement_target(m) for m in order])
        j = np.arange(self.n_window) + 0.5  # sample centres, as cue_trajectory
        self.profile = np.minimum(_min_jerk(j / self.n_ramp),
                                  _min_jerk((self.n_window - j) / self.n_ramp))

    @property
    def n_units(self) -> int:
        return len(self.labels)

    @property
    def total_frames(self) -> int:
        """Frames of the whole plan played without interruption."""
        return self.n_units * self.unit_frames + self.n_rest

    def cue(self, unit: int, pos: int) -> np.ndarray:
        """(6,) cue of frame ``pos`` of ``unit`` (``unit == n_units``: the final rest)."""
        if unit >= self.n_units or pos < self.n_rest:
            return np.zeros(len(DOF_NAMES))
        return self.profile[pos - self.n_rest] * self.targets[unit]

    def phase(self, unit: int, pos: int) -> tuple[str, int]:
        """(phase, frames left in it) at frame ``pos`` of ``unit``: ``rest`` (before the cue),
        ``ramp``, ``hold``, ``return``, or ``final`` (the rest after the last trial)."""
        if unit >= self.n_units:
            return "final", self.n_rest - pos
        if pos < self.n_rest:
            return "rest", self.n_rest - pos
        j = pos - self.n_rest
        if j < self.n_ramp:
            return "ramp", self.n_ramp - j
        if j < self.n_ramp + self.n_hold:
            return "hold", self.n_ramp + self.n_hold - j
        return "return", self.n_window - j


class RecordingRun:
    """The state of one recording, frame by frame (used by one thread).

    Args:
        plan: what to cue.
        n_features: columns of the source's frames.
        warmup: source frames to skip before the first unit (the extractors settling).
    """

    def __init__(self, plan: CuePlan, n_features: int, *, warmup: int = 0):
        self.plan = plan
        self.n_features = int(n_features)
        self.warmup = int(warmup)
        self.state = "running"  # running, paused, complete, cancelled
        self.unit = 0
        self.pos = 0
        self.committed = 0  # frames of the kept units
        capacity = plan.total_frames + 64
        self._features = np.zeros((capacity, self.n_features))
        self._cue = np.zeros((capacity, len(DOF_NAMES)))
        self._source = np.zeros(capacity, dtype=np.int64)
        self.trials: list[tuple[int, int, str]] = []  # kept trials: [start, stop) and label
        self.timeline: list[np.ndarray] = []  # the cue of every source frame (as recorded)
        self.source_frames = 0  # frames the source gave since the recording began
        self.discarded = 0  # frames recorded, then thrown away (pause, redo)
        self.paused_frames = 0
        self.redos = 0
        self.pauses = 0
        self.events: list[dict[str, Any]] = []
        self.reason: dict[str, Any] | None = None  # why the source checks paused it
        self.interruptions: list[dict[str, Any]] = []

    # -- frames -----------------------------------------------------------------------------
    def next_cue(self) -> np.ndarray:
        """The cue for the next frame: what the hand shows now."""
        if self.state != "running" or self.source_frames < self.warmup:
            return np.zeros(len(DOF_NAMES))
        return self.plan.cue(self.unit, self.pos)

    def push(self, frames: np.ndarray) -> None:
        """Record the source's next frames (each with the cue the plan gives it now)."""
        for frame in np.asarray(frames, dtype=np.float64).reshape(-1, self.n_features):
            self._push(frame)

    def _push(self, frame: np.ndarray) -> None:
        k = self.source_frames
        self.source_frames += 1
        if self.state in ("complete", "cancelled"):
            return
        if k < self.warmup or self.state == "paused":
            if self.state == "paused":
                self.paused_frames += 1
            self.timeline.append(np.zeros(len(DOF_NAMES)))
            return
        cue = self.plan.cue(self.unit, self.pos)
        self.timeline.append(cue)
        row = self.committed + self.pos
        if row >= len(self._features):
            self._grow()
        self._features[row] = frame
        self._cue[row] = cue
        self._source[row] = k
        self.pos += 1
        plan = self.plan
        if self.unit < plan.n_units and self.pos == plan.unit_frames:
            start = self.committed + plan.n_rest
            self.trials.append((start, start + plan.n_window, plan.labels[self.unit]))
            self.committed += plan.unit_frames
            self.unit += 1
            self.pos = 0
        elif self.unit == plan.n_units and self.pos == plan.n_rest:
            self.committed += plan.n_rest
            self.state = "complete"

    def _grow(self) -> None:
        n = len(self._features)
        self._features = np.concatenate([self._features, np.zeros((n, self.n_features))])
        self._cue = np.concatenate([self._cue, np.zeros((n, len(DOF_NAMES)))])
        self._source = np.concatenate([self._source, np.zeros(n, dtype=np.int64)])

    # -- the clinician's commands (applied between frames) ----------------------------------
    def _event(self, kind: str) -> None:
        self.events.append({"event": kind, "source_frame": self.source_frames,
                            "unit": self.unit})

    def pause(self) -> bool:
        if self.state != "running":
            return False
        self.discarded += self.pos
        self.pos = 0
        self.state = "paused"
        self.pauses += 1
        self._event("pause")
        return True

    def resume(self) -> bool:
        if self.state != "paused":
            return False
        self.state = "running"
        self.reason = None
        self._event("resume")
        return True

    def interrupt(self, problem: Mapping[str, Any]) -> bool:
        """A problem of the source: throw the unit in progress away and pause (as
        :meth:`pause`), keeping ``problem`` as the reason; when already paused the reason
        is the newest problem. False when the recording is over."""
        if self.state not in ("running", "paused"):
            return False
        if self.state == "running":
            self.discarded += self.pos
            self.pos = 0
            self.state = "paused"
        self.reason = {**problem, "source_frame": self.source_frames, "unit": self.unit}
        self.interruptions.append(self.reason)
        self.events.append({"event": "interrupted", "source_frame": self.source_frames,
                            "unit": self.unit, "check": problem.get("check")})
        return True

    def redo(self) -> bool:
        """Record the trial whose cue last began again (from its rest)."""
        if self.state not in ("running", "paused"):
            return False
        plan = self.plan
        began = self.unit < plan.n_units and self.pos >= plan.n_rest and self.state == "running"
        self.discarded += self.pos
        self.pos = 0
        if not began and self.unit > 0:
            self.unit -= 1
            self.committed -= plan.unit_frames
            self.discarded += plan.unit_frames
            self.trials.pop()
        self.redos += 1
        self._event("redo")
        return True

    def cancel(self) -> None:
        self.state = "cancelled"
        self._event("cancel")
        self._features = np.zeros((0, self.n_features))

    # -- progress ---------------------------------------------------------------------------
    @property
    def progress(self) -> float:
        plan = self.plan
        done = self.unit * plan.unit_frames + self.pos
        return 1.0 if self.state == "complete" else min(done / plan.total_frames, 1.0)

    def describe(self) -> dict[str, Any]:
        """What the clinician's and the participant's pages show."""
        plan = self.plan
        unit = min(self.unit, plan.n_units - 1)
        phase, left = plan.phase(self.unit, self.pos)
        if self.state == "paused":
            phase = "paused"
        elif self.source_frames < self.warmup:
            phase, left = "settling", self.warmup - self.source_frames
        if self.state == "complete":
            phase, left = "done", 0
        rate = plan.config.rate_hz
        starts_in = None
        if phase in ("rest", "settling"):
            starts_in = (left + (plan.n_rest if phase == "settling" else 0)) / rate
        return {
            "trial": unit + 1,
            "n_trials": plan.n_units,
            "movement": plan.labels[unit],
            "next_movement": (plan.labels[self.unit + 1]
                              if self.unit + 1 < plan.n_units else None),
            "phase": phase,
            "phase_left_s": round(left / rate, 3),
            "starts_in_s": None if starts_in is None else round(starts_in, 3),
            "trials_done": len(self.trials),
            "progress": round(self.progress, 4),
            "redos": self.redos,
            "pauses": self.pauses,
            "discarded_frames": self.discarded,
            "source_frames": self.source_frames,
            "reason": None if self.state != "paused" else self.reason,
            "interruptions": len(self.interruptions),
        }

    # -- the result -------------------------------------------------------------------------
    def source_index(self) -> np.ndarray:
        """(T,) the source frame of each kept frame."""
        return self._source[: self.committed].copy()

    def segments(self) -> list[list[int]]:
        """``[session_start, source_start, n_frames]`` of each contiguous run of kept frames."""
        src = self.source_index()
        if not len(src):
            return []
        cuts = np.flatnonzero(np.diff(src) != 1) + 1
        starts = np.concatenate([[0], cuts])
        stops = np.concatenate([cuts, [len(src)]])
        return [[int(a), int(src[a]), int(b - a)] for a, b in zip(starts, stops)]

    def session(self, *, channel_kinds: Sequence[str], channel_names: Sequence[str],
                meta: Mapping[str, Any]) -> Session:
        """The kept units as a format-1 session (only when complete)."""
        if self.state != "complete":
            raise RuntimeError(f"recording: {self.state}, not complete")
        n = self.committed
        bounds = np.array([[a, b] for a, b, _ in self.trials], dtype=np.int64).reshape(-1, 2)
        return Session(
            features=self._features[:n].copy(),
            kinematics=self._cue[:n].copy(),
            rate_hz=self.plan.config.rate_hz,
            trial_bounds=bounds,
            channel_kinds=tuple(channel_kinds),
            dof_names=DOF_NAMES,
            channel_names=tuple(channel_names),
            trial_movements=tuple(label for _, _, label in self.trials),
            meta=dict(meta),
        )

    def bookkeeping(self) -> dict[str, Any]:
        """The numbers the session's ``meta["recording"]`` keeps."""
        return {
            "source_frames": self.source_frames,
            "warmup_frames": self.warmup,
            "kept_frames": self.committed,
            "discarded_frames": self.discarded,
            "paused_frames": self.paused_frames,
            "redos": self.redos,
            "pauses": self.pauses,
            "segments": self.segments(),
            "events": list(self.events),
            "interruptions": list(self.interruptions),
        }


def utc_now() -> str:
    return datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")
