"""Offline evaluation: trial split, metrics, fast per-DOF optimisation of thresholds and gains,
the evaluation protocols and the intended / unintended frontier (docs/design.md, "Split",
"Metrics", "Optimisation"). The multi-session study lives in :mod:`.study`."""

from .frontier import DEFAULT_WEIGHTS, FrontierPoint, frontier, frontier_points
from .metrics import (
    HOLD_WINDOW,
    Scores,
    hold_duration,
    intended_rmse,
    score_output,
    trial_rmse,
    unintended_rmse,
)
from .optimize import (
    GAIN_BOUNDS,
    THRESHOLD_BOUNDS,
    XATOL,
    OptimizationResult,
    optimize_decoder,
    optimize_parameters,
    recommended_mode,
)
from .protocol import (
    PROTOCOLS,
    TunedParameters,
    evaluate_decoder,
    evaluate_session,
    tune_parameters,
)
from .scoring import TrialScorer, default_test_trials
from .split import fit_on_split, split_trials

__all__ = [
    "DEFAULT_WEIGHTS",
    "GAIN_BOUNDS",
    "HOLD_WINDOW",
    "PROTOCOLS",
    "THRESHOLD_BOUNDS",
    "XATOL",
    "FrontierPoint",
    "OptimizationResult",
    "Scores",
    "TrialScorer",
    "TunedParameters",
    "default_test_trials",
    "evaluate_decoder",
    "evaluate_session",
    "fit_on_split",
    "frontier",
    "frontier_points",
    "hold_duration",
    "intended_rmse",
    "optimize_decoder",
    "optimize_parameters",
    "recommended_mode",
    "score_output",
    "split_trials",
    "trial_rmse",
    "tune_parameters",
    "unintended_rmse",
]
