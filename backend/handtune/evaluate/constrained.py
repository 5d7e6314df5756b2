"""The constrained search along the intended weight: :func:`optimize_constrained` finds the
largest unintended cut whose intended RMSE stays within (1 + X) × the KF's on the scored
(tuning) trials, and by default on trials it never saw as the cross-validation predicts
them (issue 25), by a search over the intended weight, each step one
:func:`~.dof_search.optimize_parameters` run.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

import numpy as np

from ..decoder.threads import one_blas_thread
from .dof_search import optimize_parameters
from .generalise import FoldPredictor
from .objective import OptimizationResult, Progress
from .scoring import TrialScorer

CONSTRAINT_WEIGHTS = (1.0 / 16.0, 16.0)  # the intended weights the constrained search spans
CONSTRAINT_BISECTIONS = 4
# What the limit is held to: "tuning", the tuned trials' own intended change (optimistic on
# new trials); "cv", also the cross-validated prediction (.generalise); "cv-bound", also
# the upper end of its interval.
CRITERIA = ("tuning", "cv", "cv-bound")
DEFAULT_CRITERION = "cv-bound"
# Why a constrained proposal is not a clean choice (``constraint["fallback"]``; None when it is).
FALLBACKS = ("no-unintended-cut", "limit-not-met")


@one_blas_thread
def optimize_constrained(
    scorer: TrialScorer,
    max_intended_increase: float,
    *,
    intended_weight: float = 1.0,
    progress: Progress | None = None,
    criterion: str = DEFAULT_CRITERION,
    **options: Any,
) -> OptimizationResult:
    """The largest unintended cut whose intended RMSE stays within (1 + X) × the KF's on the
    scorer's trials (the tuning trials), X = ``max_intended_increase``, by a search over the
    intended weight along the frontier (``options``: those of :func:`optimize_parameters`).

    From ``intended_weight`` the weight is halved while the constraint holds (less weight on
    intended movement cuts more unintended movement) or doubled until it holds, within
    :data:`CONSTRAINT_WEIGHTS`; the step where it starts to hold is then bisected
    (geometrically, :data:`CONSTRAINT_BISECTIONS` times). A weight meets the constraint when
    its tuned intended RMSE is within the limit and, with ``criterion`` "cv" / "cv-bound",
    its cross-validated prediction (:class:`~.generalise.FoldPredictor`) or that
    prediction's upper end is too. Of the weights meeting it, the one with the lowest
    predicted (with "tuning": tuned) unintended change is returned (the frontier need not be
    monotonic); :func:`_choose` says what happens when none cuts unintended movement or none
    meets the limit (``constraint["fallback"]``, :data:`FALLBACKS`). Its ``constraint`` is
    ``{"max_intended_increase", "met", "kf_intended_rmse", "intended_change",
    "weights_tried", "criterion", "predicted", "fallback"}``.
    """
    x = float(max_intended_increase)
    if not (np.isfinite(x) and x >= 0):
        raise ValueError(f"max_intended_increase: expected a finite value >= 0, got {x}")
    if not (np.isfinite(intended_weight) and intended_weight > 0):
        raise ValueError(f"intended_weight: expected a value > 0, got {intended_weight}")
    if criterion not in CRITERIA:
        raise ValueError(f"criterion: expected one of {CRITERIA}, got {criterion!r}")
    started = time.perf_counter()
    kf_scores = scorer.scores(scorer.kf_output())
    kf = kf_scores.intended_rmse
    if kf is None:
        raise ValueError("max_intended_increase: the scored trials have no intended movement")
    limit = (1.0 + x) * kf
    low_w, high_w = CONSTRAINT_WEIGHTS
    tried: dict[float, OptimizationResult] = {}
    predicted: dict[float, dict[str, Any] | None] = {}
    predictor = FoldPredictor(scorer)
    expected = 3 + CONSTRAINT_BISECTIONS

    def meets(w: float) -> bool:
        if _intended(tried[w]) > limit:
            return False
        p = predicted.get(w)
        if criterion == "tuning" or p is None:
            return True
        return (p["interval"][1] if criterion == "cv-bound" else p["intended_change"]) <= x

    def run(w: float) -> bool:
        i = len(tried)

        def inner(fraction: float, message: str) -> None:
            if progress is not None:
                progress(min((i + fraction) / expected, 0.99), f"weight {w:.3g}: {message}")

        tried[w] = optimize_parameters(scorer, intended_weight=w, progress=inner, **options)
        if criterion != "tuning" and _intended(tried[w]) <= limit:
            inner(0.5, "cross-validating")
            predicted[w] = predictor.predict(w, **options)
        return meets(w)

    w = float(min(max(intended_weight, low_w), high_w))
    failing: float | None = None
    meeting: float | None = None
    if run(w):
        meeting = w
        while w / 2 >= low_w:
            w /= 2
            if not run(w):
                failing = w
                break
            meeting = w
    else:
        failing = w
        while w * 2 <= high_w:
            w *= 2
            if run(w):
                meeting = w
                break
            failing = w
    if failing is not None and meeting is not None:
        for _ in range(CONSTRAINT_BISECTIONS):
            mid = float(np.sqrt(failing * meeting))
            if run(mid):
                meeting = mid
            else:
                failing = mid
    met = [w for w in tried if meets(w)]
    best_w, fallback = _choose(tried, predicted, met, criterion, limit, x,
                               kf_scores.unintended_rmse)
    best = tried[best_w]
    if progress is not None:
        progress(1.0, f"weight {best.intended_weight:.3g} chosen")
    constraint = {
        "max_intended_increase": x,
        "met": bool(met),
        "kf_intended_rmse": float(kf),
        "intended_change": (_intended(best) / kf - 1.0) if kf > 0 else 0.0,
        "weights_tried": sorted(tried),
        "criterion": criterion,
        "predicted": _prediction(predictor, predicted, best, options),
        "fallback": fallback,
    }
    return dataclasses.replace(
        best, constraint=constraint, timing_s=time.perf_counter() - started,
        n_evaluations=sum(r.n_evaluations for r in tried.values()))


def _choose(tried: dict[float, OptimizationResult], predicted: dict[float, dict[str, Any] | None],
            met: list[float], criterion: str, limit: float, x: float, kf_unintended: float | None
            ) -> tuple[float, str | None]:
    """The chosen weight, and why when it is not a clean choice (:data:`FALLBACKS`).

    Among the weights meeting the limit, the lowest unintended change against the KF: the
    cross-validated prediction's where there is one (the tuned trials' own cut is
    optimistic), else the tuned trials'. A proposal that moves unintended DOFs more than the
    plain KF is only chosen when every weight meeting the limit does: the least bad, flagged
    ``"no-unintended-cut"``. When none meets the limit: the one closest to it (its tuned,
    and with a cross-validated criterion its predicted, excess), flagged ``"limit-not-met"``."""
    def change(w: float) -> tuple[float, float]:
        r = tried[w]
        p = None if criterion == "tuning" else predicted.get(w)
        if p is not None and p.get("unintended_change") is not None:
            return (float(p["unintended_change"]), _intended(r))
        if kf_unintended:
            return (_unintended(r) / kf_unintended - 1.0, _intended(r))
        return (0.0, _intended(r))

    if met:
        best = min(met, key=change)
        return best, (None if change(best)[0] < 0 or not kf_unintended
                      else "no-unintended-cut")

    def excess(w: float) -> tuple[float, float]:
        over = _intended(tried[w]) / limit - 1.0 if limit > 0 else 0.0
        p = predicted.get(w)
        if criterion != "tuning" and p is not None:
            bound = p["interval"][1] if criterion == "cv-bound" else p["intended_change"]
            over = max(over, bound - x)
        return (over, _unintended(tried[w]))

    return min(tried, key=excess), "limit-not-met"


def _intended(result: OptimizationResult) -> float:
    return 0.0 if result.intended_rmse is None else result.intended_rmse


def _unintended(result: OptimizationResult) -> float:
    return 0.0 if result.unintended_rmse is None else result.unintended_rmse


def _prediction(predictor: FoldPredictor, predicted: dict[float, dict[str, Any] | None],
                best: OptimizationResult, options: dict[str, Any]) -> dict[str, Any] | None:
    """The chosen weight's cross-validated intended change (computed now if the search did
    not need it, so that every proposal reports one)."""
    w = best.intended_weight
    if w not in predicted:
        options = {k: v for k, v in options.items() if k != "progress"}
        predicted[w] = predictor.predict(w, **options)
    return predicted[w]
