"""The acquisition thread: one source pulled into the signal monitor, a ring of the last
seconds for the raw traces, and an optional recording; the source checked continuously
(:mod:`.source_checks`): the monitor says when no data comes, a recording pauses on a
problem and fails once the source has not returned within its ``source_timeout_s``
(docs/design.md, "Signals and recording")."""

from __future__ import annotations

import collections
import logging
import threading
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from ..clock import RealClock, VirtualClock
from ..evaluate.metrics import HOLD_WINDOW
from ..movements import DOF_NAMES
from .adapters import make_adapter
from .monitor import SignalMonitor
from .recording import utc_now
from .recording_job import COMMAND_TIMEOUT_S, RecordingJob, Refusal
from .source_checks import FRAME_RATE_HZ, NO_DATA, SourceProblem, SourceWatch
from .sources import SourceError

log = logging.getLogger(__name__)

WAIT_S = 0.05  # how long a pull waits for data (the longest a command waits too)
TRACE_S = 2.0  # raw traces kept for the page


class _Ring:
    """The last ``seconds`` of one stream's samples."""

    def __init__(self, rate_hz: float, n_channels: int, seconds: float):
        self.rate_hz = rate_hz
        self.data = np.zeros((max(int(rate_hz * seconds), 1), n_channels), np.float32)
        self.filled = 0
        self.at = 0

    def push(self, x: np.ndarray) -> None:
        n = len(self.data)
        if len(x) >= n:
            self.data[:] = x[-n:]
            self.at, self.filled = 0, n
            return
        first = min(n - self.at, len(x))
        self.data[self.at : self.at + first] = x[:first]
        self.data[: len(x) - first] = x[first:]
        self.at = (self.at + len(x)) % n
        self.filled = min(self.filled + len(x), n)

    def last(self, samples: int) -> np.ndarray:
        samples = min(samples, self.filled)
        index = (self.at - samples + np.arange(samples)) % len(self.data)
        return self.data[index]



