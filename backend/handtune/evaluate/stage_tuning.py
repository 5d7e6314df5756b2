"""Tuning one DOF's optional output stages after its gains (docs/design.md, "Output stages"):
:func:`_tune_stages`, which :func:`~.dof_search.optimize_parameters` calls for ``stages``.

Each tunable stage of the registry (:mod:`handtune.decoder.stages`) says how: a bounded
Brent search (:mod:`.brent`) of its own term of the DOF's objective, its thresholds and gains
fixed, over its search interval. Stages are tuned in chain order, each on the output of those
tuned before it, each starting from off and kept off unless it lowers the term.

A stage that couples the DOFs (its ``Tuning.sweeps`` > 0) is tuned by :func:`_tune_coupled`
after every DOF's turn instead, on the whole objective, DOF by DOF, ``sweeps`` times over.
"""

from __future__ import annotations

import numpy as np

from ..decoder import stages as registry
from .brent import _search
from .scoring import TrialScorer


def _tune_stages(
    scorer: TrialScorer, d: int, stages: tuple[str, ...], x_full: np.ndarray,
    reference: np.ndarray, thresholds: np.ndarray, gains: np.ndarray, coefficients: np.ndarray,
    xatol: float,
) -> tuple[dict[str, float], int]:
    """({stage: value}, evaluations) of DOF d, its thresholds and gains fixed; ``x_full``
    (T,) its state with those gains, ``reference`` (T, D) the others'. A stage with nothing
    to tune (its term None) stays off."""
    context = registry.DofContext(scorer, d, x_full, reference, thresholds, gains, coefficients)
    evaluations = 0
    for stage in registry.tunable():
        tuning = stage.tuning
        assert tuning is not None
        if stage.name not in stages or tuning.sweeps > 0:
            continue
        value = stage.fill
        term = tuning.term(context)
        if term is not None:
            v, n = _search(term, tuning.bounds, tuning.start,
                           xatol if tuning.xatol is None else tuning.xatol)
            evaluations += n
            off = getattr(term, "off", None)
            if off is None:
                value = tuning.value(v)
            else:  # kept off unless the value found beats off
                evaluations += 1
                if term(v) < off():
                    value = tuning.value(v)
        context.values[stage.name] = value
    return dict(context.values), evaluations


def per_dof_stages(stages: tuple[str, ...]) -> tuple[str, ...]:
    """Those of ``stages`` tuned in each DOF's turn (not coupling the DOFs)."""
    return tuple(s for s in stages if not registry.get(s).tuning.sweeps)  # type: ignore[union-attr]


def _tune_coupled(
    scorer: TrialScorer, dofs: np.ndarray, stages: tuple[str, ...],
    arrays: dict[str, np.ndarray], thresholds: np.ndarray, gains: np.ndarray,
    objective: np.ndarray, xatol: float,
) -> int:
    """Tune the coupling stages of ``stages`` into ``arrays`` (name -> (D,), changed in
    place) for the DOFs ``dofs``, the thresholds, gains and other stages fixed; ``objective``
    the (N, D) coefficients. Returns the evaluations."""
    evaluations = 0
    reference = scorer.state(gains)
    for stage in registry.tunable():
        tuning = stage.tuning
        assert tuning is not None
        if stage.name not in stages or tuning.sweeps <= 0:
            continue
        for _ in range(tuning.sweeps):
            for d in dofs:
                context = registry.DofContext(scorer, int(d), reference[:, d], reference,
                                              thresholds, gains, objective[:, d],
                                              objective=objective, stage_arrays=arrays)
                term = tuning.term(context)
                if term is None:
                    continue
                v, n = _search(term, tuning.bounds, tuning.start,
                               xatol if tuning.xatol is None else tuning.xatol)
                evaluations += n + 1
                if term(v) < term.off():  # type: ignore[attr-defined]
                    arrays[stage.name][d] = tuning.value(v)
    return evaluations
