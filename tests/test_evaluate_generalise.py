"""Issue 25, the constraint that generalises: the cross-validated prediction of the unintended
change (held-out folds, recomputed here by hand), the choice among the weights tried (never a
predicted rise of unintended movement when a cut meets the limit; the fallbacks flagged),
output stages that yield step by step for reach instead of switching off, the nested
protocol tuned on the decoder's own training trials, and a prediction for every proposal
(library and API result). On the small hand-made session of test_evaluate_reach."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from handtune.decoder import default_parameters
from handtune.evaluate import TrialScorer, fit_on_split, optimize_decoder, tune_parameters
from handtune.evaluate.constrained import _choose, optimize_constrained
from handtune.evaluate.dof_search import optimize_parameters
from handtune.evaluate.generalise import FoldPredictor
from handtune.evaluate.objective import OptimizationResult
from handtune.evaluate.reach import ReachWindows, ensure_reachable
from test_evaluate_reach import weak_session


@pytest.fixture(scope="module")
def weak():
    session = weak_session()
    decoder, _, test = fit_on_split(session, channels=24, seed=0)
    return session, decoder, TrialScorer(decoder, session, test)


def test_prediction_of_unintended_change_is_the_held_out_folds(weak):
    session, decoder, scorer = weak
    predictor = FoldPredictor(scorer)
    p = predictor.predict(0.5)
    # By hand: each fold's parameters tuned on the other folds, scored on it.
    kf = scorer.rmse(scorer.kf_output()[scorer.window_index])
    held = np.empty_like(kf)
    for f in range(3):
        rows = predictor.fold == f
        inner = TrialScorer(decoder, session, scorer.trials[~rows])
        r = optimize_parameters(inner, intended_weight=0.5)
        held[rows] = scorer.rmse(scorer.output(r.thresholds, r.gains)[scorer.window_index])[rows]
    off = ~scorer.intended
    assert p["unintended_change"] == pytest.approx(held[off].sum() / kf[off].sum() - 1, abs=1e-12)
    on = scorer.intended
    assert p["intended_change"] == pytest.approx(held[on].sum() / kf[on].sum() - 1, abs=1e-12)
    low, high = p["unintended_interval"]
    assert low <= p["unintended_change"] <= high and low < high
    assert len(predictor.fold_results[next(iter(predictor.fold_results))]) == 3


def _result(weight: float, intended: float, unintended: float) -> OptimizationResult:
    z = np.zeros((3, 2))
    return OptimizationResult(z, z, 0.0, intended, unintended, 0.0, 1, 0.0, "per_dof",
                              weight, 1.0)


def _prediction(intended: float, high: float, unintended: float) -> dict:
    return {"intended_change": intended, "interval": [intended - 0.05, high],
            "unintended_change": unintended}


def test_choice_never_takes_a_predicted_rise_of_unintended_when_a_cut_exists():
    # KF: intended 1.0, unintended 1.0. Weight 0.5 looks best on the tuned trials (unintended
    # 0.6) but the cross-validation predicts +12 % unintended; weight 1 is predicted -8 %.
    tried = {0.5: _result(0.5, 1.02, 0.6), 1.0: _result(1.0, 1.0, 0.8),
             2.0: _result(2.0, 0.95, 1.1)}
    predicted = {0.5: _prediction(0.03, 0.04, 0.12), 1.0: _prediction(0.01, 0.03, -0.08),
                 2.0: _prediction(-0.02, 0.0, 0.2)}
    assert _choose(tried, predicted, [0.5, 1.0, 2.0], "cv-bound", 1.05, 0.05, 1.0) == (1.0, None)
    # Judged on the tuned trials alone (before issue 25): the lowest tuned unintended RMSE.
    assert _choose(tried, predicted, [0.5, 1.0, 2.0], "tuning", 1.05, 0.05, 1.0) == (0.5, None)


def test_choice_flags_what_it_falls_back_to():
    tried = {0.5: _result(0.5, 1.2, 0.5), 1.0: _result(1.0, 1.08, 0.9),
             2.0: _result(2.0, 1.0, 1.2)}
    predicted = {1.0: _prediction(0.07, 0.10, 0.05), 2.0: _prediction(0.01, 0.04, 0.15)}
    # Only weight 2 meets the limit, and it is predicted to move unintended DOFs more.
    assert _choose(tried, predicted, [2.0], "cv-bound", 1.05, 0.05, 1.0) == (
        2.0, "no-unintended-cut")
    # None meets it (weight 2's bound now +12 %): the closest to it, weight 1 (its bound 5
    # points over; weight 2's 7; weight 0.5 is +14 % over on the tuned trials).
    predicted[2.0] = _prediction(0.01, 0.12, 0.15)
    assert _choose(tried, predicted, [], "cv-bound", 1.05, 0.05, 1.0) == (1.0, "limit-not-met")


def test_constrained_result_names_its_fallback(weak):
    _, _, scorer = weak
    c = optimize_constrained(scorer, 0.05).constraint
    assert c["fallback"] in (None, "no-unintended-cut", "limit-not-met")
    assert (c["fallback"] == "limit-not-met") == (not c["met"])
    if c["fallback"] is None:  # a clean choice is predicted to cut unintended movement
        assert c["predicted"]["unintended_change"] < 0


def test_stages_yield_step_by_step_for_reach(weak):
    _session, decoder, scorer = weak
    windows = ReachWindows(scorer)
    t, g = default_parameters(decoder.cued_)
    strong = np.full(3, 2.0)  # competition this strong holds DOF 1 back
    before = windows.reached(scorer.output(t, g, competition=strong))
    assert (before[1] < windows.required[1]).any()
    _, _, stages, peaks = ensure_reachable(scorer, windows, t, g, {"competition": strong},
                                           (0.5, 3.0))
    assert (peaks >= windows.required - 1e-6).all()
    assert stages["competition"][1] == 0.5  # halved twice, kept: not switched off (before: 0)
    latch = np.full(3, 3.0)  # a latch this tight holds it back too: widened, kept
    _, _, stages, peaks = ensure_reachable(
        scorer, windows, t, g, {"latch": latch, "competition": np.full(3, 0.5)}, (0.5, 3.0))
    assert (peaks >= windows.required - 1e-6).all()
    assert stages["latch"][1] == pytest.approx(3000.0) and stages["competition"][1] == 0.5


def test_nested_protocol_can_tune_on_the_decoders_own_training_trials(weak):
    session, decoder, scorer = weak
    tuned = tune_parameters(decoder, session, "nested", nested_tuning="training")
    direct = optimize_decoder(decoder, session, decoder.train_trials_)
    np.testing.assert_array_equal(tuned.thresholds, direct.thresholds)
    np.testing.assert_array_equal(tuned.gains, direct.gains)
    assert tuned.tuning_trials == sorted(decoder.train_trials_.tolist())
    assert not set(tuned.tuning_trials) & set(scorer.trials.tolist())  # test half untouched
    assert tuned.inner_split is None and tuned.reachable
    with pytest.raises(ValueError, match="nested_tuning"):
        tune_parameters(decoder, session, "nested", nested_tuning="test")


def test_every_proposal_reports_a_prediction(weak):
    session, decoder, scorer = weak
    plain = tune_parameters(decoder, session, "paper", intended_weight=0.7)
    assert plain.predicted is None  # not asked for: a study's sessions stay fast
    asked = tune_parameters(decoder, session, "paper", intended_weight=0.7, predict=True)
    assert asked.predicted == FoldPredictor(scorer).predict(0.7)
    constrained = tune_parameters(decoder, session, "paper", max_intended_increase=0.05)
    assert constrained.predicted == constrained.result.constraint["predicted"]


def test_api_optimise_result_has_predicted_and_measured(weak, tmp_path):
    from handtune.api import work

    session, decoder, _ = weak
    session_path, decoder_path = tmp_path / "s.npz", tmp_path / "d.json"
    session.save(session_path)
    decoder_path.write_text(decoder.to_json())
    t, g = default_parameters(decoder.cued_)
    out = work.optimize(lambda f, m: None, str(session_path), str(decoder_path), "per_dof",
                        "nested", 0, 1.0, 1.0, t.tolist(), g.tolist(), "pooled", [], 0.05,
                        None, "cv", "training")
    assert out["nested_tuning"] == "training" and out["constraint"]["criterion"] == "cv"
    p = out["predicted"]
    assert p == out["constraint"]["predicted"] and p["interval"][0] <= p["interval"][1]
    kf, after = out["before"]["kf"], out["after"]
    m = out["measured"]
    assert m["honest"] is True
    assert m["intended_change"] == pytest.approx(after["intended_rmse"] / kf["intended_rmse"] - 1)
    assert m["unintended_change"] == pytest.approx(
        after["unintended_rmse"] / kf["unintended_rmse"] - 1)
    assert m["intended_change"] == pytest.approx(out["constraint"]["intended_change_on_scored"])
    assert dataclasses.is_dataclass(tune_parameters(decoder, session, "paper"))
