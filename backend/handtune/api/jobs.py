"""Background work off the event loop: a process pool (or a thread pool in tests).

Workers only compute (:mod:`.work`): they read session and decoder files and return plain
results; every write to the store happens here, in the server process, after a worker
finished — so a worker killed mid-way leaves nothing behind but a failed job. Progress flows
from the workers through a queue to the job's row.
"""

from __future__ import annotations

import asyncio
import concurrent.futures as cf
import logging
import multiprocessing
import os
import queue
import threading
import time
from collections.abc import Callable
from concurrent.futures.process import BrokenProcessPool
from typing import Any

from ..store import Store
from . import work
from .errors import ApiError, out_of_space

log = logging.getLogger(__name__)

PROGRESS_INTERVAL_S = 0.1  # least time between two progress writes of one job
BLAS_THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
_STOP = "stop"  # a string: it must survive the trip through a multiprocessing queue


class JobRunner:
    """Runs jobs in a pool of ``workers`` processes (``executor="process"``) or threads
    (``"thread"``), and quick calls (an evaluation, a simulation, an import) in a second pool
    of ``quick_workers``, so that they never queue behind an optimisation of minutes.
    ``start`` and ``stop`` belong to the app's lifespan."""

    def __init__(self, store: Store, *, workers: int = 2, executor: str = "process",
                 quick_workers: int = 1, max_quick_calls: int | None = None):
        self.store = store
        self.max_quick_calls = max_quick_calls  # quick calls waiting or running; None: any
        self._quick_calls = 0
        self.workers = workers
        self.quick_workers = quick_workers
        self.kind = executor
        self._executor: cf.Executor | None = None  # jobs
        self._quick: cf.Executor | None = None  # quick calls
        self._queue: Any = None
        self._reader: threading.Thread | None = None
        self._lock = threading.Lock()
        # Last progress write per unfinished job (throttling); an entry lives from submit to
        # the job's end.
        self._last_write: dict[str, float] = {}

    # -- lifecycle -------------------------------------------------------------------------
    def start(self) -> None:
        if self.kind == "process":
            # One BLAS thread per worker: a job must leave the other core to the API and the
            # live loop (a spawned worker reads this when it imports numpy).
            for name in BLAS_THREAD_VARIABLES:
                os.environ.setdefault(name, "1")
            context = multiprocessing.get_context("spawn")  # fork with threads is unsafe
            self._queue = context.Queue()
        else:
            self._queue = queue.Queue()
        self._executor = self._make_executor(self.workers, "job")
        self._quick = self._make_executor(self.quick_workers, "quick")
        self._reader = threading.Thread(target=self._read_progress, name="job-progress",
                                        daemon=True)
        self._reader.start()
        if self.kind == "process":  # spawn and warm the workers now, not on the first job
            for _ in range(self.workers):
                self._executor.submit(work.warm_up)
            for _ in range(self.quick_workers):
                self._quick.submit(work.warm_up)

    def _make_executor(self, workers: int, name: str) -> cf.Executor:
        if self.kind == "process":
            return cf.ProcessPoolExecutor(
                workers, mp_context=multiprocessing.get_context("spawn"),
                # the workers watch this process and end with it, however it ends
                initializer=work.init_worker, initargs=(self._queue, os.getpid()),
            )
        return cf.ThreadPoolExecutor(workers, thread_name_prefix=name)

    def stop(self) -> None:
        """Stop at once: queued jobs are cancelled, running worker processes terminated (the
        store marks both failed when it closes)."""
        with self._lock:
            pools = [p for p in (self._executor, self._quick) if p is not None]
            self._executor = self._quick = None
        for executor in pools:
            processes = list((getattr(executor, "_processes", None) or {}).values())
            executor.shutdown(wait=False, cancel_futures=True)
            for process in processes:
                if process.is_alive():
                    process.terminate()
            for process in processes:
                process.join(5)
        if self._queue is not None:
            self._queue.put(_STOP)
        if self._reader is not None:
            self._reader.join(5)
            self._reader = None
        if self.kind == "process" and self._queue is not None:
            self._queue.close()
            self._queue.join_thread()

    def processes(self) -> list[Any]:
        """The job pool's worker processes (empty for threads); tests kill one to simulate a
        crash."""
        return list((getattr(self._executor, "_processes", None) or {}).values())

    def quick_processes(self) -> list[Any]:
        """The quick-call pool's worker processes (empty for threads)."""
        return list((getattr(self._quick, "_processes", None) or {}).values())

    def _submit(self, fn: Callable[..., Any], *args: Any, quick: bool = False) -> cf.Future:
        with self._lock:
            executor = self._quick if quick else self._executor
            if executor is None:
                raise RuntimeError("the job runner is not started")
            try:
                return executor.submit(fn, *args)
            except BrokenProcessPool:
                # A worker died (killed, out of memory): start a fresh pool for new work.
                log.warning("%s pool was broken; starting a new one", "quick" if quick else "job")
                executor.shutdown(wait=False, cancel_futures=True)
                if quick:
                    executor = self._quick = self._make_executor(self.quick_workers, "quick")
                else:
                    executor = self._executor = self._make_executor(self.workers, "job")
                return executor.submit(fn, *args)

    # -- jobs ------------------------------------------------------------------------------
    def submit(
        self, job_id: str, fn: Callable[..., Any], *args: Any,
        on_done: Callable[[Any], Any] | None = None,
    ) -> None:
        """Run ``fn(progress, *args)`` in a worker for job ``job_id``; then, in this process,
        ``on_done(value)`` stores what it made (and finishes the job), or the value becomes
        the job's result. Any exception fails the job with its message."""
        local_queue = self._queue if self.kind == "thread" else None
        with self._lock:
            self._last_write[job_id] = 0.0
        try:
            future = self._submit(work.run_job, job_id, fn, args, local_queue)
        except BaseException:
            with self._lock:
                self._last_write.pop(job_id, None)
            raise

        def finished(f: cf.Future) -> None:
            with self._lock:
                self._last_write.pop(job_id, None)
            if self._executor is None:  # stopped meanwhile: the store marked the job failed
                return
            try:
                value = f.result()
                if on_done is None:
                    self.store.finish_job(job_id, value)
                else:
                    on_done(value)
                    if self.store.get_job(job_id)["state"] != "done":
                        self.store.finish_job(job_id, None)
            except BaseException as exc:
                self.store.fail_job(job_id, describe(exc))
                if not isinstance(exc, (ValueError, cf.CancelledError, BrokenProcessPool)):
                    log.error("job %s failed", job_id, exc_info=exc)

        future.add_done_callback(finished)

    async def call(self, fn: Callable[..., Any], *args: Any) -> Any:
        """Await ``fn(*args)`` run in the quick pool (an evaluation, a simulation, an import),
        not behind the jobs. Beyond ``max_quick_calls`` waiting or running: 429."""
        if self.max_quick_calls is not None and self._quick_calls >= self.max_quick_calls:
            raise ApiError(429, f"worker pool: {self._quick_calls} imports, simulations and "
                                "evaluations are waiting or running, the most this server "
                                "queues (settings.max_quick_calls); try again shortly",
                           headers={"Retry-After": "5"})
        self._quick_calls += 1
        try:
            return await asyncio.wrap_future(self._submit(fn, *args, quick=True))
        finally:
            self._quick_calls -= 1

    def _read_progress(self) -> None:
        while True:
            message = self._queue.get()
            if message == _STOP:
                return
            try:
                job_id, state, progress, text = message
                now = time.monotonic()
                with self._lock:
                    last = self._last_write.get(job_id)
                    if last is None:  # the job has ended: a late message changes nothing
                        continue
                    if (state == "running" and progress is not None and text is not None
                            and now - last < PROGRESS_INTERVAL_S and progress < 1.0):
                        continue
                    self._last_write[job_id] = now
                self.store.update_job(job_id, state=state, progress=progress, message=text)
            except Exception:
                log.exception("could not record job progress %r", message)


def describe(exc: BaseException) -> str:
    """A job failure in words."""
    if isinstance(exc, BrokenProcessPool):
        return "the worker process died (killed or out of memory); nothing was stored"
    if isinstance(exc, cf.CancelledError):
        return "cancelled by a shutdown"
    if out_of_space(exc):
        return f"the server is out of disk space ({exc}); nothing was stored"
    if isinstance(exc, ValueError):
        return str(exc)
    return f"{type(exc).__name__}: {exc}"
