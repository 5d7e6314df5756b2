"""The one real-time loop: source -> decoder step -> modify -> control -> safety -> sinks.

Schedule: slot k starts at ``start + k * period`` on the loop's clock (``time.perf_counter`` in
real time), so errors never accumulate. A slot whose start is already more than half a period
past when the loop gets to it is dropped and counted; the loop waits by blocking on an event
with a timeout, never by polling. The loop runs in its own thread (``start``) or in the caller's
(``run``, used with a :class:`~handtune.clock.VirtualClock` for fast tasks and tests).

State: one small object owned by the loop thread. Others see immutable snapshots
(:meth:`LiveLoop.status`, :meth:`LiveLoop.last`) and change the loop only by swapping whole
immutable objects (:meth:`set_params`, :meth:`set_director`, :meth:`add_sink`): a reference
assignment is atomic, so no lock is ever held across a tick.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
import threading
import time
from collections.abc import Sequence
from typing import TYPE_CHECKING, Protocol

import numpy as np

from ..clock import Clock, RealClock
from ..decoder import stages as registry
from ..decoder.step import provided_inputs
from .control import LiveParams
from .pipeline import TickPipeline
from .safety import FaultCounts, Safety, SafetyConfig
from .tick import Feedback, Sink, Source, Tick, cue_of

if TYPE_CHECKING:  # a type only: the loop runs a signed export's decoder with numpy alone
    from ..decoder import Decoder

log = logging.getLogger(__name__)

STATS_WINDOW = 4096  # ticks kept for the cost / jitter statistics
REALTIME_PRIORITY = 10  # SCHED_RR priority asked for the loop thread (best effort)
LATE_FRACTION = 0.1  # a tick starting more than this fraction of a period late counts as late
DROP_FRACTION = 0.5  # ... more than this fraction late is dropped


@dataclasses.dataclass(frozen=True)
class Plan:
    """What a director (the hand-matching task) wants for one slot: the target shown, and the
    parameters to use instead of the live ones (None: the live ones)."""

    target: np.ndarray | None
    params: LiveParams | None = None


class Director(Protocol):
    def plan(self, slot: int, seq: int) -> Plan | None:
        """The plan for this slot, or None when the director has finished (it is then removed)."""


@dataclasses.dataclass(frozen=True)
class LoopStats:
    """Tick statistics over the last :data:`STATS_WINDOW` ticks (times in ms)."""

    ticks: int
    late: int
    dropped: int
    cost_mean_ms: float | None
    cost_p99_ms: float | None
    cost_max_ms: float | None
    period_mean_ms: float | None
    jitter_p99_ms: float | None  # |period - nominal| p99
    lateness_p99_ms: float | None  # start - scheduled start, p99


@dataclasses.dataclass(frozen=True)
class LoopStatus:
    state: str  # "idle", "running", "fault", "stopping", "stopped", "failed"
    rate_hz: float
    source: str
    params_version: str | int | None
    stats: LoopStats
    faults: FaultCounts
    sink_errors: int
    error: str | None
    priority: str  # the loop thread's scheduling: "SCHED_RR <n>" or "normal"
    fault: str | None = None  # why the hand is held at rest (state "fault")


class _State:
    """Mutable per-loop state; written only by the loop thread."""

    def __init__(self, n_dofs: int):
        self.seq = 0
        self.late = 0
        self.dropped = 0
        self.sink_errors = 0
        self.costs = np.zeros(STATS_WINDOW)
        self.lateness = np.zeros(STATS_WINDOW)
        self.periods = np.zeros(STATS_WINDOW)
        self.last_start: float | None = None


class LiveLoop:
    """Live decoding of one source with one decoder.

    Args:
        decoder: a fitted :class:`~handtune.decoder.Decoder` (its own parameters are not used;
            the loop runs on ``params``).
        source: where frames come from (see :mod:`handtune.signals.sources`).
        params: the initial parameters.
        sinks: receivers of every tick.
        clock: real time by default.
        rate_hz: tick rate (default the decoder's, normally 30 Hz).
        safety: the safety rules' settings.
        priority: SCHED_RR priority for the loop's own thread (:meth:`start`), or None. Best
            effort: without the privilege (CAP_SYS_NICE) the thread stays at normal priority.
            On a busy host it keeps the period jitter well under a millisecond.
    """

    def __init__(
        self,
        decoder: Decoder,
        source: Source,
        params: LiveParams,
        *,
        sinks: Sequence[Sink] = (),
        clock: Clock | None = None,
        rate_hz: float | None = None,
        safety: SafetyConfig | None = None,
        priority: int | None = REALTIME_PRIORITY,
    ):
        self.decoder = decoder
        self.priority = priority
        self._priority = "normal"
        self.source = source
        self.dof_names = tuple(decoder.dof_names_)
        self.n_dofs = len(self.dof_names)
        self.n_channels = len(decoder.baseline_)
        self.rate_hz = float(rate_hz if rate_hz is not None else decoder.rate_hz_)
        if not math.isfinite(self.rate_hz) or self.rate_hz <= 0:
            raise ValueError(f"rate_hz: expected a positive number, got {rate_hz}")
        self.period = 1.0 / self.rate_hz
        if getattr(source, "n_channels", self.n_channels) != self.n_channels:
            raise ValueError(
                f"source {source.kind!r} gives {source.n_channels} channels but the decoder "
                f"expects {self.n_channels}"
            )
        self.clock: Clock = clock or RealClock()
        self._inputs = provided_inputs(decoder)  # what the decoder gives its stages
        self._check_params(params)
        self._params = params
        self._director: Director | None = None
        self._sinks: tuple[Sink, ...] = tuple(sinks)
        input_range = getattr(decoder, "input_range_", None)
        self._safety = Safety(
            self.n_channels, self.period, safety, watched=decoder.channels_,
            input_range=None if input_range is None else input_range[decoder.channels_])
        # safety, decoder step, output stages, control, guard (loop thread only)
        self._pipeline = TickPipeline(decoder.stepper(), self._safety, self.n_dofs, self.period)
        self._state = _State(self.n_dofs)
        self._last: Tick | None = None
        self._stop_requested = False
        self._abort = threading.Event()
        self._thread: threading.Thread | None = None
        self._run_state = "idle"
        self._error: str | None = None
        self._opened = False

    # -- control from other threads -----------------------------------------------------------
    def _check_params(self, params: LiveParams) -> None:
        if params.n_dofs != self.n_dofs:
            raise ValueError(f"params: expected {self.n_dofs} DOFs, got {params.n_dofs}")
        registry.check_inputs(params.stages, self._inputs)  # e.g. the gate's activity

    def set_params(self, params: LiveParams) -> None:
        """Swap the live parameters; the next tick uses them (its gains move the state bound)."""
        self._check_params(params)
        self._params = params

    @property
    def params(self) -> LiveParams:
        return self._params

    def set_director(self, director: Director | None) -> None:
        """Hand the targets (and parameters) to a director, e.g. the hand-matching task."""
        self._director = director

    @property
    def director(self) -> Director | None:
        return self._director

    def add_sink(self, sink: Sink) -> None:
        self._sinks = (*self._sinks, sink)

    def remove_sink(self, sink: Sink) -> None:
        self._sinks = tuple(s for s in self._sinks if s is not sink)

    def last(self) -> Tick | None:
        """The latest tick (immutable)."""
        return self._last

    @property
    def running(self) -> bool:
        return self._run_state in ("running", "stopping")

    def status(self) -> LoopStatus:
        st = self._state
        n = min(st.seq, STATS_WINDOW)
        costs, lateness = st.costs[:n].copy(), st.lateness[:n].copy()
        periods = st.periods[: max(min(st.seq - 1, STATS_WINDOW), 0)].copy()

        def ms(values: np.ndarray, fn: str) -> float | None:
            if len(values) == 0:
                return None
            if fn == "p99":
                return float(np.percentile(values, 99) * 1000)
            return float(getattr(np, fn)(values) * 1000)

        stats = LoopStats(
            ticks=st.seq,
            late=st.late,
            dropped=st.dropped,
            cost_mean_ms=ms(costs, "mean"),
            cost_p99_ms=ms(costs, "p99"),
            cost_max_ms=ms(costs, "max"),
            period_mean_ms=ms(periods, "mean"),
            jitter_p99_ms=ms(np.abs(periods - self.period), "p99"),
            lateness_p99_ms=ms(lateness, "p99"),
        )
        fault = self._safety.fault
        state = self._run_state
        if state == "running" and self._stop_requested:  # the ramp starts on the next tick
            state = "stopping"
        elif state == "running" and fault is not None:
            state = "fault"
        return LoopStatus(
            state=state,
            fault=fault,
            rate_hz=self.rate_hz,
            source=getattr(self.source, "kind", type(self.source).__name__),
            params_version=self._params.version,
            stats=stats,
            faults=self._safety.counts(),
            sink_errors=st.sink_errors,
            error=self._error,
            priority=self._priority,
        )

    # -- running ------------------------------------------------------------------------------
    def start(self) -> LiveLoop:
        """Run in a dedicated daemon thread (the API's event loop is never blocked)."""
        if self._thread is not None:
            raise RuntimeError("live loop: already started")
        self._thread = threading.Thread(target=self._thread_main, name="handtune-live", daemon=True)
        self._run_state = "running"
        self._thread.start()
        return self

    def _raise_priority(self) -> None:
        if self.priority is None or not hasattr(os, "sched_setscheduler"):
            return
        try:  # pid 0: the calling thread (Linux)
            os.sched_setscheduler(0, os.SCHED_RR, os.sched_param(self.priority))
            self._priority = f"SCHED_RR {self.priority}"
        except (OSError, ValueError) as exc:
            log.info("live loop stays at normal priority (%s)", exc)

    def _thread_main(self) -> None:
        self._raise_priority()
        try:
            self.run()
        except Exception:  # recorded in status(); the thread just ends
            log.debug("live loop ended with an error", exc_info=True)

    def request_stop(self) -> None:
        """Ramp every command to rest from the next tick on, then end; returns at once."""
        self._stop_requested = True

    def stop(self, timeout: float = 2.0) -> None:
        """Ramp every command to rest (at the safety ramp rate), then end the loop."""
        self.request_stop()
        self.join(timeout)

    def join(self, timeout: float = 2.0) -> None:
        """Wait for a requested stop's ramp to end (ended at once after ``timeout``)."""
        thread = self._thread
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout)
            if thread.is_alive():  # the ramp did not finish in time: end it now
                self._abort.set()
                thread.join(timeout)

    def resume(self) -> bool:
        """Clear a latched fault (on the next tick; the commands then ramp back from rest).
        False when the loop holds no fault."""
        return self._safety.request_resume()

    def open(self) -> None:
        """Open the source now (so that a start can report a failure); ``run`` otherwise
        opens it itself."""
        try:
            self.source.open()
        except Exception as exc:  # a source that cannot open never starts the hand
            self._fail(f"source {getattr(self.source, 'kind', '?')}: {exc}")
            raise
        self._opened = True

    def run(self, max_ticks: int | None = None) -> None:
        """The loop itself, in the calling thread, until :meth:`stop` (after the ramp to rest)
        or ``max_ticks`` ticks."""
        self._run_state = "running"
        if not self._opened:
            self.open()
        try:
            self._schedule(max_ticks)
        except Exception as exc:
            log.exception("live loop failed")
            self._fail(f"{type(exc).__name__}: {exc}")
            raise
        finally:
            try:
                self.source.close()
            except Exception:
                log.exception("live source close failed")
        if self._run_state != "failed":
            self._run_state = "stopped"

    def _fail(self, message: str) -> None:
        self._error = message
        self._run_state = "failed"

    def _schedule(self, max_ticks: int | None) -> None:
        clock, period, st = self.clock, self.period, self._state
        start = clock.now()
        slot = 0
        ran = 0
        while not self._abort.is_set():
            deadline = start + slot * period
            if clock.wait_until(deadline, self._abort):
                break
            now = clock.now()
            behind = now - deadline
            if behind > DROP_FRACTION * period:
                skip = math.ceil(behind / period - DROP_FRACTION)
                st.dropped += skip
                slot += skip
                continue
            if behind > LATE_FRACTION * period:
                st.late += 1
            stopping = self._stop_requested
            if stopping:
                self._run_state = "stopping"
            begun = time.perf_counter()
            self._tick(slot, slot * period, stopping)
            self._record(begun, now, behind)
            slot += 1
            ran += 1
            if stopping and not np.any(self._pipeline.command):
                break
            if max_ticks is not None and ran >= max_ticks:
                break

    def _record(self, begun: float, now: float, behind: float) -> None:
        st = self._state
        i = (st.seq - 1) % STATS_WINDOW
        st.costs[i] = time.perf_counter() - begun
        st.lateness[i] = max(behind, 0.0)
        if st.last_start is not None:
            st.periods[(st.seq - 2) % STATS_WINDOW] = now - st.last_start
        st.last_start = now

    def _plan(self, slot: int, seq: int) -> Plan | None:
        director = self._director
        if director is None:
            return None
        plan = director.plan(slot, seq)
        if plan is None and self._director is director:
            self._director = None
        return plan

    def _tick(self, slot: int, t: float, stopping: bool) -> Tick:
        """One tick; shared by real and virtual time."""
        st, pipeline = self._state, self._pipeline
        plan = self._plan(slot, st.seq)
        params = plan.params if plan is not None and plan.params is not None else self._params
        target = plan.target if plan is not None else cue_of(self.source, slot)
        feedback = Feedback(seq=st.seq, slot=slot, t=t, target=target, command=pipeline.command)
        verdict, frame = pipeline.read(lambda: self.source.read(feedback))
        raw, output, command = pipeline.advance(verdict, frame, params, stopping)
        tick = Tick(t=t, seq=st.seq, raw=raw, output=output, command=command, target=target)
        st.seq += 1
        self._last = tick
        for sink in self._sinks:
            try:
                sink.emit(tick)
            except Exception:
                st.sink_errors += 1
                log.debug("live sink %r failed", sink, exc_info=True)
        return tick
