"""The live services of one server: the current loop and its sinks, the WebSocket fan-out,
the viser hand and hand-matching tasks. Framework-free: the API's routes resolve decoders,
sessions and parameters from the store and hand this module plain objects."""

from __future__ import annotations

import dataclasses
import datetime
import logging
import secrets
import threading
from collections.abc import Callable, Mapping
from typing import Any

from ..decoder import Decoder
from ..errors import Refused
from ..evaluate.metrics import HOLD_WINDOW
from .clock import VirtualClock
from .control import LiveParams
from .loop import LiveLoop
from .safety import SafetyConfig
from .signal_calls import SignalCalls
from .sinks import Broadcaster, LslCommandOutlet, ViewerSink
from .specs import load_decoder, make_source
from .task import TaskConfig, TaskRun, make_plan
from .tick import Source

log = logging.getLogger(__name__)


class LiveError(Refused):
    """A live request that cannot be served now (``status`` is the HTTP status to answer)."""


def _now() -> str:
    return datetime.datetime.now(datetime.UTC).isoformat(timespec="milliseconds")


def _stale(new: object, current: object) -> bool:
    """Whether stored version ``new`` is not newer than the loop's ``current`` (labels that
    are not stored versions, e.g. ``"kf"``, are never stale)."""
    def is_version(v: object) -> bool:
        return isinstance(v, int) and not isinstance(v, bool)

    return is_version(new) and is_version(current) and new <= current


@dataclasses.dataclass
class _Running:
    decoder_id: str
    loop: LiveLoop
    source_info: dict[str, Any]
    started: str
    outlet: LslCommandOutlet | None
    viewer_sink: ViewerSink | None


@dataclasses.dataclass
class _Task:
    id: str
    decoder_id: str
    clock: str
    config: TaskConfig
    run: TaskRun
    created: str
    state: str = "running"
    result: dict[str, Any] | None = None
    error: str | None = None
    finished: str | None = None
    thread: threading.Thread | None = None
    loop: LiveLoop | None = None  # a virtual-time task's private loop

    def cancel(self) -> None:
        if self.state == "running":
            self.state = "cancelled"
        self.run.cancel()
        if self.loop is not None:
            self.loop.stop()


