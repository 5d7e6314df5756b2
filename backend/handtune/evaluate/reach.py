"""Whether a proposal leaves every cued movement possible (docs/design.md, "Optimisation",
"Reach"; issue 25): per cued direction, the peak tuned output over the trials that cue it
must come within the hold window of the cue's amplitude and of the hand-matching task's
target. A threshold high enough, or a gain low enough, makes a dead zone the participant's
state never leaves, and RMSE alone can reward that (an output that stays at 0 is never far
from a weak cue).

The trials are those the tuning could see: the decoder's training trials and the tuned
(scored) trials. The output y = (x g - t)/(1 - t) rises with the state x, so the peak output
is the output at the peak state, and the largest threshold (smallest gain) that keeps a
direction reachable has a closed form (:func:`threshold_limit`, :func:`gain_limit`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..decoder import stages as registry
from .metrics import HOLD_WINDOW
from .scoring import TrialScorer

TASK_TARGET = 0.5  # the hand-matching task's default target (handtune.live.task.TaskConfig)
# How far a gain may rise past the optimiser's search interval so that a weak direction
# stays reachable: the parameter model's largest gain (handtune.params.GAIN_MAX).
REACH_GAIN_MAX = 10.0
_SIGNS = (1.0, -1.0)  # columns [positive, negative]
_TOL = 1e-6  # reaching within this of the required output counts (rounding of the decode)


class ReachWindows:
    """The samples of the trials that cue each direction of each DOF.

    Args:
        scorer: its decoder's training trials and its scored trials are used.
        target: the task's target amplitude every cued direction must also reach.
        window: the tolerance (the hold window): reaching ``required - window`` is enough.

    Attributes: ``index[d][j]`` (samples of the trials cueing DOF d in direction j),
    ``amplitude`` (D, 2) median peak cue of those trials (NaN: none cues it), ``required``
    (D, 2) the output each must reach, max(amplitude, target) - window.
    """

    def __init__(self, scorer: TrialScorer, *, target: float = TASK_TARGET,
                 window: float = HOLD_WINDOW):
        aligned = scorer.aligned
        seen = np.union1d(np.asarray(scorer.decoder.train_trials_, dtype=np.int64),
                          scorer.trials)
        seen = seen[seen < aligned.n_trials]
        bounds = aligned.trial_bounds[seen]
        cue = aligned.kinematics
        n_dofs = aligned.n_dofs
        self.index: list[list[np.ndarray]] = [[np.empty(0, np.int64)] * 2 for _ in range(n_dofs)]
        self.amplitude = np.full((n_dofs, 2), np.nan)
        for d in range(n_dofs):
            for j, s in enumerate(_SIGNS):
                peaks, parts = [], []
                for a, b in bounds:
                    peak = float(np.max(s * cue[a:b, d]))
                    if peak > 0.0:
                        peaks.append(peak)
                        parts.append(np.arange(a, b))
                if peaks:
                    self.amplitude[d, j] = float(np.median(peaks))
                    self.index[d][j] = np.concatenate(parts)
        self.target, self.window = float(target), float(window)
        self.required = np.maximum(np.nan_to_num(self.amplitude), self.target) - self.window

    def peak(self, column: np.ndarray, dof: int, direction: int) -> float:
        """The largest value of ``column`` (T,) in ``direction`` (signed: +x for 0, -x for 1)
        over that direction's trials; -inf when none cues it."""
        index = self.index[dof][direction]
        if len(index) == 0:
            return -np.inf
        return float(np.max(_SIGNS[direction] * column[index]))

    def reached(self, output: np.ndarray) -> np.ndarray:
        """(D, 2) peak of a full (T, D) output in each direction over its trials."""
        out = np.full(self.amplitude.shape, -np.inf)
        for d in range(out.shape[0]):
            for j in range(2):
                out[d, j] = self.peak(output[:, d], d, j)
        return out


def threshold_limit(peak_state: float, gain: float, required: float) -> float:
    """The largest threshold at which the output at ``peak_state`` (in the direction, the
    state already bounded by 1/gain) still reaches ``required`` < 1: t <= (x g - R)/(1 - R);
    negative when even t = 0 falls short."""
    return (min(peak_state * gain, 1.0) - required) / (1.0 - required)


def gain_limit(peak_state: float, threshold: float, required: float) -> float:
    """The smallest gain at which the output at the unbounded ``peak_state`` reaches
    ``required`` with ``threshold``: g >= (R (1 - t) + t)/x; inf when the state never moves
    that way."""
    need = required * (1.0 - threshold) + threshold
    return need / peak_state if peak_state > 0.0 else np.inf


def reach_report(windows: ReachWindows, output: np.ndarray, cued: np.ndarray,
                 thresholds: np.ndarray, gains: np.ndarray,
                 dof_names: tuple[str, ...] | list[str]) -> list[dict[str, Any]]:
    """One entry per cued direction: ``{"dof", "direction" ("pos"/"neg"), "cue_amplitude",
    "required", "peak_output", "reachable", "dead_zone"}``; ``dead_zone`` is the state t/g
    below which the direction's output is 0 (None for gain 0)."""
    peaks = windows.reached(output)
    rows = []
    for d, j in zip(*np.nonzero(np.asarray(cued, dtype=bool))):
        if np.isnan(windows.amplitude[d, j]):
            continue  # cued by the decoder's training trials only outside these windows
        g, t = float(gains[d, j]), float(thresholds[d, j])
        rows.append({
            "dof": dof_names[d], "direction": ("pos", "neg")[j],
            "cue_amplitude": round(float(windows.amplitude[d, j]), 4),
            "required": round(float(windows.required[d, j]), 4),
            "peak_output": round(max(float(peaks[d, j]), 0.0), 4),
            "reachable": bool(peaks[d, j] >= windows.required[d, j] - _TOL),
            "dead_zone": None if g <= 0 else round(_SIGNS[j] * t / g, 4) + 0.0,
        })
    return rows


