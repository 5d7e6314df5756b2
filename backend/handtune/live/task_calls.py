"""The hand-matching tasks of :class:`~.service.LiveService` (docs/design.md, "Hand-matching
task"): one on the running loop in real time, or on a private loop on a virtual clock (as fast
as the CPU allows; not streamed). Blinded: nothing a running task reports tells which condition
is on."""

from __future__ import annotations

import dataclasses
import datetime
import logging
import secrets
import threading
from collections.abc import Callable, Mapping
from typing import Any

from ..clock import VirtualClock
from ..decoder import Decoder
from ..errors import LiveError
from .control import LiveParams
from .loop import LiveLoop
from .safety import SafetyConfig
from .specs import load_decoder, make_source
from .task import TaskConfig, TaskRun, make_plan
from .tick import Source

log = logging.getLogger(__name__)


def utc_now_ms() -> str:
    return datetime.datetime.now(datetime.UTC).isoformat(timespec="milliseconds")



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


class TaskCalls:
    """Mixed into :class:`~.service.LiveService` (which has ``_lock``, ``_tasks``,
    ``_running`` and ``safety``): hand-matching tasks on the running loop or on a private loop
    in virtual time."""

    _lock: Any
    _tasks: dict[str, _Task]
    _running: Any
    safety: SafetyConfig

    def start_task_spec(self, decoder_id: str, decoder_file: str, config: TaskConfig,
                        params: Mapping[str, LiveParams], *, clock: str = "real",
                        source: Mapping[str, Any] | None = None) -> dict[str, Any]:
        """:meth:`start_task` from files and, for a virtual-clock task, a source spec."""
        decoder = load_decoder(decoder_file)
        factory = None if source is None else (lambda: make_source(source, decoder))
        return self.start_task(decoder_id, decoder, config, params, clock=clock,
                               source_factory=factory)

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
            task = _Task(secrets.token_hex(6), decoder_id, clock, config, run, utc_now_ms())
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
        task.finished = utc_now_ms()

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

