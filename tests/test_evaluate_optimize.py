"""The cached scorer and the per-DOF optimiser (docs/design.md, "Optimisation")."""

from __future__ import annotations

import numpy as np
import pytest

from evaluate_support import make_eval_session
from handtune.decoder import Decoder, default_parameters, modify, state_bounds
from handtune.evaluate import (
    TrialScorer,
    optimize_decoder,
    optimize_parameters,
    split_trials,
    trial_rmse,
)
from handtune.evaluate.reach import ReachWindows
from handtune.evaluate.scoring import ColumnRecursion


@pytest.fixture(scope="module")
def trained():
    session = make_eval_session(n_dofs=3, reps=4, noise=1.0, seed=1)
    train, test = split_trials(session, seed=0)
    decoder = Decoder(channels=12).fit(session, train)
    return session, decoder, TrialScorer(decoder, session, test)


def plain_loop(a_head, a, v, lower, upper):
    x, out = 0.0, []
    for t, vt in enumerate(v):
        x = min(max((a_head[t] if t < len(a_head) else a) * x + vt, lower), upper)
        out.append(x)
    return np.array(out)


@pytest.mark.parametrize("bounds", [(-1.0, 1.0), (-0.4, 0.7), (-2.0, 0.3), (-1e9, 1e9)])
def test_column_recursion_equals_plain_loop(bounds):
    rng = np.random.default_rng(0)
    v = 0.2 * np.cumsum(rng.normal(0, 0.3, 3000)) * 0.05 + rng.normal(0, 0.1, 3000)
    v[500:700] += 0.3  # a sustained push into the upper bound
    a_head = rng.uniform(0.5, 0.9, 40)
    recursion = ColumnRecursion(a_head, 0.85, v)
    expected = plain_loop(a_head, 0.85, v, *bounds)
    np.testing.assert_allclose(recursion.run(*bounds), expected, rtol=0, atol=1e-12)


def test_column_state_reproduces_the_full_decode(trained):
    _, _, scorer = trained
    gains = np.array([[1.7, 0.8], [1.0, 2.5], [0.6, 1.2]])
    reference = scorer.state(gains)
    lower, upper = state_bounds(gains)
    for d in range(3):
        x = scorer.column_state(d, lower[d], upper[d], reference)
        np.testing.assert_allclose(x, reference[:, d], rtol=0, atol=1e-11)
    assert np.all(reference[:, 0] <= 1 / 1.7 + 1e-15)


def test_scorer_rmse_equals_trial_rmse(trained):
    _, _, scorer = trained
    output = scorer.output(*default_parameters(scorer.decoder.cued_))
    expected = trial_rmse(output, scorer.aligned.kinematics, scorer.bounds)
    np.testing.assert_allclose(scorer.rmse(output[scorer.window_index]), expected, atol=1e-13)


def test_per_dof_decomposition_equals_full_objective(trained):
    """Σ over DOFs of each DOF's term = w_i · intended + w_u · unintended from the full output
    matrix, for the final parameters decoded for real."""
    _, _, scorer = trained
    result = optimize_parameters(scorer, intended_weight=1.7, unintended_weight=0.6)
    output = scorer.output(result.thresholds, result.gains)
    rmse = trial_rmse(output, scorer.aligned.kinematics, scorer.bounds)
    coefficients = scorer.coefficients(1.7, 0.6)
    per_dof = [float(coefficients[:, d] @ rmse[:, d]) for d in range(scorer.n_dofs)]
    full = 1.7 * rmse[scorer.intended].mean() + 0.6 * rmse[~scorer.intended].mean()
    assert sum(per_dof) == pytest.approx(full, rel=1e-12)
    assert result.objective == pytest.approx(full, rel=1e-12)
    assert result.intended_rmse == pytest.approx(rmse[scorer.intended].mean(), rel=1e-12)
    # The search's own view of each DOF (its column re-run, the others held) is close to the
    # full decode: the filter's cross-DOF coupling is weak.
    reference = scorer.state(result.gains)
    lower, upper = state_bounds(result.gains)
    for d in range(scorer.n_dofs):
        x = scorer.column_state(d, lower[d], upper[d], reference)[scorer.window_index]
        y = modify(x[:, None], result.thresholds[d : d + 1], result.gains[d : d + 1])[:, 0]
        assert float(coefficients[:, d] @ scorer.column_rmse(y, d)) == pytest.approx(
            per_dof[d], abs=1e-9
        )