def bound_report(thresholds: np.ndarray, gains: np.ndarray, cued: np.ndarray,
                 threshold_bounds: tuple[float, float], gain_bounds: tuple[float, float],
                 dof_names: tuple[str, ...] | list[str], mode: str = "per_dof",
                 reach: list[dict[str, Any]] | None = None) -> list[dict[str, Any]]:
    """Every searched parameter that ended on its search interval's bound: ``{"dof",
    "direction", "parameter" ("threshold"/"gain"), "value", "bound" ("low"/"high", or
    "widened": a gain raised past the interval for reach), "effect"}``, ``effect`` saying what it does to that direction (its dead zone, whether it
    still reaches its cue). Gains are searched in per_dof mode only; a gain raised past the
    interval for reach is reported in the gate mode too."""
    reach_of = {(r["dof"], r["direction"]): r for r in reach or ()}
    rows = []
    for d, j in zip(*np.nonzero(np.asarray(cued, dtype=bool))):
        direction = ("pos", "neg")[j]
        g, t = float(gains[d, j]), float(thresholds[d, j])
        zone = t / g if g > 0 else float("inf")
        r = reach_of.get((dof_names[d], direction))
        reaches = ("" if r is None else
                   f"; peak output {r['peak_output']:.2f} of the {r['required']:.2f} needed"
                   + ("" if r["reachable"] else ": the movement cannot be reached"))
        checks = [("threshold", t, threshold_bounds)]
        if mode == "per_dof":
            checks.append(("gain", g, gain_bounds))
        if mode != "uniform" and g > gain_bounds[1] + 1e-9:
            rows.append({"dof": dof_names[d], "direction": direction, "parameter": "gain",
                         "value": round(g, 4), "bound": "widened",
                         "effect": f"raised past the searched {gain_bounds[1]:g} so that the "
                                   f"movement stays reachable: full output at |state| = "
                                   f"{1 / g:.2f}" + reaches})
        for name, value, (low, high) in checks:
            for side, bound in (("low", low), ("high", high)):
                if abs(value - bound) > 1e-9:
                    continue
                if name == "threshold" and side == "low" and low == 0.0:
                    continue  # no dead zone at all: the threshold's own limit, not the search's
                if name == "threshold" and side == "low":
                    effect = f"the smallest threshold searched: dead zone {zone:.2f}"
                elif name == "threshold":
                    effect = f"the largest dead zone searched: output 0 for |state| < {zone:.2f}"
                elif side == "low":
                    effect = (f"the smallest gain searched: full output needs |state| = "
                              f"{1 / g:.2f}, dead zone {zone:.2f}")
                else:
                    effect = f"the largest gain searched: full output at |state| = {1 / g:.2f}"
                rows.append({"dof": dof_names[d], "direction": direction, "parameter": name,
                             "value": round(value, 4), "bound": side,
                             "effect": effect + reaches})
    return rows


def ensure_reachable(
    scorer: TrialScorer, windows: ReachWindows, thresholds: np.ndarray, gains: np.ndarray,
    stages: dict[str, np.ndarray] | None,
    gain_bounds: tuple[float, float], *, rounds: int = 14,
) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray] | None, np.ndarray]:
    """Change a proposal as little as needed for every cued direction to reach its
    ``windows.required`` on a full decode: a DOF's tuned output ``stages`` (name -> (D,))
    yield first, round by round until it reaches, one step of one stage a round (each
    stage's ``back_off``; the one acting last on the output first), then its threshold drops
    to :func:`threshold_limit`, then (at threshold 0) its gain rises to :func:`gain_limit`,
    from ``gain_bounds``' low end up to :data:`REACH_GAIN_MAX` (past the search interval if
    need be: a movement must stay possible). Returns the new (thresholds, gains, stages)
    and the (D, 2) peak outputs of the last decode."""
    thresholds, gains = thresholds.copy(), gains.copy()
    stages = None if stages is None else {k: np.array(v, dtype=float) for k, v in stages.items()}
    # Yielding order: the stage nearest the output first (it holds back what the rest pass).
    yielding = [s for s in reversed(registry.chain()) if s.name in (stages or ())]
    cued = (gains > 0) & ~np.isnan(windows.amplitude)
    peaks = windows.reached(scorer.output(thresholds, gains, stages=stages))
    for _ in range(rounds):
        short = cued & (peaks < windows.required - _TOL)
        if not short.any():
            break
        state = scorer.state(gains)
        for d, j in zip(*np.nonzero(short)):
            on = [s for s in yielding if s.is_on(stages[s.name][d:d + 1])[0]]  # type: ignore[index]
            if on:  # the stages alone may hold the output back: they yield step by step
                # (keeping what they cut), the first on of yielding order one step a round
                stage = on[0]
                assert stage.tuning is not None and stages is not None
                stages[stage.name][d] = stage.tuning.back_off(float(stages[stage.name][d]))
                continue
            required = float(windows.required[d, j])
            peak = windows.peak(state[:, d], d, j)
            limit = threshold_limit(peak, float(gains[d, j]), required)
            if limit > 0.0:  # margins below: the state itself moves a little with them
                thresholds[d, j] = min(float(thresholds[d, j]), limit - 1e-4)
            else:
                thresholds[d, j] = 0.0
                need = gain_limit(peak, 0.0, required) * 1.001
                gains[d, j] = float(np.clip(max(need, gains[d, j]), gain_bounds[0],
                                            max(gain_bounds[1], REACH_GAIN_MAX)))
        peaks = windows.reached(scorer.output(thresholds, gains, stages=stages))
    return thresholds, gains, stages, peaks
