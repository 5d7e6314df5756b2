"""What the job workers compute. Each function reads files and returns plain, picklable
values; none writes to the store (the server does, after the worker returned).

Job functions take ``progress(fraction, message)`` first; quick calls (evaluation) do not.
"""

from __future__ import annotations

import collections
import os
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from ..decoder import Decoder
from ..session import Session, load_session

Progress = Callable[[float, str], None]

_QUEUE: Any = None  # the progress queue of a worker process (set by init_worker)
_CACHE_LOCK = threading.Lock()
_SESSIONS: collections.OrderedDict[tuple[str, int], Session] = collections.OrderedDict()
_DECODERS: collections.OrderedDict[tuple[str, int], Decoder] = collections.OrderedDict()
SESSION_CACHE = 1  # a standard session is ~75 MB; one per worker
DECODER_CACHE = 4


WORKER_NICENESS = 5  # jobs yield the CPU to the API and the 30 Hz live loop


def init_worker(progress_queue: Any, server_pid: int | None = None) -> None:
    """Initializer of a worker process: the progress queue, a lower CPU priority, and a
    watch on the server (``server_pid``): the worker ends the moment the server does, even
    when the server was killed (``kill -9``) and could not stop it."""
    global _QUEUE
    _QUEUE = progress_queue
    try:
        os.nice(WORKER_NICENESS)
    except OSError:  # not permitted here: run at normal priority
        pass
    if server_pid is not None:
        threading.Thread(target=_watch_server, args=(server_pid,), name="server-watch",
                         daemon=True).start()


def _watch_server(server_pid: int, poll_s: float = 0.5) -> None:
    """Exit when process ``server_pid`` (this worker's parent) is gone.

    A thread rather than ``prctl(PR_SET_PDEATHSIG)``: that signal follows the *thread* that
    forked the worker, and the pool forks from whichever thread submits, so a worker would be
    killed when an idle request thread ends. Linux: a pidfd becomes readable when the process
    exits (no delay); elsewhere the parent pid is polled every ``poll_s``.
    """
    import select

    if os.getppid() != server_pid:  # the server died before the worker got here
        os._exit(0)
    fd = None
    if hasattr(os, "pidfd_open"):
        try:
            fd = os.pidfd_open(server_pid)
        except OSError:
            fd = None
    if fd is not None:
        if os.getppid() == server_pid:
            select.select([fd], [], [])
        os._exit(0)
    while os.getppid() == server_pid:
        time.sleep(poll_s)
    os._exit(0)


def warm_up() -> None:
    """Import the numeric modules so that the first job does not wait for them."""
    import handtune.evaluate
    import handtune.simulate  # noqa: F401


def run_job(job_id: str | None, fn: Callable[..., Any], args: tuple[Any, ...],
            progress_queue: Any = None) -> Any:
    """Worker entry of a job: mark it running, run ``fn(progress, *args)``. With ``job_id``
    None (a quick call that has no job row) progress goes nowhere."""
    out = progress_queue if progress_queue is not None else _QUEUE
    if job_id is None:
        out = None

    def progress(fraction: float, message: str) -> None:
        if out is not None:
            out.put((job_id, "running", float(fraction), str(message)))

    if out is not None:
        out.put((job_id, "running", 0.0, "started"))
    return fn(progress, *args)


# -- cached inputs ----------------------------------------------------------------------------
def _key(path: str | Path) -> tuple[str, int]:
    return str(path), os.stat(path).st_mtime_ns


def cached_session(path: str | Path) -> Session:
    key = _key(path)
    with _CACHE_LOCK:
        if key in _SESSIONS:
            _SESSIONS.move_to_end(key)
            return _SESSIONS[key]
    session = load_session(path)
    with _CACHE_LOCK:
        _SESSIONS[key] = session
        while len(_SESSIONS) > SESSION_CACHE:
            _SESSIONS.popitem(last=False)
    return session


def cached_decoder(path: str | Path) -> Decoder:
    key = _key(path)
    with _CACHE_LOCK:
        if key in _DECODERS:
            _DECODERS.move_to_end(key)
            return _DECODERS[key]
    decoder = Decoder.from_json(Path(path).read_text())
    with _CACHE_LOCK:
        _DECODERS[key] = decoder
        while len(_DECODERS) > DECODER_CACHE:
            _DECODERS.popitem(last=False)
    return decoder


# -- jobs -----------------------------------------------------------------------------------
def train(progress: Progress, session_path: str, channels: int, seed: int,
          protocol: str, parameters: list | None = None,
          parameters_from: str | None = None) -> dict[str, Any]:
    """:func:`handtune.services.train` on a stored session file (``parameters``: a
    recalibration's DOF objects of decoder ``parameters_from``)."""
    from .. import services

    session = cached_session(session_path)
    progress(0.2, "session loaded")
    trained = services.train(session, channels=channels, seed=seed, protocol=protocol,
                             parameters=parameters, parameters_from=parameters_from)
    progress(0.9, "decoder fitted")
    return trained


