"""The per-DOF and uniform searches of thresholds and gains without retraining
(docs/design.md, "Optimisation"; George et al., sec. 2.9): :func:`optimize_parameters`.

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

Each search is :func:`~.brent._search`: it also tries its bounds' endpoints and its
starting value. Directions no training trial cued keep gain 0 (and threshold 0.2) and are
not searched. The objective is :mod:`.objective`'s; the output stages are tuned after each
DOF's gains by :mod:`.stage_tuning`.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from ..decoder import default_parameters, modify, state_bounds
from ..decoder import stages as registry
from ..decoder.threads import one_blas_thread
from .brent import _search
from .objective import (
    DEFAULT_OBJECTIVE,
    OptimizationResult,
    Progress,
    check_objective,
    check_stages,
    objective_value,
)
from .reach import (
    REACH_GAIN_MAX,
    ReachWindows,
    bound_report,
    ensure_reachable,
    gain_limit,
    reach_report,
    threshold_limit,
)
from .scoring import ColumnRecursion, TrialScorer
from .stage_tuning import _tune_coupled, _tune_stages, per_dof_stages

THRESHOLD_BOUNDS = (0.0, 0.5)
GAIN_BOUNDS = (0.5, 3.0)
XATOL = 1e-3
MODES = ("per_dof", "uniform", "gate")
# The gate mode (issue 24): no dead zone (thresholds 0, gains 1), the movement gate tuned per
# DOF, and a latch of this C on every DOF. The latch is set, not searched: it damps the jitter
# a person holding a target sees, which the cued training trials cannot show (their search
# turns it off); C 30 is the closed-loop measurement's (docs/simulator.md, "The gate mode").
GATE_MODE_LATCH = 30.0


def _check_bounds(name: str, bounds: tuple[float, float], low: float, high: float) -> None:
    lo, hi = bounds
    if not (np.isfinite(lo) and np.isfinite(hi) and low <= lo < hi <= high):
        raise ValueError(f"{name}: expected low < high within [{low}, {high}], got {bounds}")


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
    objective: str = DEFAULT_OBJECTIVE,
    stages: tuple[str, ...] = (),
) -> OptimizationResult:
    """Optimise thresholds and gains on a :class:`TrialScorer`'s cached output.

    Args:
        scorer: the trained decoder's cached decoding and its scored trials.
        mode: ``"per_dof"`` (t⁺, t⁻, g⁺, g⁻ of each DOF in turn), ``"uniform"`` (one
            threshold for every DOF and direction; gains stay at their defaults) or
            ``"gate"`` (no dead zone: thresholds 0 and gains 1, the movement gate and
            ``stages`` tuned per DOF, a latch of :data:`GATE_MODE_LATCH` unless tuned).
        intended_weight, unintended_weight: w_i, w_u of the objective (>= 0).
        threshold_bounds, gain_bounds: search intervals.
        xatol: absolute tolerance of each Brent search.
        joint: in each gain search, re-optimise that direction's threshold for every gain
            tried (a profile search: the gain found is the best over (threshold, gain)
            pairs, not for the threshold fixed first). False (default): the paper's sequence.
        progress: called as ``progress(fraction, message)`` after each search.
        objective: ``"pooled"`` or ``"per-dof"`` (:mod:`.objective`).
        stages: output stages to tune per DOF after its gains (names from :data:`STAGES`;
            per_dof and gate modes).

    Returns:
        The parameters, starting from the MKF defaults of ``scorer.decoder.cued_``.
    """
    if mode not in MODES:
        raise ValueError(f"mode: expected one of {MODES}, got {mode!r}")
    objective = check_objective(objective)
    if mode == "gate":
        stages = ("gate",) + tuple(s for s in stages if s != "gate")
    stages = check_stages(stages)
    if stages and mode == "uniform":
        raise ValueError("stages: tuned per DOF; use mode 'per_dof' or 'gate'")
    # The gate mode is the gate: without it the proposal would be no dead zone at all (a
    # stage asked for in per_dof mode that cannot run merely stays off).
    lacking = registry.lacking_input(("gate",), scorer.inputs) if mode == "gate" else None
    if lacking is not None:
        raise ValueError(f"{lacking[0].name}: {registry.no_input(*lacking)}")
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
    searched = mode != "gate"  # the gate mode searches no threshold or gain
    if not searched:
        thresholds[cued] = 0.0
    n_dofs = len(cued)
    arrays = {name: np.full(n_dofs, registry.get(name).fill) for name in stages} or None
    coef = scorer.coefficients(intended_weight, unintended_weight, objective)
    index = scorer.window_index
    report = progress or (lambda fraction, message: None)
    evaluations = 0

    reach = ReachWindows(scorer)  # every cued direction must stay reachable (issue 25)
    if mode == "uniform":
        state = scorer.state(gains)
        windows = state[index]
        limits = [threshold_limit(reach.peak(state[:, d], d, j), gains[d, j],
                                  reach.required[d, j]) for d, j in zip(*np.nonzero(cued))]
        uniform_bounds = _capped(threshold_bounds, min(limits, default=np.inf))

        def uniform(t: float) -> float:
            return float(
                np.sum(coef * scorer.rmse(modify(windows, np.full_like(thresholds, t), gains)))
            )

        value, evaluations = _search_within(uniform, uniform_bounds, thresholds[0, 0], xatol)
        thresholds[:] = value
        report(1.0, f"uniform threshold {value:.3f}")
    else:
        names = scorer.aligned.dof_names
        per_dof = per_dof_stages(stages)  # the others couple the DOFs: tuned after all
        n_searches = max(int(cued.sum()) * 2 * searched
                         + len(per_dof) * int(cued.any(axis=1).sum()), 1)
        done = 0
        reference = scorer.state(gains)
        for d in np.flatnonzero(cued.any(axis=1)):
            c = coef[:, d]
            x_windows = reference[index, d]
            for j in np.flatnonzero(cued[d]) if searched else ():
                term = _DirectionTerm(scorer, d, j, x_windows, thresholds[d], gains[d], c)
                limit = threshold_limit(reach.peak(reference[:, d], d, j), gains[d, j],
                                        reach.required[d, j])
                thresholds[d, j], n = _search_within(
                    term, _capped(threshold_bounds, limit), thresholds[d, j], xatol)
                evaluations += n
                done += 1
                report(done / n_searches, f"{names[d]} threshold {'+-'[j]} {thresholds[d, j]:.3f}")
            recursion = scorer.column_recursion(d, reference)
            for j in np.flatnonzero(cued[d]) if searched else ():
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
                low = gain_limit(reach.peak(recursion.unclipped, d, j), thresholds[d, j],
                                 reach.required[d, j])
                gains[d, j], n = _search_within(gain_term, _raised(gain_bounds, low),
                                                gains[d, j], xatol)
                thresholds[d, j] = gain_term.threshold_for(gains[d, j])
                evaluations += n + gain_term.inner_evaluations
                done += 1
                report(done / n_searches, f"{names[d]} gain {'+-'[j]} {gains[d, j]:.3f}")
            if per_dof:
                lower, upper = state_bounds(gains[d][None, :])
                values, n = _tune_stages(
                    scorer, d, per_dof, recursion.run(lower[0], upper[0]), reference, thresholds,
                    gains, c, xatol)
                evaluations += n
                for name, value in values.items():
                    arrays[name][d] = value  # type: ignore[index]
                done += len(per_dof)
                report(done / n_searches, f"{names[d]} stages: " + ", ".join(
                    f"{name} {_stage_text(value)}" for name, value in values.items()))
            reference = scorer.state(gains)  # the real effect of this DOF's gains on all
        if arrays is not None and len(per_dof) < len(stages):
            evaluations += _tune_coupled(scorer, np.flatnonzero(cued.any(axis=1)), stages,
                                         arrays, thresholds, gains, coef, xatol)
            report(1.0, "coupled stages: " + ", ".join(
                f"{name} {np.round(arrays[name], 3).tolist()}" for name in stages
                if name not in per_dof))

    if mode == "gate" and "latch" not in stages:
        arrays = {**(arrays or {}), "latch": np.full(n_dofs, GATE_MODE_LATCH)}
        arrays = {name: arrays[name] for name in registry.names() if name in arrays}
    # The search bounds above use the held-out states of each DOF's turn; a full decode
    # (with the stages) decides, and whatever still falls short is changed as little as needed.
    if mode != "uniform":  # uniform mode keeps its one threshold and the default gains
        thresholds, gains, arrays, _ = ensure_reachable(
            scorer, reach, thresholds, gains, arrays, gain_bounds)
    output = scorer.output(thresholds, gains, stages=arrays)
    scores = scorer.scores(output)
    names = tuple(scorer.aligned.dof_names)
    reached = reach_report(reach, output, cued, thresholds, gains, names)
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
        stage_arrays=arrays,
        reach=reached,
        on_bounds=bound_report(thresholds, gains, cued, threshold_bounds, gain_bounds, names,
                               mode, reached),
    )


def _stage_text(value: float) -> str:
    return "off" if np.isnan(value) else f"{value:.3g}"


def _capped(bounds: tuple[float, float], high: float) -> tuple[float, float]:
    """``bounds`` with the upper end lowered to ``high`` (a reach limit); (low, low) when
    ``high`` is below the interval: only its lower end is allowed."""
    low, top = bounds
    return (low, float(min(top, max(high, low))))


def _raised(bounds: tuple[float, float], low: float) -> tuple[float, float]:
    """``bounds`` with the lower end raised to ``low`` (a reach limit); above the interval,
    the one value ``low`` (at most :data:`~.reach.REACH_GAIN_MAX`): the search widens rather
    than leave a movement out of reach."""
    bottom, high = bounds
    if low > high:
        top = float(max(high, min(low, REACH_GAIN_MAX)))
        return (top, top)
    return (float(max(bottom, low)), high)


def _search_within(func: Callable[[float], float], bounds: tuple[float, float], start: float, xatol: float
                   ) -> tuple[float, int]:
    """:func:`~.brent._search`, or the one value allowed when the interval has closed."""
    if bounds[1] - bounds[0] <= xatol:
        return float(bounds[0] if bounds[1] == bounds[0] else bounds[1]), 0
    return _search(func, bounds, start, xatol)