def test_optimiser_is_never_worse_than_the_defaults(trained):
    _, decoder, scorer = trained
    mkf = scorer.scores(scorer.output(*default_parameters(decoder.cued_)))
    for joint in (True, False):
        result = optimize_parameters(scorer, joint=joint)
        assert result.objective <= mkf.intended_rmse + mkf.unintended_rmse + 1e-12
        assert result.n_evaluations > 0
        assert np.all((result.thresholds >= 0) & (result.thresholds <= 0.5))
        assert np.all((result.gains >= 0.5) & (result.gains <= 3.0))
    joint, plain = optimize_parameters(scorer, joint=True), optimize_parameters(scorer)
    assert joint.objective <= plain.objective + 1e-9


def _objective(scorer, thresholds, gains, w_i=1.0, w_u=1.0):
    s = scorer.scores(scorer.output(thresholds, gains))
    return w_i * s.intended_rmse + w_u * s.unintended_rmse


def test_sequential_search_reaches_the_grid_minimum_of_each_step(trained):
    """The paper's sequence (the default): the first threshold searched (DOF 0's t+, every
    other parameter at the defaults) is the minimum of a fine grid over it, and every gain is
    the minimum of a fine grid over it with all else at the result (it was searched last
    for its DOF; later DOFs move it only through the filter's weak coupling)."""
    _, decoder, scorer = trained
    result = optimize_parameters(scorer, xatol=1e-4)
    thresholds0, gains0 = default_parameters(decoder.cued_)
    by_threshold = []
    for t in np.linspace(0.0, 0.5, 201):
        thresholds = thresholds0.copy()
        thresholds[0, 0] = t
        by_threshold.append((_column_term(scorer, 0, thresholds, gains0), t))
    best_value, _ = min(by_threshold)
    thresholds = thresholds0.copy()
    thresholds[0, 0] = result.thresholds[0, 0]
    found = _column_term(scorer, 0, thresholds, gains0)
    assert best_value - 1e-4 <= found <= best_value + 1e-4
    reach = ReachWindows(scorer)  # the search's domain: gains that keep the cue reachable
    for d, j in [(0, 1), (1, 0), (2, 0)]:
        values = []
        for g in np.linspace(0.5, 3.0, 101):
            gains = result.gains.copy()
            gains[d, j] = g
            output = scorer.output(result.thresholds, gains)
            if reach.reached(output)[d, j] >= reach.required[d, j] - 1e-6:
                values.append(_objective(scorer, result.thresholds, gains))
        assert values, (d, j)
        assert result.objective <= min(values) + 1e-3, (d, j)
        assert result.objective >= min(values) - 2e-3, (d, j)


def _column_term(scorer, d, thresholds, gains):
    """DOF d's objective term (equal weights) from a real decode."""
    rmse = trial_rmse(scorer.output(thresholds, gains), scorer.aligned.kinematics, scorer.bounds)
    return float(scorer.coefficients(1.0, 1.0)[:, d] @ rmse[:, d])


