"""Offline optimisation of per-DOF thresholds and gains (docs/design.md, "Optimisation";
George et al., sec. 2.9) without retraining: :func:`optimize_decoder`, and every name of the
optimiser in one place. The parts, one concept a module:

* :mod:`.objective`: what is minimised (pooled or per-DOF means of w_i · intended + w_u ·
  unintended RMSE) and returned (:class:`OptimizationResult`);
* :mod:`.brent`: the bounded Brent search (plus endpoints and start) every parameter is found by;
* :mod:`.dof_search`: :func:`optimize_parameters`, the per-DOF (the paper's sequence, or
  ``joint``) and uniform searches of thresholds and gains on a scorer's cached decode;
* :mod:`.stage_tuning`: the optional output stages of each DOF (the registry's tunable ones);
* :mod:`.constrained`: :func:`optimize_constrained`, the largest unintended cut whose intended
  RMSE stays within (1 + X) × the KF's, by a search over the intended weight.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

import numpy as np

from ..decoder import Decoder
from ..decoder.step import provided_inputs
from ..decoder.threads import one_blas_thread
from ..session import Session
from .brent import (
    _Counter,  # noqa: F401
    _search,  # noqa: F401
)
from .constrained import (
    CONSTRAINT_BISECTIONS,
    CONSTRAINT_WEIGHTS,
    CRITERIA,
    DEFAULT_CRITERION,
    FALLBACKS,
    _intended,  # noqa: F401
    _unintended,  # noqa: F401
    optimize_constrained,
)
from .dof_search import (
    GAIN_BOUNDS,
    GATE_MODE_LATCH,
    MODES,
    THRESHOLD_BOUNDS,
    XATOL,
    _check_bounds,  # noqa: F401
    _DirectionTerm,  # noqa: F401
    _GainTerm,  # noqa: F401
    _modify_column,  # noqa: F401
    optimize_parameters,
)
from .metrics import HOLD_WINDOW
from .objective import (
    DEFAULT_OBJECTIVE,
    OBJECTIVES,
    OptimizationResult,
    Progress,
    check_objective,
    check_stages,
    objective_value,
    stage_names,
)
from .scoring import TrialScorer
from .stage_tuning import _tune_stages  # noqa: F401

# Also importable from here, their former address: the underscored helpers imported above.
__all__ = [
    "CONSTRAINT_BISECTIONS",
    "CONSTRAINT_WEIGHTS",
    "CRITERIA",
    "DEFAULT_CRITERION",
    "DEFAULT_OBJECTIVE",
    "FALLBACKS",
    "GAIN_BOUNDS",
    "GATE_MODE_LATCH",
    "MODES",
    "OBJECTIVES",
    "THRESHOLD_BOUNDS",
    "XATOL",
    "OptimizationResult",
    "Progress",
    "check_objective",
    "check_stages",
    "objective_value",
    "optimize_constrained",
    "optimize_decoder",
    "optimize_parameters",
    "recommended_mode",
    "stage_names",
]


def recommended_mode(decoder: Decoder) -> str:
    """The optimiser's mode when none is asked for: ``"gate"`` (no dead zone, the movement
    gate and a latch) for a decoder with its movement classifier, else the paper's
    ``"per_dof"``. Measured online on fresh simulated participants (docs/simulator.md, "The
    gate mode"): the per-DOF thresholds and gains cost +49 % intended error in the task, the
    gate mode about none, with a larger unintended cut and longer holds."""
    return "gate" if "activity" in provided_inputs(decoder) else "per_dof"


@one_blas_thread
def optimize_decoder(
    decoder: Decoder,
    session: Session,
    trials: np.ndarray | None = None,
    *,
    mode: str = "per_dof",
    intended_weight: float = 1.0,
    unintended_weight: float = 1.0,
    threshold_bounds: tuple[float, float] = THRESHOLD_BOUNDS,
    gain_bounds: tuple[float, float] = GAIN_BOUNDS,
    xatol: float = XATOL,
    window: float = HOLD_WINDOW,
    joint: bool = False,
    progress: Progress | None = None,
    objective: str = DEFAULT_OBJECTIVE,
    stages: tuple[str, ...] = (),
    max_intended_increase: float | None = None,
    criterion: str = DEFAULT_CRITERION,
) -> OptimizationResult:
    """Optimise a trained decoder's thresholds and gains on ``trials`` of its raw session
    (None: the trials it did not train on). The decoder is not changed; apply the result with
    ``decoder.set_parameters(result.thresholds, result.gains)``. ``timing_s`` includes
    preparing the cache. With ``max_intended_increase`` X the intended weight is searched
    (:func:`optimize_constrained`; ``intended_weight`` is where the search starts,
    ``criterion`` what the limit is held to: :data:`~.constrained.CRITERIA`)."""
    started = time.perf_counter()
    scorer = TrialScorer(decoder, session, trials, window=window)
    options: dict[str, Any] = {
        "mode": mode,
        "unintended_weight": unintended_weight,
        "threshold_bounds": threshold_bounds,
        "gain_bounds": gain_bounds,
        "xatol": xatol,
        "joint": joint,
        "progress": progress,
        "objective": objective,
        "stages": stages,
    }
    if max_intended_increase is not None:
        result = optimize_constrained(scorer, max_intended_increase,
                                      intended_weight=intended_weight, criterion=criterion,
                                      **options)
    else:
        result = optimize_parameters(scorer, intended_weight=intended_weight, **options)
    return dataclasses.replace(result, timing_s=time.perf_counter() - started)
