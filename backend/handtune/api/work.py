"""What the job workers compute. Each function reads files and returns plain, picklable
values; none writes to the store (the server does, after the worker returned).

Job functions take ``progress(fraction, message)`` first; quick calls (evaluation) do not.
"""

from __future__ import annotations

import collections
import os
import threading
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


def init_worker(progress_queue: Any) -> None:
    """Initializer of a worker process: the progress queue, and a lower CPU priority."""
    global _QUEUE
    _QUEUE = progress_queue
    try:
        os.nice(WORKER_NICENESS)
    except OSError:  # not permitted here: run at normal priority
        pass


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
          protocol: str) -> dict[str, Any]:
    """:func:`handtune.services.train` on a stored session file."""
    from .. import services

    session = cached_session(session_path)
    progress(0.2, "session loaded")
    trained = services.train(session, channels=channels, seed=seed, protocol=protocol)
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
                   out_path: str) -> dict[str, Any]:
    """Import an uploaded file with ``handtune.importers`` (trying ``formats`` in order) into a
    format-1 file at ``out_path``; returns its summary. The first format's error is raised
    when none works."""
    from ..importers import import_file
    from ..session import SessionError
    from ..store import session_summary

    errors: list[SessionError] = []
    for fmt in formats:
        try:
            session = import_file(fmt, path)
            break
        except SessionError as exc:
            errors.append(exc)
    else:
        raise errors[0]
    session.save(out_path)
    return session_summary(session)


DEMO_SESSION = {"preset": "amputee-emg", "seed": 0, "trials": 4, "hold_s": 5.0}


def demo(progress: Progress, out_path: str) -> dict[str, Any]:
    """The first-start demo: a simulated participant (:data:`DEMO_SESSION`) and its decoder."""
    spec = DEMO_SESSION
    summary = simulate(lambda f, m: progress(0.4 * f, m), out_path, spec["preset"],
                       spec["seed"], spec["trials"], spec["hold_s"])
    trained = train(lambda f, m: progress(0.4 + 0.6 * f, m), out_path, 48, 0, "paper")
    return {"summary": summary, **trained}


def optimize(progress: Progress, session_path: str, decoder_path: str, mode: str,
             protocol: str, seed: int, intended_weight: float, unintended_weight: float,
             thresholds: list, gains: list) -> dict[str, Any]:
    """Optimise thresholds and gains (per DOF or uniform) under a protocol; score the
    ``before`` (the given current parameters) and ``after`` on the test trials.

    ``paper``: optimise on the test trials. ``nested``: fit an inner decoder on half of the
    training trials, optimise on the other half, carry the parameters over (directions the
    inner fit did not see keep the MKF defaults).
    """
    from ..evaluate import evaluate_decoder, tune_parameters

    session = cached_session(session_path)
    decoder = cached_decoder(decoder_path)
    progress(0.05, "loaded")
    tuned = tune_parameters(decoder, session, protocol, seed=seed, mode=mode,
                            intended_weight=intended_weight,
                            unintended_weight=unintended_weight,
                            progress=_scaled(progress, 0.05, 0.9))
    result, new_t, new_g = tuned.result, tuned.thresholds, tuned.gains
    extra = {} if tuned.inner_split is None else {"inner_split": tuned.inner_split}
    before = evaluate_decoder(decoder, session, None, np.asarray(thresholds),
                              np.asarray(gains), traces=False)
    after = evaluate_decoder(decoder, session, None, new_t, new_g, traces=False)
    progress(0.98, "scored")
    return {
        "mode": mode, "protocol": protocol,
        "intended_weight": intended_weight, "unintended_weight": unintended_weight,
        "thresholds": np.asarray(new_t).tolist(), "gains": np.asarray(new_g).tolist(),
        "objective": float(result.objective), "n_evaluations": int(result.n_evaluations),
        "timing_s": float(result.timing_s),
        "before": {"kf": before["kf"], "mkf": before["mkf"], "current": before["current"]},
        "after": after["current"],
        **extra,
    }


def frontier(progress: Progress, session_path: str, decoder_path: str, weights: list[float],
             unintended_weight: float) -> dict[str, Any]:
    """The intended / unintended frontier on the decoder's test trials."""
    from ..evaluate import frontier as run_frontier

    session = cached_session(session_path)
    decoder = cached_decoder(decoder_path)
    progress(0.05, "loaded")
    return run_frontier(decoder, session, None, weights=tuple(weights),
                        unintended_weight=unintended_weight,
                        progress=_scaled(progress, 0.05, 0.99))


def evaluate(session_path: str, decoder_path: str, thresholds: list, gains: list,
             max_points: int) -> dict[str, Any]:
    """KF / MKF / given-parameter metrics on the test trials, with traces."""
    from ..evaluate import evaluate_decoder

    session = cached_session(session_path)
    decoder = cached_decoder(decoder_path)
    return evaluate_decoder(decoder, session, None, np.asarray(thresholds), np.asarray(gains),
                            traces=True, max_points=max_points)


def _scaled(progress: Progress, start: float, stop: float) -> Progress:
    return lambda f, m: progress(start + (stop - start) * float(f), m)
