"""The intended / unintended frontier (issue 9)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from evaluate_support import make_eval_session
from handtune.decoder import Decoder
from handtune.evaluate import (
    DEFAULT_WEIGHTS,
    TrialScorer,
    evaluate_session,
    frontier,
    frontier_points,
    split_trials,
)

TOLERANCE = 2e-3  # the per-DOF search's tolerance on the objective (see test_evaluate_optimize)


@pytest.fixture(scope="module")
def setup():
    session = make_eval_session(n_dofs=3, reps=4, noise=1.0, seed=1, n_channels=20)
    train, test = split_trials(session, seed=0)
    decoder = Decoder(channels=12).fit(session, train)
    return session, decoder, test


def test_frontier_is_monotone_in_the_weight(setup):
    session, decoder, test = setup
    scorer = TrialScorer(decoder, session, test)
    points = frontier_points(scorer, weights=(0.25, 0.5, 1.0, 2.0, 4.0, 8.0))
    intended = [p.intended_rmse for p in points]
    unintended = [p.unintended_rmse for p in points]
    # more intended weight -> intended RMSE not higher, unintended not lower
    assert all(b <= a + TOLERANCE for a, b in itertools.pairwise(intended))
    assert all(b >= a - TOLERANCE for a, b in itertools.pairwise(unintended))
    assert intended[-1] < intended[0] - 0.05 and unintended[-1] > unintended[0] + 0.05
    kf = scorer.scores(scorer.kf_output())
    for p in points:
        assert p.beats_kf == (
            p.intended_rmse < kf.intended_rmse and p.unintended_rmse < kf.unintended_rmse
        )
        others = [q for q in points if q is not p]
        assert p.dominated == any(
            q.intended_rmse <= p.intended_rmse
            and q.unintended_rmse <= p.unintended_rmse
            and (q.intended_rmse < p.intended_rmse or q.unintended_rmse < p.unintended_rmse)
            for q in others
        )
    assert any(p.beats_kf for p in points)


def test_equal_weight_point_equals_evaluate_okf(setup):
    session, decoder, test = setup
    result = frontier(decoder, session, test, weights=(0.5, 1.0, 2.0))
    evaluation = evaluate_session(session, seed=0, channels=12)
    point = next(p for p in result["points"] if p["intended_weight"] == 1.0)
    assert point["thresholds"] == evaluation["okf"]["thresholds"]
    assert point["gains"] == evaluation["okf"]["gains"]
    assert point["intended_rmse"] == evaluation["okf"]["intended_rmse"]
    assert point["unintended_rmse"] == evaluation["okf"]["unintended_rmse"]
    assert result["kf"]["intended_rmse"] == evaluation["kf"]["intended_rmse"]
    assert result["mkf"]["unintended_rmse"] == evaluation["mkf"]["unintended_rmse"]


def test_frontier_defaults_progress_and_errors(setup):
    session, decoder, _ = setup
    seen = []
    result = frontier(decoder, session, progress=lambda f, m: seen.append(f))
    assert [p["intended_weight"] for p in result["points"]] == list(DEFAULT_WEIGHTS)
    assert seen == sorted(seen) and seen[-1] == pytest.approx(1.0)
    assert (
        result["trials"]
        == np.setdiff1d(np.arange(session.n_trials), decoder.train_trials_).tolist()
    )
    with pytest.raises(ValueError, match="weights"):
        frontier(decoder, session, weights=())
    with pytest.raises(ValueError, match="weights"):
        frontier(decoder, session, weights=(1.0, float("nan")))


def test_refine_bisects_towards_a_point_that_beats_the_kf():
    # a session where both ends of the coarse grid lose to the KF on one RMSE each (on the
    # shared one, every reachable low-weight point already beats the KF on both)
    session = make_eval_session(n_dofs=3, reps=4, noise=1.5, seed=6, n_channels=20)
    train, test = split_trials(session, seed=0)
    decoder = Decoder(channels=12).fit(session, train)
    scorer = TrialScorer(decoder, session, test)
    coarse = frontier_points(scorer, weights=(0.05, 50.0))
    assert not any(p.beats_kf for p in coarse)  # one wins on unintended, the other on intended
    refined = frontier_points(scorer, weights=(0.05, 50.0), refine=8)
    weights = [p.intended_weight for p in refined]
    assert weights == sorted(weights) and 2 < len(weights) <= 10
    assert any(p.beats_kf for p in refined)
    assert any(abs(w - np.sqrt(0.05 * 50.0)) < 1e-12 for w in weights)  # first bisection
    via_frontier = frontier(decoder, session, test, weights=(0.05, 50.0), refine=8)
    assert [p["intended_weight"] for p in via_frontier["points"]] == weights
    with pytest.raises(ValueError, match="refine"):
        frontier_points(scorer, refine=-1)


def test_stages_curve_beside_todays(setup):
    # issue 25 scope 3: the same weights tuned with latch and competition, beside today's
    session, decoder, test = setup
    weights = (0.5, 1.0, 2.0)
    seen = []
    result = frontier(decoder, session, test, weights=weights,
                      compare_stages=("latch", "competition"),
                      progress=lambda f, m: seen.append((f, m)))
    today = frontier(decoder, session, test, weights=weights)
    assert "stages_points" not in today and "compare_stages" not in today  # default unchanged
    assert result["points"] == today["points"]  # today's curve as it was
    assert result["compare_stages"] == ["latch", "competition"]
    staged = result["stages_points"]
    assert [p["intended_weight"] for p in staged] == list(weights)
    assert set(staged[0]) == set(result["points"][0])  # the same point shape
    assert all(set(p["stages"]) == {"latch", "competition"} for p in staged)
    assert all(p["stages"] is None for p in result["points"])
    # the stages pay somewhere: lower unintended RMSE at some weight than today's point
    cuts = [t["unintended_rmse"] - s["unintended_rmse"] for t, s in zip(today["points"], staged)]
    assert max(cuts) > 1e-3, cuts
    assert any(c > 0 for p in staged for c in p["stages"]["competition"])
    # progress runs once over both curves, the second labelled
    fractions = [f for f, _ in seen]
    assert fractions == sorted(fractions) and fractions[-1] == pytest.approx(1.0)
    assert any(m.startswith("with stages: ") for f, m in seen if f > 0.5)
    with pytest.raises(ValueError, match="stages"):
        frontier(decoder, session, test, weights=weights, compare_stages=("brake",))
