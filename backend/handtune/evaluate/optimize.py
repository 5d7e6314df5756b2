"""Offline optimisation of per-DOF thresholds and gains (docs/design.md, "Optimisation";
George et al., sec. 2.9) without retraining.

Objective: w_i · intended RMSE + w_u · unintended RMSE on the scored trials, the pooled means
that evaluation reports. With :meth:`TrialScorer.coefficients` it is exactly a sum over DOFs
of each DOF's column term, w_i · (sum of d's intended RMSEs) / (all intended pairs) + w_u ·
(sum of d's unintended RMSEs) / (all unintended pairs): the source design's per-DOF term (w_i · mean
over d's intended trials + w_u · mean over its unintended ones) with each mean weighted by
its share of the pooled mean, so that minimising every DOF's term minimises the total. (In a
balanced session, every DOF intended equally often, the two differ only by a constant factor.)

DOF by DOF, each direction's threshold (t⁺, then t⁻), then its gain (g⁺, then g⁻) is found
by a bounded Brent search (``scipy.optimize.minimize_scalar(method="bounded")``) on that
DOF's term alone, each threshold fixed before the gains, as the paper did. ``joint=True``
instead scores every gain tried with its direction's best threshold (an inner Brent search):
it finds a lower offline objective (~14 % on simulated participants) but does so by going
bang-bang — thresholds at the upper bound, gains ~2, a dead zone then a slope of ~4 — which
the cued training movements (full-range holds) reward and proportional control pays for: in
the closed-loop hand-matching task at 50 % targets it raised the intended error of the
paper's sequence by ~40 % and halved its hold time. The paper's sequence gives thresholds
~0.15 and gains ~1.3, as the paper found (its Fig. 7); hence it is the default.

How the search avoids retraining and full decodes:

* thresholds never touch the filter: they are scored on the cached state of the current gains,
  recomputing only the samples on their own side of 0;
* a gain only moves its DOF's state bound. The filter couples DOFs (A and K are full), so a
  bound change moves, weakly, every state. During DOF d's gain search the other DOFs' states
  are held at their values in the latest full decode and DOF d's own state is re-run as a
  scalar clipped recursion (:class:`~.scoring.ColumnRecursion`: ~0.3 ms for 13k samples,
  against ~25 ms for a full decode). After each DOF a full decode refreshes the cache, so the
  next DOF sees the real effect of every gain found so far; the reported objective and
  metrics come from a full decode of the final parameters.

Each search also tries its bounds' endpoints and its starting value and keeps the best, so a
search never returns anything worse than where it started (Brent alone never evaluates the
endpoints, where a threshold optimum often lies). Directions no training trial cued keep
gain 0 (and threshold 0.2) and are not searched.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from scipy.optimize import minimize_scalar

from ..decoder import Decoder, default_parameters, modify, state_bounds
from ..decoder.threads import one_blas_thread
from ..session import Session
from .metrics import HOLD_WINDOW
from .scoring import ColumnRecursion, TrialScorer

THRESHOLD_BOUNDS = (0.0, 0.5)
GAIN_BOUNDS = (0.5, 3.0)
XATOL = 1e-3
MODES = ("per_dof", "uniform")

Progress = Callable[[float, str], None]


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
        }


def _check_bounds(name: str, bounds: tuple[float, float], low: float, high: float) -> None:
    lo, hi = bounds
    if not (np.isfinite(lo) and np.isfinite(hi) and low <= lo < hi <= high):
        raise ValueError(f"{name}: expected low < high within [{low}, {high}], got {bounds}")


class _Counter:
    def __init__(self, func: Callable[[float], float]):
        self.func, self.calls = func, 0

    def __call__(self, value: float) -> float:
        self.calls += 1
        return self.func(float(value))


def _search(
    func: Callable[[float], float], bounds: tuple[float, float], start: float, xatol: float
) -> tuple[float, int]:
    """Bounded Brent search, then the endpoints and the start; the best value and the number
    of evaluations."""
    f = _Counter(func)
    result = minimize_scalar(f, bounds=bounds, method="bounded", options={"xatol": xatol})
    best_x, best_f = float(result.x), float(result.fun)
    extra = [bounds[0], bounds[1]] + ([start] if bounds[0] <= start <= bounds[1] else [])
    for x in extra:
        value = f(x)
        if value < best_f:
            best_x, best_f = float(x), value
    return best_x, f.calls


def _modify_column(x: np.ndarray, thresholds: np.ndarray, gains: np.ndarray) -> np.ndarray:
    return modify(x[:, None], thresholds[None, :], gains[None, :])[:, 0]


class _DirectionTerm:
    """One DOF's objective term as a function of one direction's threshold, the state and
    the other parameters fixed. Only the window samples on that direction's side of 0 change
    with it, so only they are recomputed; the other side's squared errors are summed once."""

    def __init__(
        self,
        scorer: TrialScorer,
        dof: int,
        direction: int,
        x_windows: np.ndarray,
        thresholds: np.ndarray,
        gains: np.ndarray,
        coefficients: np.ndarray,
    ):
        cue = scorer.cue_windows[:, dof]
        side = x_windows >= 0.0 if direction == 0 else x_windows < 0.0
        n_trials = len(scorer.trials)
        other = _modify_column(x_windows[~side], thresholds, gains) - cue[~side]
        self._base = np.bincount(scorer.window_trial[~side], other * other, n_trials)
        self._x, self._cue = x_windows[side], cue[side]
        self._trial = scorer.window_trial[side]
        self._n_trials = n_trials
        self._direction = direction
        self._thresholds, self._gains = thresholds.copy(), gains
        self._c = coefficients
        self._scorer = scorer

    def __call__(self, t: float) -> float:
        thresholds = self._thresholds.copy()
        thresholds[self._direction] = t
        err = _modify_column(self._x, thresholds, self._gains) - self._cue
        sums = self._base + np.bincount(self._trial, err * err, self._n_trials)
        return float(self._c @ self._scorer.column_rmse_from_sums(sums))