def simulate(progress: Progress, out_path: str, preset: str, seed: int, trials: int,
             hold_s: float) -> dict[str, Any]:
    """Simulate a session into ``out_path`` (in the store's tmp/); returns its summary."""
    from ..simulate import simulate_session
    from ..store import session_summary

    session = simulate_session(preset=preset, seed=seed, trials=trials, hold_s=hold_s)
    progress(0.8, "simulated")
    session.save(out_path)
    return session_summary(session)


def import_session(progress: Progress, path: str, formats: list[str],
                   out_path: str, limits: dict[str, int | None] | None = None,
                   ) -> dict[str, Any]:
    """Import an uploaded file with ``handtune.importers`` (trying ``formats`` in order) into a
    format-1 file at ``out_path``; returns its summary. The first format's error is raised
    when none works; a :class:`~handtune.session.TooLarge` at once (another importer would
    only allocate as much again). ``limits``: ``memory_bytes`` and ``stream_bytes`` of
    :func:`~handtune.importers.import_file`. A session that cannot train is refused
    (:func:`~handtune.session.check_trainable`); integer features are stored compactly."""
    from ..importers import import_file
    from ..session import SessionError, TooLarge, check_trainable
    from ..store import session_summary

    errors: list[SessionError] = []
    for fmt in formats:
        try:
            session = import_file(fmt, path, **(limits or {}))
            break
        except TooLarge:
            raise
        except SessionError as exc:
            errors.append(exc)
    else:
        raise errors[0]
    check_trainable(session)
    session.save(out_path, compact=True)
    return session_summary(session)


def validate_upload(progress: Progress, path: str, out_path: str, max_bytes: int,
                    memory_bytes: int | None) -> dict[str, Any]:
    """Validate an uploaded format-1 file (in a worker: the server process never holds the
    arrays): ``{"summary", "path"}``, the path to store. A compressed file is copied
    uncompressed to ``out_path`` member by member, dtypes kept (so an int array is stored as
    the int array it is); an uncompressed one is stored as it came."""
    from ..session import check_trainable, store_uncompressed
    from ..store import session_summary
    from ..store.arrays import is_stored

    session = load_session(path, max_bytes=max_bytes, memory_bytes=memory_bytes)
    check_trainable(session)
    summary = session_summary(session)
    del session
    if is_stored(Path(path)):
        return {"summary": summary, "path": path}
    store_uncompressed(path, out_path)
    return {"summary": summary, "path": out_path}


DEMO_SESSION = {"preset": "amputee-emg", "seed": 0, "trials": 4, "hold_s": 5.0}


def demo(progress: Progress, out_path: str) -> dict[str, Any]:
    """The first-start demo: a simulated participant (:data:`DEMO_SESSION`) and its decoder."""
    spec = DEMO_SESSION
    summary = simulate(lambda f, m: progress(0.4 * f, m), out_path, spec["preset"],
                       spec["seed"], spec["trials"], spec["hold_s"])
    trained = train(lambda f, m: progress(0.4 + 0.6 * f, m), out_path, 48, 0, "paper")
    return {"summary": summary, **trained}


def _stage_arrays(stages: dict[str, Any] | None, n_dofs: int) -> dict[str, np.ndarray]:
    """The (D,) arrays of a stages object (JSON form, ``{name: [value per DOF]}``), each
    value checked by its registered stage; a stage absent or null is left out."""
    from ..decoder import stages as registry

    out = {}
    for name, values in (stages or {}).items():
        if values is None:
            continue
        stage = registry.get(name)
        if len(values) != n_dofs:
            raise ValueError(f"{name}: expected {n_dofs} values, got {len(values)}")
        out[name] = stage.to_array([stage.parse(v) for v in values])
    return out


