"""Issue 25: a proposal never leaves a cued movement out of reach, parameters on a search
bound are reported with what they do, and the constrained search reports a cross-validated
prediction of its intended change. On a small hand-made session with one weakly encoded DOF,
where the optimiser before issue 25 set index_flex to t = (0.500, 0.496), g = (0.500, 0.865):
a dead zone the state never left."""

from __future__ import annotations

import numpy as np
import pytest

from handtune.evaluate import TrialScorer, fit_on_split, optimize_decoder, tune_parameters
from handtune.evaluate.constrained import optimize_constrained
from handtune.evaluate.generalise import FoldPredictor, trial_folds
from handtune.evaluate.reach import REACH_GAIN_MAX, ReachWindows, bound_report, reach_report
from handtune.params import GAIN_MAX
from handtune.session import DOF_NAMES, Session

WEAK = 2  # index_flex


def weak_session(strength: float = 0.03, seed: int = 1, reps: int = 4) -> Session:
    """Three DOFs, each direction cued ``reps`` times (ramp, hold at 1, ramp); DOF 2's
    features respond ``strength`` times as much as the others' (noise 0.4)."""
    rng = np.random.default_rng(seed)
    n_dofs, n_channels = 3, 24
    order = [(d, s) for d in range(n_dofs) for s in (1.0, -1.0) for _ in range(reps)]
    rng.shuffle(order)
    ramp, hold, rest = 21, 60, 45
    profile = np.concatenate([np.linspace(0, 1, ramp), np.ones(hold), np.linspace(1, 0, ramp)])
    n = rest + len(order) * (len(profile) + rest)
    kinematics = np.zeros((n, n_dofs))
    bounds, labels, t = [], [], rest
    for d, s in order:
        kinematics[t:t + len(profile), d] = s * profile
        bounds.append((t, t + len(profile)))
        labels.append(f"{DOF_NAMES[d]}{'+' if s > 0 else '-'}")
        t += len(profile) + rest
    drive = np.concatenate([np.maximum(kinematics, 0), np.maximum(-kinematics, 0)], axis=1)
    mixing = (np.abs(rng.normal(size=(2 * n_dofs, n_channels)))
              * (rng.random((2 * n_dofs, n_channels)) < 0.3)
              + 0.5 * np.abs(rng.normal(0, 0.3, (2 * n_dofs, n_channels))))
    mixing[[WEAK, WEAK + n_dofs]] *= strength
    features = 1.0 + drive @ mixing + 0.4 * rng.normal(size=(n, n_channels))
    return Session(features=features, kinematics=kinematics, rate_hz=30.0,
                   trial_bounds=np.asarray(bounds), channel_kinds=("emg",) * n_channels,
                   dof_names=DOF_NAMES[:n_dofs], trial_movements=tuple(labels))


@pytest.fixture(scope="module")
def weak():
    session = weak_session()
    decoder, _, test = fit_on_split(session, channels=24, seed=0)
    return session, decoder, TrialScorer(decoder, session, test)


def _peaks(scorer: TrialScorer, output: np.ndarray, d: int, sign: float) -> tuple[float, float]:
    """(peak output in the direction, median peak cue) over the decoder's training and the
    scored trials that cue DOF d that way: written out, independent of ReachWindows."""
    seen = np.union1d(scorer.decoder.train_trials_, scorer.trials)
    cue = scorer.aligned.kinematics[:, d]
    out_peaks, cue_peaks = [], []
    for a, b in scorer.aligned.trial_bounds[seen]:
        if np.max(sign * cue[a:b]) > 0:
            cue_peaks.append(np.max(sign * cue[a:b]))
            out_peaks.append(np.max(sign * output[a:b, d]))
    return float(max(out_peaks)), float(np.median(cue_peaks))


