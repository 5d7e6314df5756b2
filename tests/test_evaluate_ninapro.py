"""Evaluation on real surface EMG: NinaPro DB1 exercise 1, subjects 1-3 (Atzori et al., Sci.
Data 2014). Skipped when ../shared/data is absent."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import require_ninapro
from handtune.decoder import Decoder, modify
from handtune.evaluate import TrialScorer, evaluate_session, frontier_points, split_trials
from handtune.importers import import_ninapro

pytestmark = pytest.mark.realdata
SUBJECTS = ("S1", "S2", "S3")


@pytest.fixture(scope="module")
def sessions():
    root = require_ninapro()
    return {s: import_ninapro(root / f"{s}_A1_E1.mat") for s in SUBJECTS}


@pytest.mark.parametrize("subject", SUBJECTS)
def test_okf_cuts_unintended_movement(sessions, subject):
    result = evaluate_session(sessions[subject])
    assert result["okf"]["unintended_rmse"] < result["kf"]["unintended_rmse"]
    assert result["okf"]["per_dof"][4]["intended_rmse"] is None  # wrist never cued
    assert result["okf"]["gains"][4] == [0.0, 0.0]


def grid_point_beating_kf(scorer: TrialScorer):
    """An independent search for parameters better than the KF on both measures: per DOF a
    grid over (t+, g+, t-, g-) applied to the KF's state (gains as pure output scaling), the
    DOFs combined by minimising intended + λ · unintended for a range of λ — exact for that
    separable problem — then each candidate checked with a real decode. Returns the first
    candidate that beats the KF on both, as (thresholds, gains, scores), or None."""
    cued = scorer.decoder.cued_
    n_i = int(scorer.intended.sum())
    n_u = scorer.intended.size - n_i
    windows = scorer.state(np.ones((scorer.n_dofs, 2)))[scorer.window_index]
    kf = scorer.scores(scorer.kf_output())
    t_grid, g_grid = np.linspace(0.0, 0.5, 11), np.linspace(0.5, 3.0, 11)
    combos = [(t, g) for t in t_grid for g in g_grid]
    lengths = np.bincount(scorer.window_trial, minlength=len(scorer.trials))
    costs = {}  # DOF -> (intended, unintended) sums over its trials, (combos+, combos-)
    for d in np.flatnonzero(cued.all(axis=1)):
        x, cue = windows[:, d], scorer.cue_windows[:, d]
        sums = []
        for side in (x >= 0, x < 0):
            per = []
            for t, g in combos:
                err = modify(x[side][:, None], np.array([[t, t]]), np.array([[g, g]]))[:, 0]
                err -= cue[side]
                per.append(np.bincount(scorer.window_trial[side], err * err, len(scorer.trials)))
            sums.append(np.array(per))  # (combos, N)
        rmse = np.sqrt((sums[0][:, None, :] + sums[1][None, :, :]) / lengths)
        intended = scorer.intended[:, d]
        costs[d] = (rmse[..., intended].sum(-1) / n_i, rmse[..., ~intended].sum(-1) / n_u)
    candidates = {}
    for lam in np.geomspace(0.25, 4.0, 17):
        thresholds, gains = np.full((scorer.n_dofs, 2), 0.2), np.where(cued, 1.0, 0.0)
        for d, (intended_cost, unintended_cost) in costs.items():
            cost = intended_cost + lam * unintended_cost
            a, b = np.unravel_index(np.argmin(cost), cost.shape)
            thresholds[d], gains[d] = (combos[a][0], combos[b][0]), (combos[a][1], combos[b][1])
        candidates[lam] = (thresholds, gains)
    for thresholds, gains in candidates.values():
        s = scorer.scores(scorer.output(thresholds, gains))
        if s.intended_rmse < kf.intended_rmse and s.unintended_rmse < kf.unintended_rmse:
            return thresholds, gains, s
    return None


@pytest.mark.parametrize("subject", SUBJECTS)
def test_a_frontier_point_beats_the_kf_where_a_grid_finds_one(sessions, subject):
    """Where the grid finds parameters better than the KF on both measures, the frontier
    reports such a point too; and every point's ``beats_kf`` is what a real decode of its
    parameters says. On S1 the default weights straddle that region (weight 1 is better on
    unintended only, 1.5 on intended only), so the frontier is refined by bisecting the
    weights there."""
    session = sessions[subject]
    train, test = split_trials(session)
    scorer = TrialScorer(Decoder().fit(session, train), session, test)
    kf = scorer.scores(scorer.kf_output())
    points = frontier_points(scorer, weights=(1.0, 1.5, 2.0), refine=3)  # the default's middle
    for p in points:
        s = scorer.scores(scorer.output(p.thresholds, p.gains))
        assert (p.intended_rmse, p.unintended_rmse) == pytest.approx(
            (s.intended_rmse, s.unintended_rmse)), p.intended_weight
        assert p.beats_kf == (s.intended_rmse < kf.intended_rmse
                              and s.unintended_rmse < kf.unintended_rmse), p.intended_weight
    found = grid_point_beating_kf(scorer)
    if found is not None:
        grid = found[2]
        assert any(p.beats_kf for p in points), (
            f"{subject}: the grid beats the KF (intended {grid.intended_rmse:.4f} < "
            f"{kf.intended_rmse:.4f}, unintended {grid.unintended_rmse:.4f} < "
            f"{kf.unintended_rmse:.4f}) but no frontier point does: "
            + ", ".join(f"w={p.intended_weight:.3g} ({p.intended_rmse:.4f}, "
                        f"{p.unintended_rmse:.4f})" for p in points))
