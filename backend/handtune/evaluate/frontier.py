"""The intended / unintended trade-off as a frontier (issue 9): the per-DOF optimisation run
over a range of intended weights, reusing one trained filter and its cached decoding.

Each point carries its parameters and scores; a point is *dominated* when another point is no
worse on both intended and unintended RMSE and better on one; ``beats_kf`` says whether both
measures are strictly below the plain Kalman filter's.
"""

from __future__ import annotations

import dataclasses
import itertools
import time
from typing import Any

import numpy as np

from ..decoder import Decoder, default_parameters
from ..decoder.threads import one_blas_thread
from ..session import Session
from .metrics import HOLD_WINDOW
from .optimize import (
    DEFAULT_OBJECTIVE,
    GAIN_BOUNDS,
    THRESHOLD_BOUNDS,
    XATOL,
    Progress,
    check_objective,
    check_stages,
    optimize_parameters,
)
from .scoring import TrialScorer

DEFAULT_WEIGHTS = (0.5, 1.0, 1.5, 2.0, 3.0, 4.0)


@dataclasses.dataclass(frozen=True, eq=False)
class FrontierPoint:
    """One optimisation of the frontier; thresholds and gains are (D, 2)."""

    intended_weight: float
    unintended_weight: float
    thresholds: np.ndarray
    gains: np.ndarray
    intended_rmse: float | None
    unintended_rmse: float | None
    hold_s: float
    objective: float
    dominated: bool
    beats_kf: bool
    objective_kind: str = DEFAULT_OBJECTIVE
    stages: dict[str, Any] | None = None  # the tuned output stages (JSON-safe), if any

    def to_dict(self) -> dict[str, Any]:
        data = dataclasses.asdict(self)
        data["thresholds"] = self.thresholds.tolist()
        data["gains"] = self.gains.tolist()
        return data


def _value(x: float | None) -> float:
    return 0.0 if x is None else x  # an absent mean (no such pair) is no error


def _dominated(points: list[tuple[float, float]]) -> list[bool]:
    out = []
    for i, (a, b) in enumerate(points):
        out.append(
            any(c <= a and d <= b and (c < a or d < b) for j, (c, d) in enumerate(points) if j != i)
        )
    return out


def _kf_bracket(results: list, kf: tuple[float, float]) -> tuple[float, float] | None:
    """Two neighbouring weights whose points straddle the KF: the lower weight's point beats
    the KF on unintended but not intended RMSE, the higher one's the other way round."""
    ordered = sorted(results, key=lambda r: r.intended_weight)
    for a, b in itertools.pairwise(ordered):
        if (
            _value(a.unintended_rmse) < kf[1]
            and _value(a.intended_rmse) >= kf[0]
            and _value(b.intended_rmse) < kf[0]
            and _value(b.unintended_rmse) >= kf[1]
        ):
            return a.intended_weight, b.intended_weight
    return None


@one_blas_thread
def frontier_points(
    scorer: TrialScorer,
    *,
    weights: tuple[float, ...] = DEFAULT_WEIGHTS,
    unintended_weight: float = 1.0,
    threshold_bounds: tuple[float, float] = THRESHOLD_BOUNDS,
    gain_bounds: tuple[float, float] = GAIN_BOUNDS,
    xatol: float = XATOL,
    refine: int = 0,
    progress: Progress | None = None,
    objective: str = DEFAULT_OBJECTIVE,
    stages: tuple[str, ...] = (),
) -> list[FrontierPoint]:
    """The frontier on a prepared :class:`TrialScorer`, one point per intended weight, sorted
    by weight.

    Args:
        refine: up to this many extra weights, each the geometric midpoint of two
            neighbouring weights whose points straddle the KF (one better on unintended only,
            the next better on intended only), until a point beats the KF on both. On real
            EMG the region that beats the KF can be narrower than the default spacing.
        objective, stages: those of :func:`~.optimize.optimize_parameters`.
    """
    objective = check_objective(objective)
    stages = check_stages(stages)
    weights = tuple(float(w) for w in weights)
    if not weights or any(not np.isfinite(w) or w < 0 for w in weights):
        raise ValueError(f"weights: expected finite intended weights >= 0, got {weights}")
    if refine < 0:
        raise ValueError(f"refine: expected >= 0, got {refine}")
    kf = scorer.scores(scorer.kf_output())
    kf_pair = (_value(kf.intended_rmse), _value(kf.unintended_rmse))
    total = len(weights) + refine
    results = []

    def run(w: float) -> None:
        i = len(results)

        def inner(fraction: float, message: str) -> None:
            if progress is not None:
                progress((i + fraction) / total, f"weight {w:g}: {message}")

        results.append(
            optimize_parameters(
                scorer,
                intended_weight=w,
                unintended_weight=unintended_weight,
                threshold_bounds=threshold_bounds,
                gain_bounds=gain_bounds,
                xatol=xatol,
                progress=inner,
                objective=objective,
                stages=stages,
            )
        )

    for w in weights:
        run(w)
    for _ in range(refine):
        bracket = _kf_bracket(results, kf_pair)
        if bracket is None:
            break
        low, high = bracket
        run(float(np.sqrt(low * high)) if low > 0 else (low + high) / 2)
    if progress is not None and len(results) < total:
        progress(1.0, "done")
    results.sort(key=lambda r: r.intended_weight)
    pairs = [(_value(r.intended_rmse), _value(r.unintended_rmse)) for r in results]
    dominated = _dominated(pairs)
    return [
        FrontierPoint(
            intended_weight=r.intended_weight,
            unintended_weight=r.unintended_weight,
            thresholds=r.thresholds,
            gains=r.gains,
            intended_rmse=r.intended_rmse,
            unintended_rmse=r.unintended_rmse,
            hold_s=r.hold_s,
            objective=r.objective,
            dominated=dom,
            beats_kf=pair[0] < kf_pair[0] and pair[1] < kf_pair[1],
            objective_kind=r.objective_kind,
            stages=r.stages,
        )
        for r, pair, dom in zip(results, pairs, dominated)
    ]