class _GainTerm:
    """One DOF's objective term as a function of one direction's gain: the DOF's state is
    re-run with that gain's bound (:class:`~.scoring.ColumnRecursion`). With
    ``threshold_bounds`` (joint mode) each gain is scored with its best threshold, found by
    an inner Brent search; without, at the current threshold."""

    def __init__(
        self,
        scorer: TrialScorer,
        dof: int,
        direction: int,
        recursion: ColumnRecursion,
        thresholds: np.ndarray,
        gains: np.ndarray,
        coefficients: np.ndarray,
        threshold_bounds: tuple[float, float] | None,
        xatol: float,
    ):
        self._scorer, self._dof, self._direction = scorer, dof, direction
        self._recursion = recursion
        self._thresholds, self._gains = thresholds.copy(), gains.copy()
        self._c = coefficients
        self._threshold_bounds, self._xatol = threshold_bounds, xatol
        self._best: dict[float, float] = {}  # gain -> its threshold
        self.inner_evaluations = 0

    def threshold_for(self, gain: float) -> float:
        """The threshold that went with ``gain`` (the current one outside joint mode)."""
        return self._best.get(gain, float(self._thresholds[self._direction]))

    def __call__(self, g: float) -> float:
        gains = self._gains.copy()
        gains[self._direction] = g
        lower, upper = state_bounds(gains[None, :])
        x = self._recursion.run(lower[0], upper[0])[self._scorer.window_index]
        term = _DirectionTerm(
            self._scorer, self._dof, self._direction, x, self._thresholds, gains, self._c
        )
        if self._threshold_bounds is None:
            return term(float(self._thresholds[self._direction]))
        self._best[g], n = _search(
            term, self._threshold_bounds, float(self._thresholds[self._direction]), self._xatol
        )
        self.inner_evaluations += n
        return term(self._best[g])


