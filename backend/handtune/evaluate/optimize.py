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

``objective="per-dof"`` weighs each DOF's mean over its intended trials and its mean over its
unintended trials equally (the mean over DOFs of w_i · intended_d + w_u · unintended_d), the
source design's wording; ``"pooled"`` (the default) the pooled means as above. They differ
where DOFs are intended unequally often or never: a never-cued DOF with gain 0 (output 0, so
RMSE 0 on every trial) dilutes the pooled unintended mean but has no intended term per DOF.

``stages`` tunes the optional output stages of each DOF after its gains, by the same bounded
Brent search on the DOF's own term (docs/design.md, "Output stages"): ``"competition"``
(c ∈ [0, 1], on the cached states: the others' from the latest full decode) and ``"latch"``
(log10 C ∈ [0, 4]; the filter's Python loop runs over the stream up to the last scored
sample, ~3 ms on NinaPro), each starting from off and kept off unless it lowers the term.

:func:`optimize_constrained` finds the largest unintended cut whose intended RMSE stays within
(1 + X) × the KF's on the scored (tuning) trials by a search over the intended weight.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from scipy.optimize import minimize_scalar

from ..decoder import Decoder, default_parameters, modify, state_bounds
from ..decoder.stages import (
    active_dofs,
    competing_thresholds,
    latch_column,
    latch_list,
    modify_varying,
)
from ..decoder.threads import one_blas_thread
from ..session import Session
from .metrics import HOLD_WINDOW, Scores
from .scoring import ColumnRecursion, TrialScorer

THRESHOLD_BOUNDS = (0.0, 0.5)
GAIN_BOUNDS = (0.5, 3.0)
XATOL = 1e-3
MODES = ("per_dof", "uniform")
OBJECTIVES = ("pooled", "per-dof")
DEFAULT_OBJECTIVE = "pooled"
STAGES = ("latch", "competition")  # the output stages the optimiser can tune
COMPETITION_BOUNDS = (0.0, 1.0)
LATCH_LOG_BOUNDS = (0.0, 4.0)  # log10 of the latching filter's C
LATCH_XATOL = 0.1  # in log10 C: C to ~25 % (the term is flat in C near its optimum)
CONSTRAINT_WEIGHTS = (1.0 / 16.0, 16.0)  # the intended weights the constrained search spans
CONSTRAINT_BISECTIONS = 4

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
    objective_kind: str = DEFAULT_OBJECTIVE
    latch: np.ndarray | None = None  # (D,) C, NaN where off; None: not tuned
    competition: np.ndarray | None = None  # (D,); None: not tuned
    constraint: dict[str, Any] | None = None  # optimize_constrained's report

    @property
    def stages(self) -> dict[str, Any] | None:
        """The tuned stages, JSON-safe (``{"latch": [C or None], "competition": [c]}``), or
        None when none was tuned."""
        if self.latch is None and self.competition is None:
            return None
        out: dict[str, Any] = {}
        if self.latch is not None:
            out["latch"] = latch_list(self.latch)
        if self.competition is not None:
            out["competition"] = [float(c) for c in self.competition]
        return out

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
    """The stage names to tune, in :data:`STAGES` order; ValueError for an unknown one."""
    names = tuple(stages or ())
    unknown = [s for s in names if s not in STAGES]
    if unknown:
        raise ValueError(f"stages: expected names from {STAGES}, got {unknown}")
    return tuple(s for s in STAGES if s in names)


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
    extra = [bounds[0], bounds[1]] + ([start] if bounds[0] < start < bounds[1] else [])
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
    objective: str = DEFAULT_OBJECTIVE,
    stages: tuple[str, ...] = (),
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
        objective: ``"pooled"`` or ``"per-dof"`` (module docstring).
        stages: output stages to tune per DOF after its gains (names from :data:`STAGES`;
            per_dof mode only).

    Returns:
        The parameters, starting from the MKF defaults of ``scorer.decoder.cued_``.
    """
    if mode not in MODES:
        raise ValueError(f"mode: expected one of {MODES}, got {mode!r}")
    objective = check_objective(objective)
    stages = check_stages(stages)
    if stages and mode != "per_dof":
        raise ValueError("stages: tuned per DOF; use mode 'per_dof'")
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
    n_dofs = len(cued)
    latch = np.full(n_dofs, np.nan) if "latch" in stages else None
    competition = np.zeros(n_dofs) if "competition" in stages else None
    coef = scorer.coefficients(intended_weight, unintended_weight, objective)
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
        n_searches = max(int(cued.sum()) * 2 + len(stages) * int(cued.any(axis=1).sum()), 1)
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
            if stages:
                lower, upper = state_bounds(gains[d][None, :])
                c_d, latch_d, n = _tune_stages(
                    scorer, d, stages, recursion.run(lower[0], upper[0]), reference, thresholds,
                    gains, c, xatol)
                evaluations += n
                if competition is not None:
                    competition[d] = c_d
                if latch is not None:
                    latch[d] = latch_d
                done += len(stages)
                report(done / n_searches, f"{names[d]} stages: competition {c_d:.3f}, latch "
                                          f"{'off' if np.isnan(latch_d) else f'{latch_d:.3g}'}")
            reference = scorer.state(gains)  # the real effect of this DOF's gains on all

    scores = scorer.scores(scorer.output(thresholds, gains, latch=latch,
                                         competition=competition))
    return OptimizationResult(
        thresholds=thresholds,
        gains=gains,
        objective=objective_value(scores, intended_weight, unintended_weight, objective),
        intended_rmse=scores.intended_rmse,
        unintended_rmse=scores.unintended_rmse,
        hold_s=scores.hold_s,
        n_evaluations=int(evaluations),
        timing_s=time.perf_counter() - started,
        mode=mode,
        intended_weight=float(intended_weight),
        unintended_weight=float(unintended_weight),
        objective_kind=objective,
        latch=latch,
        competition=competition,
    )


@one_blas_thread
def optimize_constrained(
    scorer: TrialScorer,
    max_intended_increase: float,
    *,
    intended_weight: float = 1.0,
    progress: Progress | None = None,
    **options: Any,
) -> OptimizationResult:
    """The largest unintended cut whose intended RMSE stays within (1 + X) × the KF's on the
    scorer's trials (the tuning trials), X = ``max_intended_increase``, by a search over the
    intended weight along the frontier (``options``: those of :func:`optimize_parameters`).

    From ``intended_weight`` the weight is halved while the constraint holds (less weight on
    intended movement cuts more unintended movement) or doubled until it holds, within
    :data:`CONSTRAINT_WEIGHTS`; the step where it starts to hold is then bisected
    (geometrically, :data:`CONSTRAINT_BISECTIONS` times). Of every optimisation run, the one
    with the lowest unintended RMSE among those meeting the constraint is returned (the
    frontier need not be monotonic); when none meets it, the one with the lowest intended
    RMSE. Its ``constraint`` is ``{"max_intended_increase", "met", "kf_intended_rmse",
    "intended_change", "weights_tried"}``.
    """
    x = float(max_intended_increase)
    if not (np.isfinite(x) and x >= 0):
        raise ValueError(f"max_intended_increase: expected a finite value >= 0, got {x}")
    if not (np.isfinite(intended_weight) and intended_weight > 0):
        raise ValueError(f"intended_weight: expected a value > 0, got {intended_weight}")
    started = time.perf_counter()
    kf = scorer.scores(scorer.kf_output()).intended_rmse
    if kf is None:
        raise ValueError("max_intended_increase: the scored trials have no intended movement")
    limit = (1.0 + x) * kf
    low_w, high_w = CONSTRAINT_WEIGHTS
    tried: dict[float, OptimizationResult] = {}
    expected = 3 + CONSTRAINT_BISECTIONS

    def run(w: float) -> bool:
        i = len(tried)

        def inner(fraction: float, message: str) -> None:
            if progress is not None:
                progress(min((i + fraction) / expected, 0.99), f"weight {w:.3g}: {message}")

        tried[w] = optimize_parameters(scorer, intended_weight=w, progress=inner, **options)
        return _intended(tried[w]) <= limit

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
    met = [r for r in tried.values() if _intended(r) <= limit]
    if met:
        best = min(met, key=lambda r: (_unintended(r), _intended(r)))
    else:
        best = min(tried.values(), key=lambda r: (_intended(r), _unintended(r)))
    if progress is not None:
        progress(1.0, f"weight {best.intended_weight:.3g} chosen")
    constraint = {
        "max_intended_increase": x,
        "met": bool(met),
        "kf_intended_rmse": float(kf),
        "intended_change": (_intended(best) / kf - 1.0) if kf > 0 else 0.0,
        "weights_tried": sorted(tried),
    }
    return dataclasses.replace(
        best, constraint=constraint, timing_s=time.perf_counter() - started,
        n_evaluations=sum(r.n_evaluations for r in tried.values()))


def _intended(result: OptimizationResult) -> float:
    return 0.0 if result.intended_rmse is None else result.intended_rmse


def _unintended(result: OptimizationResult) -> float:
    return 0.0 if result.unintended_rmse is None else result.unintended_rmse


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
) -> OptimizationResult:
    """Optimise a trained decoder's thresholds and gains on ``trials`` of its raw session
    (None: the trials it did not train on). The decoder is not changed; apply the result with
    ``decoder.set_parameters(result.thresholds, result.gains)``. ``timing_s`` includes
    preparing the cache. With ``max_intended_increase`` X the intended weight is searched
    (:func:`optimize_constrained`; ``intended_weight`` is where the search starts)."""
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
                                      intended_weight=intended_weight, **options)
    else:
        result = optimize_parameters(scorer, intended_weight=intended_weight, **options)
    return dataclasses.replace(result, timing_s=time.perf_counter() - started)
