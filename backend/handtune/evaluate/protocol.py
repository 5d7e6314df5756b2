"""Evaluation protocols (docs/design.md, "Evaluation protocols"; George et al., sec. 2.9).

``paper``: train on the training half, optimise and score on the test half — the paper's
protocol; optimising on the scored trials makes its OKF figure optimistic.
``nested``: split the training trials again (per movement), train on the inner half, optimise
on the other inner half, refit on all training trials with the parameters found and score on
the untouched test half — the honest figure.

KF = the filter state bounded to [-1, 1], unmodified; MKF = the defaults (t = 0.2, g = 1,
directions no training trial cues disabled, g = 0); OKF = the optimised parameters.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from typing import Any

import numpy as np

from ..decoder import Decoder, default_parameters
from ..decoder import stages as registry
from ..decoder.threads import one_blas_thread
from ..session import Session
from .metrics import HOLD_WINDOW, Scores, trial_rmse
from .optimize import (
    DEFAULT_CRITERION,
    DEFAULT_OBJECTIVE,
    GAIN_BOUNDS,
    THRESHOLD_BOUNDS,
    XATOL,
    Progress,
    check_objective,
    objective_value,
)
from .scoring import TrialScorer
from .split import fit_on_split
from .tuning import (  # noqa: F401  (also importable from here, their former address)
    NESTED_TUNING,
    PROTOCOLS,
    TunedParameters,
    _transfer,
    tune_parameters,
)


def _summary(scores: Scores) -> dict[str, Any]:
    return {
        "intended_rmse": scores.intended_rmse,
        "unintended_rmse": scores.unintended_rmse,
        "hold_s": scores.hold_s,
    }


def _downsample(values: np.ndarray, step: int) -> list[list[float]]:
    """(T, D) -> per DOF lists, every ``step``-th sample, rounded to 4 decimals (traces)."""
    return np.round(values[::step].T, 4).tolist()


@one_blas_thread
def evaluate_decoder(
    decoder: Decoder,
    session: Session,
    trials: np.ndarray | None = None,
    thresholds: np.ndarray | None = None,
    gains: np.ndarray | None = None,
    *,
    window: float = HOLD_WINDOW,
    traces: bool = True,
    max_points: int = 1000,
    stages: Mapping[str, np.ndarray] | None = None,
    objective: str | None = None,
    intended_weight: float = 1.0,
    unintended_weight: float = 1.0,
    max_intended_increase: float | None = None,
) -> dict[str, Any]:
    """KF, MKF and current-parameter metrics of a trained decoder on ``trials`` of its raw
    session (None: the trials it did not train on), with downsampled output-vs-cue traces.

    Args:
        thresholds, gains: (D, 2) parameters to score as ``"current"``; None: the decoder's.
        stages: the output stages of ``"current"``, name -> (D,) array (absent: off).
        objective: with it, ``"objective"`` reports each filter's objective of that kind
            (``{"kind", "intended_weight", "unintended_weight", "kf", "mkf", "current"}``).
        max_intended_increase: with it, ``"constraint"`` says whether ``current``'s intended
            RMSE is within (1 + X) × the KF's on these trials (``{"max_intended_increase",
            "met", "intended_change"}``).
        traces: include ``"traces"``: the aligned cue, KF, MKF and current output per DOF, every
            ``ceil(T / max_points)``-th sample, times in seconds and the scored windows.

    Returns:
        A JSON-safe dict (None where a mean is over an empty set).
    """
    thresholds = decoder.thresholds_ if thresholds is None else np.asarray(thresholds, float)
    gains = decoder.gains_ if gains is None else np.asarray(gains, float)
    scorer = TrialScorer(decoder, session, trials, window=window)
    kf = scorer.kf_output()
    default_t, default_g = default_parameters(decoder.cued_)
    mkf = scorer.output(default_t, default_g)
    stages = {k: v for k, v in (stages or {}).items() if v is not None}
    current = scorer.output(thresholds, gains, stages=stages)
    kinematics = scorer.aligned.kinematics

    def metrics(output: np.ndarray) -> dict[str, Any]:
        per_trial = trial_rmse(output, kinematics, scorer.bounds)
        return {**scorer.scores(output).to_dict(), "trial_rmse": _rounded(per_trial)}

    movements = scorer.aligned.movements()
    result: dict[str, Any] = {
        "trials": scorer.trials.tolist(),
        "movements": [movements[i] for i in scorer.trials],
        "intended": scorer.intended.tolist(),
        "dof_names": list(session.dof_names),
        "kf": metrics(kf),
        "mkf": metrics(mkf),
        "current": {**metrics(current), "thresholds": thresholds.tolist(), "gains": gains.tolist()},
    }
    if stages:  # every tunable stage's key, null where not given
        result["current"]["stages"] = {
            s.name: s.to_json(stages[s.name]) if s.name in stages else None
            for s in registry.stages() if s.tuning is not None}
    if objective is not None or max_intended_increase is not None:
        scores = {k: scorer.scores(v) for k, v in (("kf", kf), ("mkf", mkf),
                                                    ("current", current))}
    if objective is not None:
        kind = check_objective(objective)
        result["objective"] = {
            "kind": kind, "intended_weight": float(intended_weight),
            "unintended_weight": float(unintended_weight),
            **{k: objective_value(v, intended_weight, unintended_weight, kind)
               for k, v in scores.items()},
        }
    if max_intended_increase is not None:
        result["constraint"] = constraint_report(
            max_intended_increase, scores["kf"].intended_rmse, scores["current"].intended_rmse)
    if traces:
        step = max(1, -(-len(kf) // max(int(max_points), 1)))
        rate = scorer.aligned.rate_hz
        result["traces"] = {
            "t_s": np.round(np.arange(0, len(kf), step) / rate, 4).tolist(),
            "cue": _downsample(kinematics, step),
            "kf": _downsample(kf, step),
            "mkf": _downsample(mkf, step),
            "current": _downsample(current, step),
            "trial_windows_s": (scorer.bounds / rate).round(4).tolist(),
        }
    return result


def _rounded(values: np.ndarray) -> list[list[float]]:
    return np.round(values, 6).tolist()


def constraint_report(max_intended_increase: float, kf_intended: float | None,
                      intended: float | None) -> dict[str, Any]:
    """``{"max_intended_increase", "met", "intended_change"}``: whether ``intended`` is
    within (1 + X) × ``kf_intended`` (met when there is no intended movement to score)."""
    x = float(max_intended_increase)
    if not (np.isfinite(x) and x >= 0):
        raise ValueError(f"max_intended_increase: expected a finite value >= 0, got {x}")
    if kf_intended is None or intended is None:
        return {"max_intended_increase": x, "met": True, "intended_change": None}
    change = intended / kf_intended - 1.0 if kf_intended > 0 else 0.0
    return {"max_intended_increase": x, "met": bool(intended <= (1.0 + x) * kf_intended),
            "intended_change": float(change)}


@one_blas_thread
def evaluate_session(
    session: Session,
    *,
    seed: int = 0,
    channels: int = 48,
    protocol: str = "paper",
    intended_weight: float = 1.0,
    unintended_weight: float = 1.0,
    uniform: bool = False,
    threshold_bounds: tuple[float, float] = THRESHOLD_BOUNDS,
    gain_bounds: tuple[float, float] = GAIN_BOUNDS,
    xatol: float = XATOL,
    window: float = HOLD_WINDOW,
    progress: Progress | None = None,
    objective: str = DEFAULT_OBJECTIVE,
    stages: tuple[str, ...] = (),
    max_intended_increase: float | None = None,
    criterion: str = DEFAULT_CRITERION,
    nested_tuning: str = "inner",
) -> dict[str, Any]:
    """Split, train, optimise and score one session: the ``handtune evaluate --json`` object.

    Returns:
        ``{"lag_samples", "selected_channels", "split": {"train", "test"}, "protocol",
        "kf", "mkf", "okf", "timing_s": {"train", "optimize"}, ...}`` where each filter has
        ``intended_rmse``, ``unintended_rmse`` (None when the scored trials have no such
        pair) and ``hold_s``; ``mkf`` and ``okf`` also ``thresholds`` and ``gains`` (per DOF
        [pos, neg]); ``okf`` also ``objective`` (its value, of kind ``objective_kind``),
        ``per_dof``, ``intended_weight`` (the one used: with ``max_intended_increase``, the
        one the search chose), ``stages`` (None, or the tuned stages' values per DOF)
        and ``constraint`` (None, or ``{"max_intended_increase", "met", "intended_change",
        "predicted", ...}`` judged on the tuning trials, ``predicted`` the cross-validated
        intended change with its interval, with ``met_on_scored`` and
        ``intended_change_on_scored`` measured on the scored ones), ``reach`` (per cued
        direction, can the output reach its cue), ``reachable`` and ``on_bounds`` (the
        parameters on a search bound and what they do). JSON-safe, no NaN.
    """
    if protocol not in PROTOCOLS:
        raise ValueError(f"protocol: expected one of {PROTOCOLS}, got {protocol!r}")
    objective = check_objective(objective)
    options: dict[str, Any] = {
        "mode": "uniform" if uniform else "per_dof",
        "intended_weight": intended_weight,
        "unintended_weight": unintended_weight,
        "threshold_bounds": threshold_bounds,
        "gain_bounds": gain_bounds,
        "xatol": xatol,
        "progress": progress,
        "objective": objective,
        "stages": tuple(stages),
        "max_intended_increase": max_intended_increase,
        "criterion": criterion,
        "nested_tuning": nested_tuning,
    }
    started = time.perf_counter()
    decoder, train, test = fit_on_split(session, channels=channels, seed=seed)
    train_s = time.perf_counter() - started
    started = time.perf_counter()
    tuned = tune_parameters(decoder, session, protocol, seed=seed, window=window, **options)
    thresholds, gains, result = tuned.thresholds, tuned.gains, tuned.result
    scorer = TrialScorer(decoder, session, test, window=window)
    extra: dict[str, Any] = {}
    if tuned.inner_split is not None:
        extra["inner_split"] = tuned.inner_split
    optimize_s = time.perf_counter() - started
    default_t, default_g = default_parameters(decoder.cued_)
    okf = scorer.scores(scorer.output(thresholds, gains, stages=tuned.stage_arrays))
    kf = scorer.scores(scorer.kf_output())
    constraint = None
    if result.constraint is not None:
        scored = constraint_report(max_intended_increase, kf.intended_rmse, okf.intended_rmse)
        constraint = {**result.constraint, "met_on_scored": scored["met"],
                      "intended_change_on_scored": scored["intended_change"]}
    kinds = [session.channel_kinds[c] for c in decoder.channels_]
    return {
        "lag_samples": int(decoder.lag_),
        "selected_channels": [int(c) for c in decoder.channels_],
        "split": {"train": train.tolist(), "test": test.tolist()},
        "protocol": protocol,
        "kf": _summary(kf),
        "mkf": {
            **_summary(scorer.scores(scorer.output(default_t, default_g))),
            "thresholds": default_t.tolist(),
            "gains": default_g.tolist(),
        },
        "okf": {
            **_summary(okf),
            "thresholds": thresholds.tolist(),
            "gains": gains.tolist(),
            "objective": objective_value(okf, result.intended_weight, unintended_weight,
                                         objective),
            "per_dof": okf.to_dict()["per_dof"],
            "mode": result.mode,
            "n_evaluations": result.n_evaluations,
            "objective_kind": objective,
            "intended_weight": float(result.intended_weight),
            "stages": tuned.stages,
            "constraint": constraint,
            "reach": tuned.reach,
            "reachable": tuned.reachable,
            "on_bounds": tuned.on_bounds,
        },
        "timing_s": {"train": train_s, "optimize": optimize_s},
        "dof_names": list(session.dof_names),
        "channel_kinds_selected": {k: kinds.count(k) for k in ("neural", "emg")},
        "intended_weight": float(intended_weight),
        "unintended_weight": float(unintended_weight),
        "objective_kind": objective,
        "hold_window": float(window),
        "rate_hz": float(session.rate_hz),
        "cued": decoder.cued_.tolist(),
        **extra,
    }