class Acquisition:
    """One source, pulled by one thread, into the monitor and an optional recording.

    Args:
        spec: the source (a checked, picklable spec).
        clock: ``real`` or ``virtual``.
        viewer: where the cue is shown (a :class:`handtune.viewer.Viewer`), or None.
    """

    def __init__(self, spec: Mapping[str, Any], *, clock: str = "real", viewer: Any = None,
                 window: float = HOLD_WINDOW, trace_s: float = TRACE_S):
        self.spec = dict(spec)
        self.clock_kind = clock
        self.viewer = viewer
        self.window = window
        self.trace_s = trace_s
        self.adapter = make_adapter(spec)
        self.state = "idle"
        self.error: str | None = None
        self.started: str | None = None
        self.recording: RecordingJob | None = None
        self.monitor: SignalMonitor | None = None
        self.counts: dict[str, int] = {}
        self.seq = 0
        self._rings: list[_Ring] = []
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()
        self._snapshot: dict[str, Any] = {"seq": 0, "levels": [], "flags": []}
        self._pending: tuple[RecordingJob, threading.Event] | None = None
        self._clock = VirtualClock() if clock == "virtual" else RealClock()
        self.watch = SourceWatch(f"source {self.spec.get('kind')}")
        self.problem: dict[str, Any] | None = None  # the latest finding of the checks

    def open(self) -> None:
        """Open the source (in the caller: a failure is the caller's error)."""
        try:
            self.adapter.open()
        except (SourceError, OSError, ValueError, RuntimeError) as exc:
            raise Refusal(422, f"source {self.spec.get('kind')}: {exc}") from None
        a = self.adapter
        self.monitor = SignalMonitor(a.channels, [(r, a.raw) for r in a.rates])
        by_stream = collections.Counter(c.stream for c in a.channels)
        self._rings = [_Ring(r, by_stream[s], self.trace_s) for s, r in enumerate(a.rates)]
        self.counts = dict.fromkeys(a.keys, 0)
        n = len(a.channels)
        self._snapshot = {"seq": 0, "levels": [None] * n, "flags": [[] for _ in range(n)],
                          "settled": False, "no_data": False}

    def start(self) -> None:
        self.state = "running"
        self.started = utc_now()
        self.watch.restart(self._clock.now())
        self._thread = threading.Thread(target=self._main, daemon=True,
                                        name=f"handtune-acquire-{self.spec.get('kind')}")
        self._thread.start()

    def stop(self, timeout: float = 3.0) -> None:
        self._stop.set()
        thread = self._thread
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout)
        if self.state == "running":
            self.state = "stopped"

    @property
    def running(self) -> bool:
        return self.state == "running"

    def attach(self, job: RecordingJob) -> None:
        """Record from the next block on: the acquisition's thread takes the job between two
        blocks (so that its first sample is a frame boundary of every stream)."""
        with self._lock:
            if self.recording is not None and self.recording.active:
                raise Refusal(409, f"recording {self.recording.id} is running on this source")
            thread = self._thread
            if thread is None or not thread.is_alive():
                self._take(job)
                return
            taken = threading.Event()
            self._pending = (job, taken)
        if not taken.wait(COMMAND_TIMEOUT_S):
            self._pending = None
            raise Refusal(503, "recording: the acquisition did not start the recording within "
                               f"{COMMAND_TIMEOUT_S:g} s")

    def _take(self, job: RecordingJob) -> None:
        job.begin(self.counts)
        self.watch.restart(self._clock.now())  # a stall counts from the recording's start
        self.recording = job
        self._show(job.run.next_cue(), job)

    def _main(self) -> None:
        clock = self._clock
        period = 1.0 / FRAME_RATE_HZ
        a = self.adapter
        try:
            start, slot = clock.now(), 0
            while not self._stop.is_set():
                pending, self._pending = self._pending, None
                if pending is not None:  # between two blocks: the job starts at these counts
                    self._take(pending[0])
                    pending[1].set()
                job = self.recording
                if a.paced:
                    if clock.wait_until(start + slot * period, self._stop):
                        break
                    slot += 1
                    target = job.run.next_cue() if job is not None and job.active else None
                    block = a.pull(0.0, target)
                else:
                    block = a.pull(WAIT_S, None)
                self._consume(block, self._check(block, clock.now()))
                if self.clock_kind == "virtual" and job is not None and not job.active:
                    break  # a virtual acquisition lives for its recording
        except Exception as exc:
            log.exception("acquisition %s failed", self.spec.get("kind"))
            self.error = f"{type(exc).__name__}: {exc}"
            self.state = "failed"
            job = self.recording
            if job is not None:
                job.fail(f"the source failed: {self.error}")
        finally:
            try:
                a.close()
            except Exception:
                log.debug("adapter close failed", exc_info=True)
            job = self.recording
            if job is not None and job.active:
                job.fail(self.error or "the acquisition stopped")
            if self.state == "running":
                self.state = "stopped"

    def _check(self, block: Mapping[str, np.ndarray], now: float) -> list[SourceProblem]:
        """The source checks of one pull (:mod:`.source_checks`): the adapter's findings, a
        stall, the monitor's "no data", and the recording's timeout."""
        a = self.adapter
        was = self.watch.stalled
        stall = self.watch.observe(sum(len(x) for x in block.values()), now)
        if was and not self.watch.stalled:  # samples again: what does the stream announce?
            a.recheck_soon()
        problems = a.take_problems(now) + ([stall] if stall is not None else [])
        if problems:
            self.problem = {**problems[-1].to_dict(), "at": utc_now()}
        if was != self.watch.stalled:
            self._no_data(self.watch.stalled)
        job = self.recording
        if job is not None and job.active:
            quiet = self.watch.quiet_s(now)
            reasons = [f"no samples from the source for {quiet:.1f} s"
                       if self.watch.stalled and quiet is not None else None, a.blocking()]
            job.blocked = "; ".join(r for r in reasons if r) or None
            failure = self.watch.timed_out(now, job.config.source_timeout_s)
            if failure is not None:
                job.fail(failure)  # the hand rests at the next _consume
        return problems

    def _no_data(self, stalled: bool) -> None:
        """The monitor's levels and flags while no data comes: none, and the flag
        ``no_data`` on every channel (a new ``seq``, so the page hears of it)."""
        self.seq += 1
        monitor = self.monitor
        n = len(self.adapter.channels)
        if stalled or monitor is None:
            self._snapshot = {"seq": self.seq, "levels": [None] * n,
                              "flags": [[NO_DATA] for _ in range(n)],
                              "settled": False, "no_data": True}
        else:
            self._snapshot = {"seq": self.seq, "levels": monitor.levels(),
                              "flags": monitor.flags(), "settled": monitor.settled,
                              "no_data": False}

    def _consume(self, block: Mapping[str, np.ndarray],
                 problems: Sequence[SourceProblem] = ()) -> None:
        monitor = self.monitor
        assert monitor is not None
        updated = False
        for s, key in enumerate(self.adapter.keys):
            x = block.get(key)
            if x is None or not len(x):
                continue
            self.counts[key] += len(x)
            self._rings[s].push(x)
            updated |= monitor.push(s, x, update=False)
        # Once every stream's samples of the block are in. A virtual acquisition lives for its
        # recording and nobody watches its monitor: judging 720 channels per bin was 90 % of
        # a virtual recording's time (21x real time; issue 24).
        if updated and self.clock_kind != "virtual":
            monitor.update()
            self.seq += 1
            self._snapshot = {"seq": self.seq, "levels": monitor.levels(),
                              "flags": monitor.flags(), "settled": monitor.settled,
                              "no_data": False}
        job = self.recording
        if job is not None:
            if job.active:
                if job.consume(block, problems):
                    self._show(job.run.next_cue(), job)
            else:
                job._apply_commands()  # a cancel after the end still answers
                if job.state in ("cancelled", "failed", "saving", "saved") and job.shown >= 0:
                    self._rest(job)

    def _show(self, cue: np.ndarray, job: RecordingJob) -> None:
        job.cue = np.asarray(cue, dtype=np.float64)
        job.cue_frame = job.run.source_frames  # the source frame this cue is for
        job.shown += 1
        if self.viewer is not None:
            try:
                self.viewer.show(dict(zip(DOF_NAMES, job.cue.tolist())), None, self.window)
            except Exception:
                log.debug("viewer show failed", exc_info=True)

    def _rest(self, job: RecordingJob) -> None:
        job.shown = -1  # once
        job.cue = np.zeros(len(DOF_NAMES))
        if self.viewer is not None:
            try:
                self.viewer.show(dict.fromkeys(DOF_NAMES, 0.0), None, self.window)
            except Exception:
                log.debug("viewer rest failed", exc_info=True)

    # -- what the page reads ---------------------------------------------------------------------
    def levels(self) -> dict[str, Any]:
        return {**self._snapshot, "state": self.state}

    def status(self, excluded: set[str]) -> dict[str, Any]:
        a, monitor = self.adapter, self.monitor
        no_data = self.watch.stalled
        levels = monitor.levels() if monitor is not None and not no_data else []
        flags = monitor.flags() if monitor is not None and not no_data else []
        quiet = self.watch.quiet_s(self._clock.now())
        checks = a.stream_checks() if self.running else {}
        channels = [{"index": c.index, "name": c.name, "kind": c.kind,
                     "rate_hz": c.rate_hz,
                     "level": levels[c.index] if levels else None,
                     "flags": flags[c.index] if flags else ([NO_DATA] if no_data else []),
                     "excluded": c.name in excluded}
                    for c in getattr(a, "channels", [])]
        job = self.recording
        return {
            "state": self.state,
            "source": a.describe(),
            "clock": self.clock_kind,
            "rate_hz": a.rates[0] if a.rates else None,
            "raw": a.raw,
            "streams": [{"key": k, "rate_hz": r, "samples": self.counts.get(k, 0),
                         **checks.get(k, {})}
                        for k, r in zip(a.keys, a.rates)],
            "no_data": no_data,
            "last_sample_s": None if quiet is None else round(quiet, 3),
            "problem": self.problem,
            "n_features": len(getattr(a, "feature_names", [])),
            "settled": bool(monitor is not None and monitor.settled and not no_data),
            "seq": self.seq,
            "started": self.started,
            "error": self.error,
            "recording": job.id if job is not None and job.active else None,
            "channels": channels,
        }

    def traces(self, channels: Sequence[int], seconds: float, max_points: int) -> dict[str, Any]:
        a = self.adapter
        if not getattr(a, "channels", None):
            raise Refusal(409, "signals: the source is not open")
        n = len(a.channels)
        out: dict[str, Any] = {"seconds": seconds, "traces": []}
        for c in channels:
            if not 0 <= c < n:
                raise Refusal(422, f"channels: {c} is outside [0, {n})")
            ch = a.channels[c]
            ring = self._rings[ch.stream]
            column = sum(1 for other in a.channels[: c] if other.stream == ch.stream)
            x = ring.last(int(seconds * ring.rate_hz))[:, column].astype(np.float64)
            step = max(1, int(np.ceil(len(x) / max_points)))
            usable = len(x) // step * step
            blocks = x[len(x) - usable :].reshape(-1, step) if usable else np.zeros((0, 1))
            t0 = -(usable / ring.rate_hz)
            out["traces"].append({
                "index": c, "name": ch.name, "kind": ch.kind, "rate_hz": ring.rate_hz,
                "step": step,
                "t_s": np.round(t0 + np.arange(len(blocks)) * step / ring.rate_hz, 5).tolist(),
                "lo": np.round(blocks.min(axis=1), 3).tolist(),
                "hi": np.round(blocks.max(axis=1), 3).tolist()})
        return out
