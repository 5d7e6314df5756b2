"""DOF competition (dynamic thresholds; docs/design.md, "Output stages"): a DOF's thresholds
rise with the other DOFs' activity, t'_d = t_d + c_d · max_{j≠d} |x_j| (x the filter state,
j over the *active* DOFs, those with a non-zero gain), capped at
:data:`COMPETING_THRESHOLD_MAX` and never below t_d; c_d = 0 is off. Acts sample by sample,
before ``modify``. The optimiser searches c ∈ [0, 1] on the cached states; for reach it is
halved, and switched off below 0.02.
"""

from __future__ import annotations

import numpy as np

from ..modify import modify
from .batch import active_dofs, modify_varying
from .context import DofContext
from .registry import Stage, Tuning, register

COMPETING_THRESHOLD_MAX = 0.95  # a competing threshold never goes beyond this (t < 1 needed)
COMPETITION_MAX = 2.0
COMPETITION_BOUNDS = (0.0, 1.0)  # the optimiser's search interval
COMPETITION_FLOOR = 0.02  # halved below this for reach, it is switched off


def competition_level(x: np.ndarray, active: np.ndarray) -> np.ndarray:
    """max_{j≠d, j active} |x_j| for every d; ``x`` (T, D) or (D,), result of x's shape (0
    where no other DOF is active)."""
    x = np.asarray(x, dtype=np.float64)
    size = np.where(np.asarray(active, dtype=bool), np.abs(x), 0.0)
    if size.shape[-1] < 2:
        return np.zeros_like(size)
    if size.ndim == 1:  # one tick (the live loop): the same elements picked, without a sort
        top = int(np.argmax(size))
        out = np.full_like(size, size[top])
        out[top] = np.max(np.delete(size, top))
        return out
    order = np.argsort(size, axis=-1)
    top = np.take_along_axis(size, order[..., -1:], axis=-1)
    second = np.take_along_axis(size, order[..., -2:-1], axis=-1)
    is_top = np.arange(size.shape[-1]) == order[..., -1:]
    return np.where(is_top, second, top)


def competing_thresholds(
    thresholds: np.ndarray, level: np.ndarray, competition: np.ndarray
) -> np.ndarray:
    """t' = t + c · level per DOF and direction, capped at :data:`COMPETING_THRESHOLD_MAX`
    (never below t). ``thresholds`` (D, 2), ``level`` (..., D), ``competition`` (D,);
    returns (..., D, 2). Where c = 0, t' = t exactly."""
    thresholds = np.asarray(thresholds, dtype=np.float64)
    competition = np.asarray(competition, dtype=np.float64)
    rise = (competition * np.asarray(level, dtype=np.float64))[..., None]
    raised = np.maximum(thresholds, np.minimum(thresholds + rise,
                                               COMPETING_THRESHOLD_MAX))
    return np.where(competition[:, None] > 0.0, raised, thresholds)


def thresholds_stage(x: np.ndarray, thresholds: np.ndarray, gains: np.ndarray,
                     competition: np.ndarray) -> np.ndarray:
    """The batch and per-tick form: the competing thresholds of state ``x`` (..., D)."""
    return competing_thresholds(thresholds, competition_level(x, active_dofs(gains)),
                                competition)


def modify_competing(
    x: np.ndarray, thresholds: np.ndarray, gains: np.ndarray, competition: np.ndarray | None
) -> np.ndarray:
    """The modified output with DOF competition (None or all 0: plain ``modify``)."""
    if competition is None or not np.any(np.asarray(competition) > 0.0):
        return modify(x, thresholds, gains)
    return modify_varying(x, thresholds_stage(x, thresholds, gains, competition), gains)


class _Term:
    """One DOF's objective term as a function of its competition c: its state at the window
    samples fixed, its thresholds raised by c times the other active DOFs' largest |state|."""

    def __init__(self, context: DofContext, level: np.ndarray):
        scorer, d = context.scorer, context.d
        index = scorer.window_index
        self._x = context.x[index][:, None]
        self._level = level[index][:, None]
        self._thresholds = context.thresholds[d][None, :]
        self._gains = context.gains[d][None, :]
        self._cue = scorer.cue_windows[:, d]
        self._trial, self._n = scorer.window_trial, len(scorer.trials)
        self._c, self._scorer = context.coefficients, scorer

    def __call__(self, c: float) -> float:
        t = competing_thresholds(self._thresholds, self._level, np.array([c]))
        err = modify_varying(self._x, t, self._gains)[:, 0] - self._cue
        sums = np.bincount(self._trial, err * err, self._n)
        return float(self._c @ self._scorer.column_rmse_from_sums(sums))


def _term(context: DofContext) -> _Term | None:
    """None when no other DOF is active (nothing to compete with)."""
    others = active_dofs(context.gains)
    others[context.d] = False
    if not others.any():
        return None
    return _Term(context, np.abs(context.reference[:, others]).max(axis=1))


def _back_off(c: float) -> float:
    half = 0.5 * float(c)
    return half if half >= COMPETITION_FLOOR else 0.0


STAGE = register(Stage(
    name="competition", label="DOF competition", where="thresholds",
    description=f"DOF competition c in [0, {COMPETITION_MAX}]",
    default=0.0, minimum=0.0, maximum=COMPETITION_MAX, heading="compete",
    batch=thresholds_stage,
    tuning=Tuning(bounds=COMPETITION_BOUNDS, start=0.0, term=_term, back_off=_back_off),
))
