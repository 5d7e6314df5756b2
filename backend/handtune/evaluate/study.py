"""A multi-session study: every session evaluated (KF / MKF / OKF), plus the paper's analyses
of signal sources (Fig. 4), selected neural channels (Fig. 5), filters (Fig. 6) and optimal
parameters (Fig. 7), with its statistics (George et al., sec. 2.9, 3.1-3.4).

Sessions run through any :class:`concurrent.futures.Executor`: a process pool by default, a
thread pool, or a dask.distributed cluster (``"dask:ADDRESS"``; an optional extra, imported
only when asked for). Each task gets a *path* and loads the session itself, so only a path and
a small JSON-able dict cross the process (or network) boundary; on a remote cluster every
worker must have handtune installed and see the session files under the same path.

The per-session record (:func:`study_session`) and the summary
(:func:`handtune.evaluate.summary.summarize_study`) are plain JSON-able dicts;
:mod:`handtune.evaluate.study_report` turns them into files and figures.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import functools
import os
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..session import Session, load_session

FILTERS = ("kf", "mkf", "okf")
SOURCES = ("neural", "emg", "combined")
METRICS = ("intended_rmse", "unintended_rmse")
DIRECTIONS = ("pos", "neg")
# The reference each optimal parameter is tested against (paper, sec. 3.4): thresholds are
# greater than 0 and gains greater than 1.
PARAMETER_REFERENCE = {"thresholds": 0.0, "gains": 1.0}

Progress = Callable[[int, int, str], None]
"""``progress(done, total, last_session_name)``, called once before the first session ends
(done = 0) and after each one."""


class StudyError(RuntimeError):
    """The study as a whole cannot run (no sessions, a bad executor spec, every session failed)."""


# -- one session ------------------------------------------------------------------------------
def group_of(session: Session) -> str:
    """The group a session's statistics are pooled in (the paper analysed each participant
    separately): ``meta["group"]`` if set, else the simulator's preset, else the participant,
    else ``"all"``."""
    meta = session.meta
    generator = meta.get("generator")
    for value in (
        meta.get("group"),
        generator.get("preset") if isinstance(generator, dict) else None,
        meta.get("participant"),
    ):
        if isinstance(value, str) and value:
            return value
    return "all"


def channel_subsession(session: Session, kind: str) -> Session | None:
    """The session restricted to the columns of one channel kind (``"neural"`` or ``"emg"``),
    or None when it has none of that kind."""
    columns = np.flatnonzero(np.asarray(session.channel_kinds) == kind)
    if len(columns) == 0:
        return None
    if len(columns) == session.n_channels:
        return session
    names = session.channel_names
    return Session(
        features=session.features[:, columns],
        kinematics=session.kinematics,
        rate_hz=session.rate_hz,
        trial_bounds=session.trial_bounds,
        channel_kinds=tuple(session.channel_kinds[c] for c in columns),
        dof_names=session.dof_names,
        channel_names=None if names is None else tuple(names[c] for c in columns),
        trial_movements=session.trial_movements,
        meta=session.meta,
    )


def source_comparison(
    session: Session, evaluation: dict[str, Any], *, channels: int = 48
) -> dict[str, dict[str, Any] | None]:
    """Fig. 4: MKF (default thresholds and gains) errors with neural channels only, EMG
    channels only and both, on the split ``evaluation`` (an :func:`evaluate_session` result)
    used. A kind the session lacks gives None; "combined" is the evaluation's own MKF.

    Each decoder is trained from scratch on its channel set (its own lag, baseline and
    Gram-Schmidt selection of ``min(channels, available)`` channels), as the paper did.
    """
    from ..decoder import Decoder
    from . import evaluate_decoder

    train = np.asarray(evaluation["split"]["train"], dtype=np.int64)
    test = [int(t) for t in evaluation["split"]["test"]]
    combined = {m: evaluation["mkf"][m] for m in METRICS}
    out: dict[str, dict[str, Any] | None] = {"combined": combined}
    for kind in ("neural", "emg"):
        sub = channel_subsession(session, kind)
        if sub is None:
            out[kind] = None
        elif sub is session:  # only one kind: its decoder is the combined one
            out[kind] = dict(combined)
        else:
            decoder = Decoder(channels=min(channels, sub.n_channels)).fit(sub, train)
            mkf = evaluate_decoder(decoder, sub, test, traces=False)["mkf"]
            out[kind] = {m: mkf[m] for m in METRICS}
    return {kind: out[kind] for kind in SOURCES}


def study_session(
    path: str | os.PathLike[str], *, seed: int = 0, channels: int = 48, protocol: str = "paper"
) -> dict[str, Any]:
    """Evaluate one session file for the study (the task every executor runs).

    Returns a JSON-able record: ``session`` (file name), ``path``, ``group``, ``participant``,
    sizes, ``evaluation`` (the :func:`evaluate_session` object), ``n_neural_selected``,
    ``sources`` (:func:`source_comparison`), ``timing_s`` and ``error`` (None, or the message
    of a session that could not be loaded or evaluated — one bad file never stops a study).
    """
    from . import evaluate_session

    path = Path(path)
    record: dict[str, Any] = {"session": path.name, "path": str(path), "error": None}
    started, cpu_started = time.perf_counter(), time.thread_time()
    try:
        session = load_session(path)
        loaded = time.perf_counter()
        evaluation = evaluate_session(session, seed=seed, channels=channels, protocol=protocol)
        evaluated = time.perf_counter()
        sources = source_comparison(session, evaluation, channels=channels)
    except (ValueError, OSError, np.linalg.LinAlgError) as exc:  # SessionError is a ValueError
        record["error"] = f"{type(exc).__name__}: {exc}"
        record["timing_s"] = {"total": time.perf_counter() - started}
        return record
    finished = time.perf_counter()
    kinds = np.asarray(session.channel_kinds)
    selected = np.asarray(evaluation["selected_channels"], dtype=np.int64)
    record.update(
        group=group_of(session),
        participant=session.meta.get("participant"),
        n_trials=session.n_trials,
        n_samples=session.n_samples,
        duration_s=session.duration_s,
        channel_counts=session.channel_counts(),
        dof_names=list(session.dof_names),
        evaluation=evaluation,
        n_selected=len(selected),
        n_neural_selected=int(np.sum(kinds[selected] == "neural")) if len(selected) else 0,
        sources=sources,
        timing_s={
            "load": loaded - started,
            "evaluate": evaluated - loaded,
            "sources": finished - evaluated,
            "total": finished - started,
            # CPU seconds of this thread: what the session costs on an idle core (BLAS is
            # single-threaded in the pool's workers), however loaded the machine was.
            "cpu": time.thread_time() - cpu_started,
        },
    )
    return record


# -- many sessions ----------------------------------------------------------------------------
@contextlib.contextmanager
def open_executor(
    executor: str | cf.Executor | None = None, workers: int | None = None
) -> Iterator[cf.Executor]:
    """The executor a study runs on, shut down afterwards unless it was passed in.

    Args:
        executor: an Executor (used as is), None or ``"process"`` (a process pool),
            ``"thread"`` (a thread pool) or ``"dask:ADDRESS"`` (a client of the
            dask.distributed scheduler at ADDRESS, e.g. ``dask:tcp://10.0.0.5:8786``).
            Process-pool and dask workers run BLAS single-threaded
            (:func:`limit_blas_threads`): the tasks are the parallelism.
        workers: pool size for process and thread pools (default: the CPU count).
    """
    if isinstance(executor, cf.Executor):
        yield executor
        return
    if workers is not None and int(workers) < 1:
        raise StudyError(f"workers: expected >= 1, got {workers}")
    spec = "process" if executor is None else str(executor)
    if spec in ("process", "thread"):
        n = int(workers) if workers else (os.cpu_count() or 1)
        if spec == "process":
            pool: cf.Executor = cf.ProcessPoolExecutor(
                max_workers=n, initializer=limit_blas_threads
            )
        else:
            pool = cf.ThreadPoolExecutor(max_workers=n)
        with pool:
            yield pool
        return
    kind, _, address = spec.partition(":")
    if kind != "dask":
        raise StudyError(
            f"executor: unknown {spec!r} (expected 'process', 'thread' or 'dask:ADDRESS')"
        )
    if not address:
        raise StudyError("executor: 'dask:' needs a scheduler address, e.g. dask:tcp://host:8786")
    try:
        from distributed import Client
    except ImportError:
        raise StudyError(
            "executor: dask.distributed is not installed (pip install 'handtune[dask]')"
        ) from None
    try:
        client = Client(address)
    except OSError as exc:
        raise StudyError(f"executor: cannot reach the dask scheduler at {address}: {exc}") from None
    try:
        # One BLAS thread per task, as in the process pool (dask's nanny already starts its
        # worker processes so; an in-process cluster's host process is limited here too), so
        # every executor computes the same bits.
        client.run(limit_blas_threads)
        with client.get_executor() as pool:
            yield pool
    finally:
        client.close()


def limit_blas_threads(n: int = 1) -> None:
    """Limit this process's BLAS (OpenBLAS, as numpy's and scipy's wheels ship it) to n
    threads. The initializer of the study's worker processes: the processes are the
    parallelism, and a BLAS thread pool in each of them on top only oversubscribes the cores
    (measured: 2 workers on 2 cores ran no faster than 1 until this)."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        pass
    else:
        threadpool_limits(n)
        return
    try:  # the libraries this process has loaded (Linux); elsewhere nothing to do
        with open("/proc/self/maps", encoding="utf-8") as maps:
            paths = {line.split()[-1] for line in maps if "openblas" in line.lower()}
    except OSError:
        return
    import ctypes

    for path in sorted(paths):
        try:
            library = ctypes.CDLL(path)
        except OSError:
            continue
        for symbol in (
            "scipy_openblas_set_num_threads64_",
            "scipy_openblas_set_num_threads",
            "openblas_set_num_threads64_",
            "openblas_set_num_threads",
        ):
            setter = getattr(library, symbol, None)
            if setter is not None:
                setter(ctypes.c_int(n))
                break


def run_study(
    session_paths: Sequence[str | os.PathLike[str]],
    *,
    seed: int = 0,
    channels: int = 48,
    protocol: str = "paper",
    executor: str | cf.Executor | None = None,
    workers: int | None = None,
    progress: Progress | None = None,
) -> list[dict[str, Any]]:
    """Evaluate every session (:func:`study_session`) on an executor (:func:`open_executor`).

    Returns the records in the order of ``session_paths``, whatever order they finish in.
    Records of sessions that failed carry their ``error``; :func:`summarize_study` leaves them
    out of the statistics.
    """
    paths = [str(Path(p)) for p in session_paths]
    if not paths:
        raise StudyError("session_paths: no sessions to study")
    task = functools.partial(study_session, seed=seed, channels=channels, protocol=protocol)
    results: list[dict[str, Any] | None] = [None] * len(paths)
    with open_executor(executor, workers) as pool:
        futures = {pool.submit(task, path): i for i, path in enumerate(paths)}
        if progress is not None:
            progress(0, len(paths), "")
        try:
            for done, future in enumerate(cf.as_completed(futures), start=1):
                i = futures[future]
                results[i] = future.result()
                if progress is not None:
                    progress(done, len(paths), Path(paths[i]).name)
        except BaseException:
            for future in futures:
                future.cancel()
            raise
    return results  # type: ignore[return-value]  # every slot is filled above

