"""What the threshold and gain optimisation minimises and returns (docs/design.md,
"Optimisation"): the objective's kinds, the output stages it can tune (the registry's
tunable ones, :mod:`handtune.decoder.stages`), their checks and
:class:`OptimizationResult`.

Objective: w_i · intended RMSE + w_u · unintended RMSE on the scored trials, the pooled means
that evaluation reports. With :meth:`TrialScorer.coefficients` it is exactly a sum over DOFs
of each DOF's column term, w_i · (sum of d's intended RMSEs) / (all intended pairs) + w_u ·
(sum of d's unintended RMSEs) / (all unintended pairs): the source design's per-DOF term (w_i · mean
over d's intended trials + w_u · mean over its unintended ones) with each mean weighted by
its share of the pooled mean, so that minimising every DOF's term minimises the total. (In a
balanced session, every DOF intended equally often, the two differ only by a constant factor.)

``objective="per-dof"`` weighs each DOF's mean over its intended trials and its mean over its
unintended trials equally (the mean over DOFs of w_i · intended_d + w_u · unintended_d), the
source design's wording; ``"pooled"`` (the default) the pooled means as above. They differ
where DOFs are intended unequally often or never: a never-cued DOF with gain 0 (output 0, so
RMSE 0 on every trial) dilutes the pooled unintended mean but has no intended term per DOF.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from ..decoder import stages as registry
from .metrics import Scores

OBJECTIVES = ("pooled", "per-dof")
DEFAULT_OBJECTIVE = "pooled"

Progress = Callable[[float, str], None]



def stage_names() -> tuple[str, ...]:
    """The output stages the optimiser can tune (the registry's tunable ones)."""
    return registry.tunable_names()


def stages_json(arrays: Mapping[str, np.ndarray] | None) -> dict[str, Any] | None:
    """Tuned stages in their JSON form (``{name: [value per DOF]}``, null where a nullable
    stage is off), in registry order; None when none was tuned."""
    if not arrays:
        return None
    return {s.name: s.to_json(arrays[s.name]) for s in registry.stages() if s.name in arrays}


@dataclasses.dataclass(frozen=True, eq=False)
class OptimizationResult:
    """Optimised parameters and their scores (from a full decode) on the scored trials.

    ``thresholds`` and ``gains`` are (D, 2) [positive, negative]; ``objective`` is
    w_i · intended + w_u · unintended RMSE (an absent mean counts 0); ``timing_s`` the wall time.
    """

    thresholds: np.ndarray
    gains: np.ndarray
    objective: float
    intended_rmse: float | None
    unintended_rmse: float | None
    hold_s: float
    n_evaluations: int
    timing_s: float
    mode: str
    intended_weight: float
    unintended_weight: float
    objective_kind: str = DEFAULT_OBJECTIVE
    # The tuned stages' (D,) arrays by name (a stage not tuned is absent; None: none tuned).
    stage_arrays: dict[str, np.ndarray] | None = None
    constraint: dict[str, Any] | None = None  # optimize_constrained's report
    # Per cued direction: can the tuned output reach its cue (.reach.reach_report)?
    reach: list[dict[str, Any]] | None = None
    on_bounds: list[dict[str, Any]] | None = None  # parameters on a search bound

    @property
    def reachable(self) -> bool:
        """Every cued direction reaches its cue amplitude and the task's target."""
        return all(r["reachable"] for r in self.reach or ())

    @property
    def stages(self) -> dict[str, Any] | None:
        """The tuned stages, JSON-safe (:func:`stages_json`), or None when none was tuned."""
        return stages_json(self.stage_arrays)

    def to_dict(self) -> dict[str, Any]:
        return {
            "thresholds": self.thresholds.tolist(),
            "gains": self.gains.tolist(),
            "objective": self.objective,
            "intended_rmse": self.intended_rmse,
            "unintended_rmse": self.unintended_rmse,
            "hold_s": self.hold_s,
            "n_evaluations": self.n_evaluations,
            "timing_s": self.timing_s,
            "mode": self.mode,
            "intended_weight": self.intended_weight,
            "unintended_weight": self.unintended_weight,
            "objective_kind": self.objective_kind,
            "stages": self.stages,
            "constraint": self.constraint,
            "reach": self.reach,
            "reachable": self.reachable,
            "on_bounds": self.on_bounds,
        }


def objective_value(scores: Scores, intended_weight: float, unintended_weight: float,
                    objective: str = DEFAULT_OBJECTIVE) -> float:
    """The objective of some scores (an absent mean counts 0): pooled, w_i · intended +
    w_u · unintended RMSE; per-dof, the mean over DOFs of w_i · intended_d + w_u ·
    unintended_d."""
    if objective == "per-dof":
        terms = [intended_weight * (i or 0.0) + unintended_weight * (u or 0.0)
                 for i, u in zip(scores.per_dof_intended, scores.per_dof_unintended)]
        return float(np.mean(terms)) if terms else 0.0
    return float(intended_weight * (scores.intended_rmse or 0.0)
                 + unintended_weight * (scores.unintended_rmse or 0.0))


def check_objective(objective: str) -> str:
    """The objective's name (``per_dof`` is read as ``per-dof``); ValueError if unknown."""
    objective = "per-dof" if objective == "per_dof" else objective
    if objective not in OBJECTIVES:
        raise ValueError(f"objective: expected one of {OBJECTIVES}, got {objective!r}")
    return objective


def check_stages(stages: Any) -> tuple[str, ...]:
    """The stage names to tune, in registry order; ValueError for an unknown one."""
    names = tuple(stages or ())
    known = stage_names()
    unknown = [s for s in names if s not in known]
    if unknown:
        raise ValueError(f"stages: expected names from {known}, got {unknown}")
    return tuple(s for s in known if s in names)
