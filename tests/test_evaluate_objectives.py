"""The explicit objective (pooled or per DOF), the constrained optimiser (intended RMSE within
(1 + X) x the KF's on the tuning trials) and the tuned output stages, in the library and the
CLI (issue 17)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from handtune import cli
from handtune.decoder import Decoder
from handtune.evaluate import (
    TrialScorer,
    evaluate_session,
    fit_on_split,
    frontier_points,
    optimize_parameters,
    split_trials,
    tune_parameters,
)
from handtune.evaluate import optimize as optimize_module
from handtune.evaluate.optimize import objective_value, optimize_constrained
from handtune.simulate import simulate_session


@pytest.fixture(scope="module")
def session():
    return simulate_session("amputee-emg", seed=1, trials=2, hold_s=2.0)


@pytest.fixture(scope="module")
def session4():
    """Four trials per movement: the nested protocol splits the training half again."""
    return simulate_session("amputee-emg", seed=1, trials=4, hold_s=2.0)


@pytest.fixture(scope="module")
def scorer(session):
    train, test = split_trials(session, 0)
    return TrialScorer(Decoder().fit(session, train), session, test)


def test_cli_names_are_the_librarys():
    assert cli.OBJECTIVES == optimize_module.OBJECTIVES
    assert cli.DEFAULT_OBJECTIVE == optimize_module.DEFAULT_OBJECTIVE
    from handtune.cli.tuning import _stage_names

    assert _stage_names(",".join(optimize_module.stage_names())) == optimize_module.stage_names()
    from handtune.cli import tuning as cli_tuning
    from handtune.evaluate.tuning import NESTED_TUNING

    assert cli_tuning.CRITERIA == optimize_module.CRITERIA
    assert cli_tuning.DEFAULT_CRITERION == optimize_module.DEFAULT_CRITERION
    assert cli_tuning.NESTED_TUNING == NESTED_TUNING
    assert cli_tuning.MODES == optimize_module.MODES


@pytest.mark.parametrize("objective", ["pooled", "per-dof"])
def test_coefficients_sum_to_the_objective(scorer, objective):
    thresholds = np.full((scorer.n_dofs, 2), 0.15)
    gains = np.where(scorer.decoder.cued_, 1.3, 0.0)
    output = scorer.output(thresholds, gains)
    rmse = scorer.rmse(output[scorer.window_index])
    coef = scorer.coefficients(1.5, 1.0, objective)
    value = objective_value(scorer.scores(output), 1.5, 1.0, objective)
    assert float(np.sum(coef * rmse)) == pytest.approx(value, rel=1e-12)


def test_per_dof_weighs_each_dofs_means_equally(scorer):
    coef = scorer.coefficients(1.0, 1.0, "per-dof")
    intended = scorer.intended
    for d in range(scorer.n_dofs):
        if intended[:, d].any():
            assert coef[intended[:, d], d].sum() == pytest.approx(1 / scorer.n_dofs)
        assert coef[~intended[:, d], d].sum() == pytest.approx(1 / scorer.n_dofs)
    with pytest.raises(ValueError, match="objective"):
        scorer.coefficients(1.0, 1.0, "median")


def test_per_dof_objective_is_reported_and_differs(scorer):
    pooled = optimize_parameters(scorer)
    per_dof = optimize_parameters(scorer, objective="per-dof")
    assert pooled.objective_kind == "pooled" and per_dof.objective_kind == "per-dof"
    assert per_dof.to_dict()["objective_kind"] == "per-dof"
    assert not np.allclose(pooled.thresholds, per_dof.thresholds)


def test_tuned_stages_start_off_and_help_their_objective(scorer):
    plain = optimize_parameters(scorer)
    staged = optimize_parameters(scorer, stages=("latch", "competition"))
    stages = staged.stages
    assert set(stages) == {"latch", "competition"}
    assert len(stages["latch"]) == len(stages["competition"]) == scorer.n_dofs
    assert all(c is None or c > 0 for c in stages["latch"])
    assert all(0 <= c <= 1 for c in stages["competition"])
    np.testing.assert_array_equal(plain.thresholds, staged.thresholds)  # tuned after them
    assert staged.objective <= plain.objective * 1.01
    # The scores are those of the stages applied.
    output = scorer.output(staged.thresholds, staged.gains, stages=staged.stage_arrays)
    assert scorer.scores(output).unintended_rmse == pytest.approx(staged.unintended_rmse)
    with pytest.raises(ValueError, match="stages"):
        optimize_parameters(scorer, stages=("smoothing",))
    with pytest.raises(ValueError, match="per DOF"):
        optimize_parameters(scorer, mode="uniform", stages=("latch",))


@pytest.mark.parametrize("x", [0.0, 0.05])
def test_constrained_optimiser_keeps_intended_within_the_bound(scorer, x):
    # Judged on the tuning trials alone (the cross-validated criterion: test_evaluate_reach).
    result = optimize_constrained(scorer, x, criterion="tuning")
    kf = scorer.scores(scorer.kf_output()).intended_rmse
    c = result.constraint
    assert c["max_intended_increase"] == x and c["kf_intended_rmse"] == pytest.approx(kf)
    if c["met"]:
        assert result.intended_rmse <= (1 + x) * kf
    assert result.intended_weight in c["weights_tried"]
    # The least unintended movement of the weights tried that meet the bound.
    points = frontier_points(scorer, weights=tuple(c["weights_tried"]))
    meeting = [p for p in points if p.intended_rmse <= (1 + x) * kf]
    if meeting:
        assert result.unintended_rmse == pytest.approx(min(p.unintended_rmse for p in meeting))
    with pytest.raises(ValueError, match="max_intended_increase"):
        optimize_constrained(scorer, -0.1)


def test_a_looser_bound_cuts_at_least_as_much_unintended_movement(scorer):
    tight = optimize_constrained(scorer, 0.0)
    loose = optimize_constrained(scorer, 0.5)
    if tight.constraint["met"]:
        assert loose.unintended_rmse <= tight.unintended_rmse + 1e-12


def test_nested_protocol_carries_the_stages(session4):
    decoder, _, _ = fit_on_split(session4)
    tuned = tune_parameters(decoder, session4, "nested", stages=("latch", "competition"),
                            max_intended_increase=0.05)
    assert set(tuned.stage_arrays) == {"latch", "competition"}
    assert tuned.result.constraint is not None
    uncued = ~(decoder.cued_.any(axis=1))
    assert np.all(np.isnan(tuned.stage_arrays["latch"][uncued]))
    assert np.all(tuned.stage_arrays["competition"][uncued] == 0)


def test_evaluate_session_reports_weight_constraint_and_stages(session, session4):
    result = evaluate_session(session4, protocol="nested", objective="per-dof",
                              stages=("competition",), max_intended_increase=0.05)
    okf = result["okf"]
    assert okf["objective_kind"] == "per-dof" and result["objective_kind"] == "per-dof"
    assert okf["intended_weight"] > 0
    c = okf["constraint"]
    assert {"max_intended_increase", "met", "met_on_scored",
            "intended_change_on_scored"} <= set(c)
    assert c["max_intended_increase"] == 0.05
    kf = result["kf"]["intended_rmse"]
    assert c["met_on_scored"] == (okf["intended_rmse"] <= 1.05 * kf)
    assert set(okf["stages"]) == {"competition"}
    json.dumps(result, allow_nan=False)
    plain = evaluate_session(session)
    assert plain["okf"]["constraint"] is None and plain["okf"]["stages"] is None
    assert plain["okf"]["intended_weight"] == 1.0


def test_cli_flags(tmp_path, session, capsys):
    path = tmp_path / "s.npz"
    session.save(path)
    decoder = tmp_path / "d.json"
    assert cli.main(["train", str(path), "-o", str(decoder)]) == 0
    assert cli.main(["optimize", str(path), "-d", str(decoder), "--mode", "per_dof",
                     "--objective", "per-dof", "--stages", "latch,competition",
                     "--max-intended-increase", "0.05"]) == 0
    out = capsys.readouterr().out
    assert "per-dof objective" in out and "latch C" in out and "constraint" in out
    saved = json.loads(decoder.read_text())
    assert set(saved["stages"]) == {"latch", "competition"}
    assert Decoder.from_json(decoder.read_text()).stages_ == saved["stages"]
    assert cli.main(["evaluate", str(path), "--json", "--stages", "competition",
                     "--max-intended-increase", "0.1"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["okf"]["constraint"]["max_intended_increase"] == 0.1
    assert cli.main(["frontier", str(path), "--json", "--weights", "1,2", "--stages", "latch",
                     "--objective", "per-dof"]) == 0
    front = json.loads(capsys.readouterr().out)
    assert front["objective_kind"] == "per-dof" and front["stages"] == ["latch"]
    assert all("latch" in p["stages"] for p in front["points"])
    with pytest.raises(SystemExit):
        cli.main(["evaluate", str(path), "--stages", "smoothing"])
    with pytest.raises(SystemExit):
        cli.main(["optimize", str(path), "-d", str(decoder), "--max-intended-increase", "-1"])
    with pytest.raises(SystemExit):
        cli.main(["frontier", str(path), "--objective", "median"])
