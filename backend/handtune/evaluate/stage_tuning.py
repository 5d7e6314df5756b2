"""Tuning one DOF's optional output stages after its gains (docs/design.md, "Output stages"):
:func:`_tune_stages`, which :func:`~.dof_search.optimize_parameters` calls for ``stages``.

Each stage is found by the same bounded Brent search (:mod:`.brent`) on the DOF's own term,
its thresholds and gains fixed: ``"competition"`` (c ∈ [0, 1], on the cached states: the
others' from the latest full decode) and ``"latch"`` (log10 C ∈ [0, 4]; the filter's Python
loop runs over the stream up to the last scored sample, ~3 ms on NinaPro), each starting from
off and kept off unless it lowers the term.
"""

from __future__ import annotations

import numpy as np

from ..decoder.stages import (
    active_dofs,
    competing_thresholds,
    latch_column,
    modify_varying,
)
from .brent import _search
from .scoring import TrialScorer

COMPETITION_BOUNDS = (0.0, 1.0)
LATCH_LOG_BOUNDS = (0.0, 4.0)  # log10 of the latching filter's C
LATCH_XATOL = 0.1  # in log10 C: C to ~25 % (the term is flat in C near its optimum)


class _CompetitionTerm:
    """One DOF's objective term as a function of its competition c: its state at the window
    samples fixed, its thresholds raised by c times the other active DOFs' largest |state|."""

    def __init__(self, scorer: TrialScorer, dof: int, x_windows: np.ndarray,
                 level_windows: np.ndarray, thresholds: np.ndarray, gains: np.ndarray,
                 coefficients: np.ndarray):
        self._x = x_windows[:, None]
        self._level = level_windows[:, None]
        self._thresholds, self._gains = thresholds[None, :], gains[None, :]
        self._cue = scorer.cue_windows[:, dof]
        self._trial, self._n = scorer.window_trial, len(scorer.trials)
        self._c, self._scorer = coefficients, scorer

    def __call__(self, c: float) -> float:
        t = competing_thresholds(self._thresholds, self._level, np.array([c]))
        err = modify_varying(self._x, t, self._gains)[:, 0] - self._cue
        sums = np.bincount(self._trial, err * err, self._n)
        return float(self._c @ self._scorer.column_rmse_from_sums(sums))


class _LatchTerm:
    """One DOF's objective term as a function of log10 of its latching filter's C, its
    modified output stream fixed (the filter runs up to the last scored sample)."""

    def __init__(self, scorer: TrialScorer, dof: int, y: np.ndarray, coefficients: np.ndarray):
        end = int(scorer.bounds[:, 1].max())
        self._y = y[:end]
        self._index = scorer.window_index
        self._cue = scorer.cue_windows[:, dof]
        self._trial, self._n = scorer.window_trial, len(scorer.trials)
        self._c, self._scorer = coefficients, scorer
        self._seen: dict[float, float] = {}  # log10 C -> term (the search's best is asked again)

    def _term(self, out: np.ndarray) -> float:
        err = out[self._index] - self._cue
        sums = np.bincount(self._trial, err * err, self._n)
        return float(self._c @ self._scorer.column_rmse_from_sums(sums))

    def off(self) -> float:
        return self._term(self._y)

    def __call__(self, log_c: float) -> float:
        log_c = float(log_c)
        if log_c not in self._seen:
            self._seen[log_c] = self._term(latch_column(self._y, 10.0 ** log_c))
        return self._seen[log_c]


def _tune_stages(
    scorer: TrialScorer, d: int, stages: tuple[str, ...], x_full: np.ndarray,
    reference: np.ndarray, thresholds: np.ndarray, gains: np.ndarray, coefficients: np.ndarray,
    xatol: float,
) -> tuple[float, float, int]:
    """(competition c, latch C or NaN, evaluations) of DOF d, its thresholds and gains
    fixed; ``x_full`` (T,) its state with those gains, ``reference`` (T, D) the others'."""
    others = active_dofs(gains)
    others[d] = False
    level = (np.abs(reference[:, others]).max(axis=1) if others.any()
             else np.zeros(len(reference)))
    index = scorer.window_index
    c, latch, evaluations = 0.0, np.nan, 0
    if "competition" in stages and others.any():
        term = _CompetitionTerm(scorer, d, x_full[index], level[index], thresholds[d],
                                gains[d], coefficients)
        c, n = _search(term, COMPETITION_BOUNDS, 0.0, xatol)
        evaluations += n
    if "latch" in stages:
        t = competing_thresholds(thresholds[d][None, :], level[:, None], np.array([c]))
        y = modify_varying(x_full[:, None], t, gains[d][None, :])[:, 0]
        latch_term = _LatchTerm(scorer, d, y, coefficients)
        log_c, n = _search(latch_term, LATCH_LOG_BOUNDS, LATCH_LOG_BOUNDS[1], LATCH_XATOL)
        evaluations += n + 1
        if latch_term(log_c) < latch_term.off():
            latch = 10.0 ** log_c
    return c, latch, evaluations