def test_joint_search_reaches_the_grid_minimum(trained):
    """Fix every parameter but one direction's (threshold, gain) at the optimiser's values and
    grid that pair finely, decoding for real: no grid point beats the optimiser by more than
    its tolerance. That tolerance is not the Brent xatol alone: the search scores only the
    searched DOF's column, while a gain's state bound moves the other DOFs' states a little
    (~3e-4 of 0.49 here), and DOFs searched later shift an earlier DOF's optimum."""
    _, _, scorer = trained
    result = optimize_parameters(scorer, xatol=1e-4, joint=True)
    thresholds_grid = np.linspace(0.0, 0.5, 41)
    gains_grid = np.linspace(0.5, 3.0, 41)
    for d, j in [(0, 1), (1, 0)]:
        best = np.inf
        for g in gains_grid:
            gains = result.gains.copy()
            gains[d, j] = g
            windows = scorer.state(gains)[scorer.window_index]
            for t in thresholds_grid:
                thresholds = result.thresholds.copy()
                thresholds[d, j] = t
                rmse = scorer.rmse(modify(windows, thresholds, gains))
                best = min(best, rmse[scorer.intended].mean() + rmse[~scorer.intended].mean())
        assert result.objective <= best + 1e-3, (d, j)
        assert result.objective >= best - 2e-3, (d, j)  # the grid gets close to it, too


def test_uniform_search_reaches_the_grid_minimum(trained):
    _, decoder, scorer = trained
    result = optimize_parameters(scorer, mode="uniform", xatol=1e-5)
    _, gains = default_parameters(decoder.cued_)
    reach = ReachWindows(scorer)  # the search's domain: thresholds that keep every cue reachable
    grid = [_objective(scorer, np.full((3, 2), t), gains) for t in np.linspace(0, 0.5, 501)
            if np.all(reach.reached(scorer.output(np.full((3, 2), t), gains))[decoder.cued_]
                      >= reach.required[decoder.cued_] - 1e-6)]
    if grid:
        assert result.objective <= min(grid) + 1e-5
    else:  # at the default gains a weak direction falls short even at t = 0: no dead zone,
        assert np.all(result.thresholds == 0.0) and not result.reachable  # and it says so
    assert np.all(result.thresholds == result.thresholds[0, 0])
    np.testing.assert_array_equal(result.gains, gains)


def test_disabled_directions_stay_disabled():
    session = make_eval_session(n_dofs=3, reps=4, never_cued=(2,), one_way=(1,), seed=4)
    train, test = split_trials(session)
    decoder = Decoder(channels=10).fit(session, train)
    assert decoder.cued_.tolist() == [[True, True], [True, False], [False, False]]
    messages = []
    result = optimize_decoder(decoder, session, test, progress=lambda f, m: messages.append((f, m)))
    assert result.gains[1, 1] == 0.0 and np.all(result.gains[2] == 0.0)
    assert result.thresholds[1, 1] == 0.2 and np.all(result.thresholds[2] == 0.2)
    assert np.all(result.gains[decoder.cued_] > 0)
    assert len(messages) == 2 * int(decoder.cued_.sum())
    assert messages[-1][0] == pytest.approx(1.0)
    assert [f for f, _ in messages] == sorted(f for f, _ in messages)


def test_optimize_decoder_defaults_to_the_decoders_test_trials(trained):
    session, decoder, scorer = trained
    result = optimize_decoder(decoder, session)
    direct = optimize_parameters(scorer)
    np.testing.assert_array_equal(result.thresholds, direct.thresholds)
    np.testing.assert_array_equal(result.gains, direct.gains)
    assert set(result.to_dict()) >= {
        "thresholds",
        "gains",
        "objective",
        "n_evaluations",
        "timing_s",
    }


def test_bad_arguments_are_refused(trained):
    session, decoder, scorer = trained
    with pytest.raises(ValueError, match="mode"):
        optimize_parameters(scorer, mode="grid")
    with pytest.raises(ValueError, match="threshold_bounds"):
        optimize_parameters(scorer, threshold_bounds=(0.3, 0.2))
    with pytest.raises(ValueError, match="weights"):
        optimize_parameters(scorer, intended_weight=-1.0)
    with pytest.raises(ValueError, match="trials"):
        TrialScorer(decoder, session, [session.n_trials + 3])
    with pytest.raises(RuntimeError, match="not fitted"):
        TrialScorer(Decoder(), session)