@one_blas_thread
def optimize_parameters(
    scorer: TrialScorer,
    *,
    mode: str = "per_dof",
    intended_weight: float = 1.0,
    unintended_weight: float = 1.0,
    threshold_bounds: tuple[float, float] = THRESHOLD_BOUNDS,
    gain_bounds: tuple[float, float] = GAIN_BOUNDS,
    xatol: float = XATOL,
    joint: bool = False,
    progress: Progress | None = None,
) -> OptimizationResult:
    """Optimise thresholds and gains on a :class:`TrialScorer`'s cached output.

    Args:
        scorer: the trained decoder's cached decoding and its scored trials.
        mode: ``"per_dof"`` (t⁺, t⁻, g⁺, g⁻ of each DOF in turn) or ``"uniform"`` (one
            threshold for every DOF and direction; gains stay at their defaults).
        intended_weight, unintended_weight: w_i, w_u of the objective (>= 0).
        threshold_bounds, gain_bounds: search intervals.
        xatol: absolute tolerance of each Brent search.
        joint: in each gain search, re-optimise that direction's threshold for every gain
            tried (a profile search: the gain found is the best over (threshold, gain)
            pairs, not for the threshold fixed first). False (default): the paper's sequence.
        progress: called as ``progress(fraction, message)`` after each search.

    Returns:
        The parameters, starting from the MKF defaults of ``scorer.decoder.cued_``.
    """
    if mode not in MODES:
        raise ValueError(f"mode: expected one of {MODES}, got {mode!r}")
    if (
        intended_weight < 0
        or unintended_weight < 0
        or not np.isfinite(intended_weight + unintended_weight)
    ):
        raise ValueError("weights: expected finite values >= 0")
    _check_bounds("threshold_bounds", threshold_bounds, 0.0, 0.999)
    _check_bounds("gain_bounds", gain_bounds, 1e-6, 1e6)
    if not xatol > 0:
        raise ValueError(f"xatol: expected > 0, got {xatol}")
    started = time.perf_counter()
    cued = np.asarray(scorer.decoder.cued_, dtype=bool)
    thresholds, gains = default_parameters(cued)
    coef = scorer.coefficients(intended_weight, unintended_weight)
    index = scorer.window_index
    report = progress or (lambda fraction, message: None)
    evaluations = 0

    if mode == "uniform":
        windows = scorer.state(gains)[index]

        def uniform(t: float) -> float:
            return float(
                np.sum(coef * scorer.rmse(modify(windows, np.full_like(thresholds, t), gains)))
            )

        value, evaluations = _search(uniform, threshold_bounds, thresholds[0, 0], xatol)
        thresholds[:] = value
        report(1.0, f"uniform threshold {value:.3f}")
    else:
        names = scorer.aligned.dof_names
        n_searches = max(int(cued.sum()) * 2, 1)
        done = 0
        reference = scorer.state(gains)
        for d in np.flatnonzero(cued.any(axis=1)):
            c = coef[:, d]
            x_windows = reference[index, d]
            for j in np.flatnonzero(cued[d]):
                term = _DirectionTerm(scorer, d, j, x_windows, thresholds[d], gains[d], c)
                thresholds[d, j], n = _search(term, threshold_bounds, thresholds[d, j], xatol)
                evaluations += n
                done += 1
                report(done / n_searches, f"{names[d]} threshold {'+-'[j]} {thresholds[d, j]:.3f}")
            recursion = scorer.column_recursion(d, reference)
            for j in np.flatnonzero(cued[d]):
                gain_term = _GainTerm(
                    scorer,
                    d,
                    j,
                    recursion,
                    thresholds[d],
                    gains[d],
                    c,
                    threshold_bounds if joint else None,
                    xatol,
                )
                gains[d, j], n = _search(gain_term, gain_bounds, gains[d, j], xatol)
                thresholds[d, j] = gain_term.threshold_for(gains[d, j])
                evaluations += n + gain_term.inner_evaluations
                done += 1
                report(done / n_searches, f"{names[d]} gain {'+-'[j]} {gains[d, j]:.3f}")
            reference = scorer.state(gains)  # the real effect of this DOF's gains on all

    scores = scorer.scores(scorer.output(thresholds, gains))
    objective = intended_weight * (scores.intended_rmse or 0.0) + unintended_weight * (
        scores.unintended_rmse or 0.0
    )
    return OptimizationResult(
        thresholds=thresholds,
        gains=gains,
        objective=float(objective),
        intended_rmse=scores.intended_rmse,
        unintended_rmse=scores.unintended_rmse,
        hold_s=scores.hold_s,
        n_evaluations=int(evaluations),
        timing_s=time.perf_counter() - started,
        mode=mode,
        intended_weight=float(intended_weight),
        unintended_weight=float(unintended_weight),
    )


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
) -> OptimizationResult:
    """Optimise a trained decoder's thresholds and gains on ``trials`` of its raw session
    (None: the trials it did not train on). The decoder is not changed; apply the result with
    ``decoder.set_parameters(result.thresholds, result.gains)``. ``timing_s`` includes
    preparing the cache."""
    started = time.perf_counter()
    scorer = TrialScorer(decoder, session, trials, window=window)
    result = optimize_parameters(
        scorer,
        mode=mode,
        intended_weight=intended_weight,
        unintended_weight=unintended_weight,
        threshold_bounds=threshold_bounds,
        gain_bounds=gain_bounds,
        xatol=xatol,
        joint=joint,
        progress=progress,
    )
    return dataclasses.replace(result, timing_s=time.perf_counter() - started)
