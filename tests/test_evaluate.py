"""Trial split and metrics (docs/design.md, "Split" and "Metrics")."""

from __future__ import annotations

import collections

import numpy as np
import pytest

from evaluate_support import make_eval_session
from handtune.evaluate import (
    Scores,
    hold_duration,
    intended_rmse,
    score_output,
    split_trials,
    trial_rmse,
    unintended_rmse,
)


# -- split -------------------------------------------------------------------------------------
def test_split_takes_floor_half_of_each_movement():
    session = make_eval_session(n_dofs=2, reps=5, one_way=(1,))  # 5 trials of 3 movements
    train, test = split_trials(session, seed=3)
    labels = np.asarray(session.movements())
    counts = collections.Counter(labels)
    for movement, n in counts.items():
        assert np.sum(labels[train] == movement) == n // 2
        assert np.sum(labels[test] == movement) == n - n // 2
    assert np.all(np.diff(train) > 0) and np.all(np.diff(test) > 0)
    assert train.dtype == np.int64 and test.dtype == np.int64
    assert set(train).isdisjoint(test)
    assert sorted([*train, *test]) == list(range(session.n_trials))


def test_split_is_seeded_and_deterministic():
    session = make_eval_session(n_dofs=3, reps=4)
    a = split_trials(session, seed=0)
    b = split_trials(session, seed=0)
    assert all(np.array_equal(x, y) for x, y in zip(a, b))
    splits = {tuple(split_trials(session, seed=s)[0]) for s in range(6)}
    assert len(splits) > 1  # different seeds draw different halves


def test_split_of_a_subset_splits_only_those_trials():
    session = make_eval_session(n_dofs=2, reps=4)
    train, _ = split_trials(session, seed=1)
    inner_train, inner_test = split_trials(session, seed=1, trials=train)
    assert sorted([*inner_train, *inner_test]) == sorted(train)
    labels = np.asarray(session.movements())
    for movement in set(labels[train]):
        n = np.sum(labels[train] == movement)
        assert np.sum(labels[inner_train] == movement) == n // 2
    with pytest.raises(ValueError, match="trials"):
        split_trials(session, trials=[session.n_trials])


def test_split_single_trial_movement_goes_to_test():
    session = make_eval_session(n_dofs=1, reps=1)
    train, test = split_trials(session)
    assert len(train) == 0 and len(test) == session.n_trials


# -- metrics -----------------------------------------------------------------------------------
def test_trial_rmse_by_hand():
    output = np.array([[0.0, 1.0], [1.0, 1.0], [0.5, 0.0], [0.5, 0.0], [2.0, -1.0]])
    cue = np.array([[0.0, 0.0], [0.0, 0.0], [0.5, 0.0], [1.5, 0.0], [0.0, 0.0]])
    rmse = trial_rmse(output, cue, [[0, 2], [2, 4], [4, 5]])
    expected = np.array([[np.sqrt(0.5), 1.0], [np.sqrt(0.5), 0.0], [2.0, 1.0]])
    np.testing.assert_allclose(rmse, expected, rtol=0, atol=1e-15)
    with pytest.raises(ValueError, match="trial_bounds"):
        trial_rmse(output, cue, [[3, 3]])
    with pytest.raises(ValueError, match="shapes"):
        trial_rmse(output, cue[:, :1], [[0, 1]])


def test_intended_and_unintended_means_by_hand():
    rmse = np.array([[0.1, 0.2, 0.3], [0.4, 0.5, 0.6]])
    intended = np.array([[True, False, False], [False, True, False]])
    assert intended_rmse(rmse, intended) == pytest.approx((0.1 + 0.5) / 2)
    assert unintended_rmse(rmse, intended) == pytest.approx((0.2 + 0.3 + 0.4 + 0.6) / 4)
    assert intended_rmse(rmse, np.zeros_like(intended)) is None
    assert unintended_rmse(rmse, np.ones_like(intended)) is None


def test_hold_duration_by_hand():
    target = np.zeros((12, 2))
    output = np.zeros((12, 2))
    output[3, 0] = 0.2  # breaks the first run after 3 samples
    output[9, 1] = -0.051  # just outside: run of 5 (4..8), then 2 (10, 11)
    assert hold_duration(output, target, window=0.05, rate_hz=10.0) == pytest.approx(0.5)
    output[9, 1] = -0.05  # on the edge counts as inside: run 4..11 = 8 samples
    assert hold_duration(output, target, window=0.05, rate_hz=10.0) == pytest.approx(0.8)
    assert hold_duration(output, target, window=0.25, rate_hz=10.0) == pytest.approx(1.2)
    assert hold_duration(np.ones(5), np.zeros(5), rate_hz=30.0) == 0.0
    assert hold_duration(np.zeros(6), np.zeros(6), rate_hz=30.0) == pytest.approx(0.2)
    with pytest.raises(ValueError, match="shape"):
        hold_duration(np.zeros(3), np.zeros(4))


def test_score_output_per_dof_and_absent_means():
    cue = np.zeros((8, 2))
    cue[0:4, 0] = 1.0  # trial 0 moves DOF 0; DOF 1 is never moved
    output = cue.copy()
    output[0:4, 0] = 0.5
    output[4:8, 1] = 0.1
    scores = score_output(
        output,
        cue,
        np.array([[0, 4], [4, 8]]),
        np.array([[True, False], [False, False]]),
        rate_hz=4.0,
    )
    assert isinstance(scores, Scores)
    assert scores.intended_rmse == pytest.approx(0.5)
    assert scores.unintended_rmse == pytest.approx((0.0 + 0.0 + 0.1) / 3)
    assert scores.per_dof_intended == (pytest.approx(0.5), None)
    assert scores.per_dof_unintended[0] == pytest.approx(0.0)
    assert scores.per_dof_unintended[1] == pytest.approx(0.05)
    # trial 0 never within 0.05 (DOF 0 off by 0.5); trial 1 DOF 1 off by 0.1 throughout
    assert scores.hold_s == 0.0
    data = scores.to_dict()
    assert data["per_dof"][1] == {"intended_rmse": None, "unintended_rmse": pytest.approx(0.05)}