def optimize(progress: Progress, session_path: str, decoder_path: str, mode: str,
             protocol: str, seed: int, intended_weight: float, unintended_weight: float,
             thresholds: list, gains: list, objective: str = "pooled",
             stages: list[str] | tuple[str, ...] = (),
             max_intended_increase: float | None = None,
             current_stages: dict[str, Any] | None = None,
             criterion: str = "cv-bound", nested_tuning: str = "inner") -> dict[str, Any]:
    """Optimise thresholds and gains (per DOF or uniform; with ``stages``, those output
    stages per DOF too) under a protocol; score the ``before`` (the given current parameters
    and ``current_stages``) and ``after`` on the test trials.

    ``paper``: optimise on the test trials. ``nested``: fit an inner decoder on half of the
    training trials, optimise on the other half, carry the parameters over (directions the
    inner fit did not see keep the MKF defaults). With ``max_intended_increase`` X the
    intended weight is searched for the largest unintended cut whose intended RMSE is
    within (1 + X) x the KF's on the tuning trials, the limit held to ``criterion``;
    ``nested_tuning`` what the nested protocol tunes on (:func:`tune_parameters`).

    Every result carries ``predicted`` (the cross-validated intended and unintended change
    on new trials, with its interval) and ``measured`` (the change against the KF on the
    test trials: the honest one in ``nested``, the tuned trials' own in ``paper``).
    """
    from ..evaluate import evaluate_decoder, tune_parameters

    session = cached_session(session_path)
    decoder = cached_decoder(decoder_path)
    progress(0.05, "loaded")
    tuned = tune_parameters(decoder, session, protocol, seed=seed, mode=mode,
                            intended_weight=intended_weight,
                            unintended_weight=unintended_weight, objective=objective,
                            stages=tuple(stages), max_intended_increase=max_intended_increase,
                            criterion=criterion, nested_tuning=nested_tuning, predict=True,
                            progress=_scaled(progress, 0.05, 0.9))
    result, new_t, new_g = tuned.result, tuned.thresholds, tuned.gains
    extra = {} if tuned.inner_split is None else {"inner_split": tuned.inner_split}
    d = len(decoder.dof_names_)
    old = _stage_arrays(current_stages, d)
    before = evaluate_decoder(decoder, session, None, np.asarray(thresholds),
                              np.asarray(gains), traces=False, stages=old or None)
    # Stages not tuned stay as they are when the result is applied; score them so.
    new = {**old, **(tuned.stage_arrays or {})}
    after = evaluate_decoder(decoder, session, None, new_t, new_g, traces=False,
                             stages=new or None)
    progress(0.98, "scored")
    constraint = result.constraint
    if constraint is not None:
        from ..evaluate.protocol import constraint_report

        scored = constraint_report(max_intended_increase, before["kf"]["intended_rmse"],
                                   after["current"]["intended_rmse"])
        constraint = {**constraint, "met_on_scored": scored["met"],
                      "intended_change_on_scored": scored["intended_change"]}
    return {
        "mode": mode, "protocol": protocol,
        "intended_weight": float(result.intended_weight), "unintended_weight": unintended_weight,
        "thresholds": np.asarray(new_t).tolist(), "gains": np.asarray(new_g).tolist(),
        "objective": float(result.objective), "n_evaluations": int(result.n_evaluations),
        "timing_s": float(result.timing_s),
        "before": {"kf": before["kf"], "mkf": before["mkf"], "current": before["current"]},
        "after": after["current"],
        "objective_kind": result.objective_kind,
        "stages": tuned.stages,
        "constraint": constraint,
        "okf": {"intended_weight": float(result.intended_weight), "constraint": constraint},
        "reach": tuned.reach, "reachable": tuned.reachable, "on_bounds": tuned.on_bounds,
        "predicted": tuned.predicted,
        "measured": measured_change(before["kf"], after["current"], protocol),
        "nested_tuning": nested_tuning if protocol == "nested" else None,
        **extra,
    }


def measured_change(kf: dict[str, Any], after: dict[str, Any], protocol: str
                    ) -> dict[str, Any]:
    """``{"intended_change", "unintended_change", "honest"}``: the proposal against the KF
    on the test trials (None where the KF's RMSE is absent or 0); ``honest`` when the search
    never saw them (the nested protocol)."""
    def change(key: str) -> float | None:
        base, value = kf.get(key), after.get(key)
        return None if not base or value is None else float(value / base - 1.0)

    return {"intended_change": change("intended_rmse"),
            "unintended_change": change("unintended_rmse"), "honest": protocol == "nested"}


def frontier(progress: Progress, session_path: str, decoder_path: str, weights: list[float],
             unintended_weight: float, objective: str = "pooled",
             stages: list[str] | tuple[str, ...] = (),
             compare_stages: list[str] | tuple[str, ...] = ()) -> dict[str, Any]:
    """The intended / unintended frontier on the decoder's test trials; with
    ``compare_stages``, a second curve tuned with those stages (``stages_points``)."""
    from ..evaluate import frontier as run_frontier

    session = cached_session(session_path)
    decoder = cached_decoder(decoder_path)
    progress(0.05, "loaded")
    return run_frontier(decoder, session, None, weights=tuple(weights),
                        unintended_weight=unintended_weight, objective=objective,
                        stages=tuple(stages), compare_stages=tuple(compare_stages),
                        progress=_scaled(progress, 0.05, 0.99))


def evaluate(session_path: str, decoder_path: str, thresholds: list, gains: list,
             max_points: int, stages: dict[str, Any] | None = None,
             objective: str | None = None,
             max_intended_increase: float | None = None) -> dict[str, Any]:
    """KF / MKF / given-parameter metrics on the test trials, with traces (the given
    parameters with their output ``stages``; ``objective`` and ``max_intended_increase``:
    see :func:`handtune.evaluate.evaluate_decoder`)."""
    from ..evaluate import evaluate_decoder

    session = cached_session(session_path)
    decoder = cached_decoder(decoder_path)
    arrays = _stage_arrays(stages, len(decoder.dof_names_))
    return evaluate_decoder(decoder, session, None, np.asarray(thresholds), np.asarray(gains),
                            traces=True, max_points=max_points, stages=arrays or None,
                            objective=objective,
                            max_intended_increase=max_intended_increase)


def _scaled(progress: Progress, start: float, stop: float) -> Progress:
    return lambda f, m: progress(start + (stop - start) * float(f), m)