@one_blas_thread
def frontier(
    decoder: Decoder,
    session: Session,
    trials: np.ndarray | None = None,
    *,
    weights: tuple[float, ...] = DEFAULT_WEIGHTS,
    unintended_weight: float = 1.0,
    threshold_bounds: tuple[float, float] = THRESHOLD_BOUNDS,
    gain_bounds: tuple[float, float] = GAIN_BOUNDS,
    xatol: float = XATOL,
    window: float = HOLD_WINDOW,
    refine: int = 0,
    progress: Progress | None = None,
    objective: str = DEFAULT_OBJECTIVE,
    stages: tuple[str, ...] = (),
    compare_stages: tuple[str, ...] = (),
) -> dict[str, Any]:
    """The frontier of a trained decoder on ``trials`` of its raw session (None: the trials it
    did not train on); JSON-safe. ``refine``, ``objective``, ``stages``: see
    :func:`frontier_points`.

    Args:
        compare_stages: when given, a second curve beside the first (issue 25, "the stages
            where they pay"): the same weights (those the first curve ended with, refined
            ones included) tuned with these output stages, so that what the stages buy
            is read point by point at equal weight.

    Returns:
        ``{"kf": {...}, "mkf": {...}, "points": [point.to_dict(), ...], "timing_s": float}``
        with ``intended_rmse``, ``unintended_rmse`` and ``hold_s`` for KF and MKF; with
        ``compare_stages`` also ``"stages_points"`` (same shape, ``dominated`` within that
        curve) and ``"compare_stages"``.
    """
    started = time.perf_counter()
    compare_stages = check_stages(compare_stages)
    scorer = TrialScorer(decoder, session, trials, window=window)
    common = {"unintended_weight": unintended_weight, "threshold_bounds": threshold_bounds,
              "gain_bounds": gain_bounds, "xatol": xatol, "objective": objective}
    split = 0.5 if compare_stages else 1.0
    points = frontier_points(
        scorer, weights=weights, refine=refine, stages=stages,
        progress=_part(progress, 0.0, split), **common,
    )
    extra: dict[str, Any] = {}
    if compare_stages:
        staged = frontier_points(
            scorer, weights=tuple(p.intended_weight for p in points), stages=compare_stages,
            progress=_part(progress, split, 1.0, "with stages: "), **common,
        )
        extra = {"stages_points": [p.to_dict() for p in staged],
                 "compare_stages": list(compare_stages)}
    kf = scorer.scores(scorer.kf_output())
    mkf = scorer.scores(scorer.output(*default_parameters(decoder.cued_)))
    pick = ("intended_rmse", "unintended_rmse", "hold_s")
    return {
        "kf": {k: getattr(kf, k) for k in pick},
        "mkf": {k: getattr(mkf, k) for k in pick},
        "points": [p.to_dict() for p in points],
        "trials": scorer.trials.tolist(),
        "timing_s": time.perf_counter() - started,
        "objective_kind": check_objective(objective),
        "stages": list(check_stages(stages)),
        **extra,
    }


def _part(progress: Progress | None, low: float, high: float, prefix: str = ""
          ) -> Progress | None:
    """``progress`` for one of the curves: its fractions mapped into [low, high]."""
    if progress is None:
        return None
    return lambda fraction, message: progress(low + (high - low) * fraction, prefix + message)