def test_the_old_proposal_is_found_unreachable_and_on_its_bound(weak):
    session, decoder, scorer = weak
    thresholds, gains = decoder.thresholds_.copy(), decoder.gains_.copy()
    thresholds[WEAK], gains[WEAK] = (0.5, 0.496), (0.5, 0.865)  # the old optimiser's
    output = scorer.output(thresholds, gains)
    peak, amplitude = _peaks(scorer, output, WEAK, 1.0)
    assert amplitude == 1.0 and peak < 0.5  # flexion can never get near its cue
    rows = reach_report(ReachWindows(scorer), output, decoder.cued_, thresholds, gains,
                        session.dof_names)
    flex = next(r for r in rows if r["dof"] == "index_flex" and r["direction"] == "pos")
    assert not flex["reachable"] and flex["peak_output"] == pytest.approx(max(peak, 0), abs=1e-4)
    assert flex["required"] == 0.95 and flex["dead_zone"] == 1.0  # t / g = 0.5 / 0.5
    bounds = bound_report(thresholds, gains, decoder.cued_, (0.0, 0.5), (0.5, 3.0),
                          session.dof_names, reach=rows)
    on = {(b["direction"], b["parameter"], b["bound"]) for b in bounds if b["dof"] == "index_flex"}
    assert on == {("pos", "threshold", "high"), ("pos", "gain", "low")}
    assert any("cannot be reached" in b["effect"] for b in bounds)


@pytest.mark.parametrize("stages", [(), ("latch", "competition")])
def test_every_cued_direction_reaches_its_cue(weak, stages):
    session, decoder, scorer = weak
    result = optimize_decoder(decoder, session, scorer.trials, stages=stages)
    assert result.reachable and len(result.reach) == 6
    output = scorer.output(result.thresholds, result.gains, stages=result.stage_arrays)
    for d in range(3):
        for sign in (1.0, -1.0):
            peak, amplitude = _peaks(scorer, output, d, sign)
            assert peak >= max(amplitude, 0.5) - 0.05 - 1e-6, (d, sign, peak)
    # The weak DOF needs a gain past the searched 3 in one direction: widened and reported.
    widened = [b for b in result.on_bounds if b["bound"] == "widened"]
    assert widened and all(3.0 < b["value"] <= REACH_GAIN_MAX for b in widened)
    assert result.to_dict()["reachable"] is True


def test_nested_proposal_reaches_on_the_refitted_decoder(weak):
    session, decoder, _ = weak
    tuned = tune_parameters(decoder, session, "nested", max_intended_increase=0.05)
    assert tuned.reachable and tuned.reach
    own = TrialScorer(decoder, session, decoder.train_trials_)
    output = own.output(tuned.thresholds, tuned.gains)
    for d in range(3):
        for sign in (1.0, -1.0):
            peak, amplitude = _peaks(own, output, d, sign)
            assert peak >= amplitude - 0.05 - 1e-6


def test_reach_gain_ceiling_is_the_parameter_models():
    assert REACH_GAIN_MAX == GAIN_MAX


def test_folds_are_by_trial_and_balanced_per_movement(weak):
    _, _, scorer = weak
    folds = trial_folds(scorer, 3, seed=0)
    labels = [scorer.aligned.movements()[i] for i in scorer.trials]
    assert sorted(np.bincount(folds)) == [4, 4, 4]  # 12 trials, 6 movements x 2
    for label in set(labels):  # a movement's 2 trials never share a fold
        members = folds[[m == label for m in labels]]
        assert len(set(members)) == len(members)


def test_constrained_result_reports_a_prediction_and_holds_it(weak):
    _, _, scorer = weak
    predictor = FoldPredictor(scorer)
    p = predictor.predict(1.0)
    assert p["folds"] == 3 and p["level"] == 0.8
    assert p["interval"][0] <= p["intended_change"] <= p["interval"][1]
    assert len(p["fold_changes"]) == 3
    result = optimize_constrained(scorer, 0.05)
    c = result.constraint
    assert c["criterion"] == "cv-bound" and c["predicted"] is not None
    if c["met"]:  # the weight chosen must keep the interval's upper end within the limit
        assert c["predicted"]["interval"][1] <= 0.05
        assert c["intended_change"] <= 0.05
    tuning = optimize_constrained(scorer, 0.05, criterion="tuning")
    assert tuning.constraint["predicted"] is not None  # reported, not required
    # Holding the prediction too can only ask for as much intended weight, or more.
    assert result.intended_weight >= tuning.intended_weight or not c["met"]