class LiveService(SignalCalls):
    """Owns at most one running loop (a new start replaces it) and the tasks.

    Args:
        viewer: the viser hand (a :class:`handtune.viewer.Viewer`) every loop shows, or None.
        safety: the safety rules of every loop.
        window: feedback window of the viser spheres.
    """

    def __init__(self, viewer: Any = None, *, safety: SafetyConfig | None = None,
                 window: float = HOLD_WINDOW):
        self.safety = safety or SafetyConfig()
        self.window = window
        self.broadcaster = Broadcaster()
        self.viewer = viewer
        self._running: _Running | None = None
        self._last_stopped: _Running | None = None
        self._tasks: dict[str, _Task] = {}
        self._lock = threading.RLock()  # start / stop / task bookkeeping, never per tick
        self._params_lock = threading.Lock()  # parameter swaps of the running loop

    @property
    def viewer_url(self) -> str | None:
        return None if self.viewer is None else self.viewer.url

    # -- the loop -------------------------------------------------------------------------------
    def start(
        self,
        decoder_id: str,
        decoder: Decoder,
        params: LiveParams,
        source: Source,
        *,
        source_info: Mapping[str, Any] | None = None,
        lsl_outlet: str | None = None,
    ) -> dict[str, Any]:
        """Start live decoding (stopping a running loop first). The source is opened in the
        loop thread's first moments; a source that cannot open fails the start."""
        with self._lock:
            recording = self.recording_busy()
            if recording is not None:  # its cue plays on the hand (live/signal_calls.py)
                raise LiveError(409, f"recording {recording} shows its cue on the hand; let "
                                     "it finish or cancel it before starting the live loop")
            # The new loop's source opens before the running loop is touched: a start that
            # fails leaves the hand as it was.
            sinks: list[Any] = [self.broadcaster]
            viewer_sink = None
            if self.viewer is not None:
                viewer_sink = ViewerSink(self.viewer, decoder.dof_names_, self.window)
                sinks.append(viewer_sink)
            loop = LiveLoop(decoder, source, params, sinks=sinks, safety=self.safety)
            try:
                loop.open()
            except Exception as exc:  # noqa: BLE001 - reported to the client
                raise LiveError(422, f"source {source.kind}: {exc}") from None
            outlet = None
            if lsl_outlet:
                try:
                    outlet = LslCommandOutlet(decoder.dof_names_, decoder.rate_hz_,
                                              name=lsl_outlet)
                    outlet.open()
                except Exception as exc:  # noqa: BLE001 - reported to the client
                    source.close()
                    raise LiveError(422, f"lsl_outlet: {exc}") from None
                loop.add_sink(outlet)
            self._stop_locked()
            self._running = _Running(decoder_id, loop, dict(source_info or {"kind": source.kind}),
                                     _now(), outlet, viewer_sink)
            loop.start()
            return self.status()

    def resume(self) -> dict[str, Any]:
        """Clear the running loop's fault: its commands ramp back from rest."""
        with self._lock:
            running = self._running
            if running is None or not running.loop.running:
                raise LiveError(409, "resume: no live loop is running")
            if not running.loop.resume():
                raise LiveError(409, "resume: the live loop holds no fault")
            return self.status()

    def in_use(self) -> tuple[str | None, str | None]:
        """(the decoder driving the hand, the session it replays), or Nones."""
        running = self._running
        if running is None or not running.loop.running:
            return None, None
        info = running.source_info
        return running.decoder_id, info.get("session") if info.get("kind") == "replay" else None

    def start_spec(self, decoder_id: str, decoder_file: str, params: LiveParams,
                   source: Mapping[str, Any], *, source_info: Mapping[str, Any] | None = None,
                   lsl_outlet: str | None = None) -> dict[str, Any]:
        """:meth:`start` from files and a source spec (:mod:`.specs`): what the live process
        is asked to do."""
        decoder = load_decoder(decoder_file)
        try:
            built = make_source(source, decoder)
        except (OSError, ValueError) as exc:
            raise LiveError(422, f"source {source.get('kind')}: {exc}") from None
        return self.start(decoder_id, decoder, params, built, source_info=source_info,
                          lsl_outlet=lsl_outlet)

    def start_task_spec(self, decoder_id: str, decoder_file: str, config: TaskConfig,
                        params: Mapping[str, LiveParams], *, clock: str = "real",
                        source: Mapping[str, Any] | None = None) -> dict[str, Any]:
        """:meth:`start_task` from files and, for a virtual-clock task, a source spec."""
        decoder = load_decoder(decoder_file)
        factory = None if source is None else (lambda: make_source(source, decoder))
        return self.start_task(decoder_id, decoder, config, params, clock=clock,
                               source_factory=factory)

    @property
    def top_speed(self) -> float | None:
        """The running loop's top speed (its parameters' scale for velocity DOFs), or None
        when no loop runs."""
        running = self._running
        return None if running is None else running.loop.params.top_speed

    def stop(self) -> dict[str, Any]:
        """Ramp the hand to rest and stop; cancels a real-time task."""
        with self._lock:
            self._stop_locked()
            return self.status()

    def _stop_locked(self) -> None:
        running, self._running = self._running, None
        if running is None:
            return
        for task in self._tasks.values():
            if task.state == "running" and task.clock == "real":
                task.cancel()
        running.loop.stop()
        if running.outlet is not None:
            running.outlet.close()
        if running.viewer_sink is not None:
            try:
                running.viewer_sink.rest()
            except Exception:
                log.debug("viewer rest failed", exc_info=True)
        self._last_stopped = running

    def params_changed(self, decoder_id: str, params: LiveParams) -> bool:
        """The store's listener: a committed parameter change of the running decoder swaps
        the loop's parameters (taking effect on its next tick). Returns whether it applied.

        Listeners run after the commit, outside the store's lock, in the threads of the
        requests that made the changes, so version 7's call can arrive after version 8's: a
        snapshot whose (integer) version is not newer than the loop's is ignored."""
        with self._params_lock:  # the check and the swap as one step
            running = self._running
            if running is None or running.decoder_id != decoder_id:
                return False
            old = running.loop.params
            if _stale(params.version, old.version):
                return False
            running.loop.set_params(params.with_(top_speed=old.top_speed))
            return True

    @property
    def running_decoder(self) -> str | None:
        running = self._running
        return None if running is None or not running.loop.running else running.decoder_id

    def running_loop(self) -> LiveLoop | None:
        running = self._running
        return None if running is None else running.loop

    def status(self) -> dict[str, Any]:
        running = self._running or self._last_stopped
        active = [t.id for t in self._tasks.values() if t.state == "running"]
        base: dict[str, Any] = {
            "clients": self.broadcaster.n_clients,
            "viewer": self.viewer_url,
            "task": active[0] if active else None,
        }
        if running is None:
            return {"state": "idle", "decoder": None, "source": None, "ticks": None,
                    "faults": None, "last": None, **base}
        loop = running.loop
        st = loop.status()
        last = loop.last()
        faults = dataclasses.asdict(st.faults)
        faults["sink_errors"] = st.sink_errors
        faults["lsl_dropped_frames"] = getattr(loop.source, "dropped_frames", 0)
        return {
            "state": st.state,
            "decoder": running.decoder_id,
            "source": running.source_info,
            "started": running.started,
            "rate_hz": st.rate_hz,
            "priority": st.priority,
            "params_version": st.params_version,
            "lsl_outlet": None if running.outlet is None else running.outlet.name,
            "dof_names": list(loop.dof_names),
            "ticks": {"count": st.stats.ticks, **{
                k: v for k, v in dataclasses.asdict(st.stats).items() if k != "ticks"}},
            "faults": faults,
            "last": None if last is None else last.to_dict(),
            "error": st.error,
            "fault": st.fault,
            **base,
        }

    # -- hand-matching tasks ----------------------------------------------------------------------
    def start_task(
        self,
        decoder_id: str,
        decoder: Decoder,
        config: TaskConfig,
        params: Mapping[str, LiveParams],
        *,
        clock: str = "real",
        source_factory: Callable[[], Source] | None = None,
    ) -> dict[str, Any]:
        """Run a task on the running loop (``clock="real"``), or on a private loop in
        simulated time (``"virtual"``: as fast as the CPU allows; not streamed)."""
        with self._lock:
            if any(t.state == "running" for t in self._tasks.values()):
                raise LiveError(409, "task: another task is running; wait for it to finish")
            try:
                plan = make_plan(config, decoder.dof_names_, decoder.rate_hz_)
            except ValueError as exc:  # a movement this decoder's DOFs cannot show
                raise LiveError(422, f"movements: {exc}") from None
            run = TaskRun(plan, params)
            task = _Task(secrets.token_hex(6), decoder_id, clock, config, run, _now())
            if clock == "real":
                running = self._running
                if running is None or not running.loop.running:
                    raise LiveError(409, "task: no live loop is running; POST /api/live/start")
                if running.decoder_id != decoder_id:
                    raise LiveError(
                        409, f"task: the live loop runs decoder {running.decoder_id}, not "
                        f"{decoder_id}"
                    )
                loop = running.loop
                if loop.director is not None:
                    raise LiveError(409, "task: the live loop is already directed by a task")
                loop.add_sink(run)
                loop.set_director(run)
                target = self._watch_real
                args: tuple[Any, ...] = (task, loop)
            elif clock == "virtual":
                if source_factory is None:
                    raise LiveError(422, "task: a virtual-time task needs a source")
                source = source_factory()
                loop = LiveLoop(decoder, source, next(iter(params.values())), sinks=[run],
                                clock=VirtualClock(), safety=self.safety)
                loop.set_director(run)
                task.loop = loop
                target = self._run_virtual
                args = (task, loop)
            else:
                raise LiveError(422, f"task: clock must be 'real' or 'virtual', got {clock!r}")
            self._tasks[task.id] = task
            task.thread = threading.Thread(target=target, args=args, daemon=True,
                                           name=f"handtune-task-{task.id}")
            task.thread.start()
            return self.task(task.id)

    def _finish(self, task: _Task) -> None:
        if task.state == "running":
            try:
                task.result = task.run.result()
                task.state = "done"
            except Exception as exc:
                log.exception("task %s scoring failed", task.id)
                task.error, task.state = f"{type(exc).__name__}: {exc}", "failed"
        task.finished = _now()

    def _watch_real(self, task: _Task, loop: LiveLoop) -> None:
        while not task.run.done.wait(0.5):
            if not loop.running:  # the loop ended under the task
                if task.state == "running":
                    task.state, task.error = "cancelled", "the live loop stopped"
                break
        if loop.director is task.run:
            loop.set_director(None)
        loop.remove_sink(task.run)
        self._finish(task)

    def _run_virtual(self, task: _Task, loop: LiveLoop) -> None:
        try:
            loop.run(max_ticks=task.run.schedule.n_slots + 1)
        except Exception as exc:  # noqa: BLE001 - reported in the task's state
            task.state, task.error = "failed", f"{type(exc).__name__}: {exc}"
        if task.state == "running" and not task.run.done.is_set():
            task.state, task.error = "failed", loop.status().error or "the task did not finish"
        self._finish(task)

    def _get_task(self, task_id: str) -> _Task:
        task = self._tasks.get(task_id)
        if task is None:
            raise LiveError(404, f"task {task_id!r}: no such task")
        return task

    def task(self, task_id: str) -> dict[str, Any]:
        """The task's state; its conditions, order and results only once it has finished
        (blinding: nothing during the run tells which condition is on)."""
        task = self._get_task(task_id)
        config = dataclasses.asdict(task.config)
        config["movements"] = [label for label, _ in task.config.movements]
        out: dict[str, Any] = {
            "id": task.id,
            "state": task.state,
            "decoder": task.decoder_id,
            "clock": task.clock,
            "progress": round(task.run.progress, 4),
            "n_trials": len(task.run.schedule.trials),
            "duration_s": task.run.schedule.n_slots / task.run.schedule.rate_hz,
            "created": task.created,
            "finished": task.finished,
            "error": task.error,
            "result": task.result if task.state == "done" else None,
        }
        if task.state == "running":
            config["conditions"] = sorted(config["conditions"])  # not the order they run in
        out["config"] = config
        return out

    # -- shutdown ---------------------------------------------------------------------------------
    def shutdown(self) -> None:
        """Stop the loop (hand to rest), every task, the signal monitor and the recordings;
        the viewer is its owner's to stop."""
        with self._lock:
            self.shutdown_signals()
            self._stop_locked()
            for task in self._tasks.values():
                task.cancel()
