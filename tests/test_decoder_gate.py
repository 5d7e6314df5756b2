"""The movement gate (handtune.decoder.gate and its stage, handtune.decoder.stages.gate;
issue 25): the formula by hand, off exactly at s = 0, the classifier fitted with the decoder
(classes, the directions each cues, an activity that follows the cued movement), one frame
at a time equal to the batch, kept in the decoder file and the signed unit, and a decoder
without one refused wherever the gate would need it."""

from __future__ import annotations

import json

import numpy as np
import pytest

from handtune.decoder import Decoder, modify
from handtune.decoder import stages as registry
from handtune.decoder.gate import REST, MovementGate, smoothing_weight
from handtune.decoder.stages.gate import GATE_MAX, gate
from handtune.evaluate import TrialScorer, fit_on_split
from handtune.evaluate.dof_search import optimize_parameters
from handtune.live import LiveParams
from handtune.live.stages import OutputStages
from test_evaluate_reach import weak_session


@pytest.fixture(scope="module")
def fitted():
    session = weak_session(strength=1.0, seed=3)
    decoder, _, test = fit_on_split(session, channels=24, seed=0)
    return session, decoder, test


def test_each_output_is_scaled_by_its_directions_belief_over_s_at_most_1():
    y = np.array([[0.8, -0.4, 0.2, 0.5]])
    activity = np.array([[[0.1, 0.9], [0.2, 0.05], [1.0, 0.0], [0.3, 0.3]]])
    out = gate(y, np.array([0.2, 0.1, 0.5, 0.0]), activity)
    # DOF 0 positive: 0.1 / 0.2; DOF 1 negative: 0.05 / 0.1; DOF 2 fully believed; 3 off
    np.testing.assert_allclose(out, [[0.8 * 0.5, -0.4 * 0.5, 0.2, 0.5]], rtol=1e-15)


def test_off_at_s_0_and_never_growing_or_changing_sign():
    rng = np.random.default_rng(0)
    y = rng.uniform(-1, 1, size=(100, 4))
    activity = rng.uniform(0, 1, size=(100, 4, 2))
    np.testing.assert_array_equal(gate(y, None, activity), y)
    np.testing.assert_array_equal(gate(y, np.zeros(4), activity), y)
    out = gate(y, np.array([0.0, 0.1, 0.0, GATE_MAX]), activity)
    np.testing.assert_array_equal(out[:, [0, 2]], y[:, [0, 2]])
    assert np.all(np.abs(out) <= np.abs(y)) and np.all(out * y >= 0)
    with pytest.raises(ValueError, match="activity"):
        gate(y, np.full(4, 0.5), activity[:, :3])


def test_the_gate_is_fitted_with_the_decoder_and_knows_which_movement_moves_what(fitted):
    session, decoder, test = fitted
    g = decoder.gate_
    movements = sorted(set(session.movements()))
    singles = [c for c in g.classes_ if " + " not in c]
    assert g.classes_[0] == REST and sorted(singles[1:]) == movements
    # and a combination class per pair of movements on different DOFs: 6 directions on 3
    # DOFs, 4 partners each
    pairs = [c for c in g.classes_ if " + " in c]
    assert len(pairs) == 6 * 4 // 2
    dofs = ["thumb_flex", "thumb_abd", "index_flex"]
    for name, cues in zip(g.classes_, g.involvement_):
        expected = np.zeros((3, 2), bool)
        for part in name.split(" + ") if name != REST else ():
            expected[dofs.index(part[:-1]), 0 if part.endswith("+") else 1] = True
        np.testing.assert_array_equal(cues, expected, err_msg=name)
    activity = decoder.activity(session.features)
    assert activity.shape == (session.n_samples, 3, 2)
    assert activity.min() >= 0 and activity.max() <= 1
    aligned = session.aligned(decoder.lag_)
    # On the test trials it never trained on: the cued direction's activity in the middle
    # of the hold is high, the other directions' low.
    cued, other = [], []
    for i in test:
        start, stop = aligned.trial_bounds[i]
        middle = slice(start + 40, stop - 40)
        label = aligned.movements()[i]
        d = ["thumb_flex", "thumb_abd", "index_flex"].index(label[:-1])
        j = 0 if label.endswith("+") else 1
        cued.append(activity[middle, d, j].mean())
        mask = np.ones((3, 2), bool)
        mask[d, j] = False
        other.append(activity[middle][:, mask].mean())
    assert np.median(cued) > 0.8 and np.median(other) < 0.05, (cued, other)


def test_a_combination_never_recorded_passes_on_both_dofs(fitted):
    session, decoder, test = fitted
    aligned = session.aligned(decoder.lag_)
    rest = decoder.baseline_
    holds = {}
    for i in test:
        start, stop = aligned.trial_bounds[i]
        holds.setdefault(aligned.movements()[i], []).append(
            session.features[start + 40:stop - 40])
    both = []  # thumb flexion and index extension at once: each one's activity superposed
    for a, b in zip(holds["thumb_flex+"], holds["index_flex-"]):
        n = min(len(a), len(b))
        both.append(a[:n] + np.maximum(b[:n] - rest, 0.0))
    frames = np.vstack([np.tile(rest, (30, 1)), *both])
    activity = decoder.activity(frames)[30 + 15:]  # after the smoothing has settled
    assert np.median(activity[:, 0, 0]) > 0.5 and np.median(activity[:, 2, 1]) > 0.5
    assert np.median(activity[:, 1].max(axis=1)) < 0.25  # thumb abduction stays held back
    alone = MovementGate(combinations=False).fit(
        *_training_samples(session, decoder), session.rate_hz)
    single = alone.activity(frames[:, decoder.channels_])[30 + 15:]
    # without the combination classes one of the two is held back
    assert min(np.median(single[:, 0, 0]), np.median(single[:, 2, 1])) < 0.5


def _training_samples(session, decoder):
    from handtune.decoder.model import gate_samples, training_samples

    aligned = session.aligned(decoder.lag_)
    index, _ = training_samples(aligned, decoder.train_trials_)
    return gate_samples(aligned, decoder.train_trials_, index, decoder.channels_)


def test_one_frame_at_a_time_equals_the_batch(fitted):
    session, decoder, _ = fitted
    batch = decoder.activity(session.features)
    stepper = decoder.stepper()
    ticks = []
    for frame in session.features[:400]:
        stepper.step(frame)
        ticks.append(stepper.inputs["activity"])
    np.testing.assert_allclose(np.array(ticks), batch[:400], rtol=0, atol=1e-12)
    stepper.reset()
    np.testing.assert_array_equal(stepper.inputs["activity"], 0.0)  # starts closed again


def test_the_smoothing_weight_is_one_time_constant_at_the_rate():
    assert smoothing_weight(0.0, 30.0) == 1.0
    alpha = smoothing_weight(0.3, 30.0)
    assert (1 - alpha) ** 9 == pytest.approx(np.exp(-1.0))


def test_the_decoder_file_keeps_the_gate_and_checks_it(fitted):
    session, decoder, _ = fitted
    data = json.loads(decoder.to_json())
    back = Decoder.from_dict(data)
    np.testing.assert_array_equal(back.activity(session.features[:300]),
                                  decoder.activity(session.features[:300]))
    for change, message in (
        (lambda g: g.update(scale=[0.0] * len(g["scale"])), "gate.scale"),
        (lambda g: g.update(weights=g["weights"][:-1]), "gate.weights"),
        (lambda g: g.update(classes=["rest"]), "gate.classes"),
        (lambda g: g.update(alpha=float("nan")), "gate.alpha"),
    ):
        broken = json.loads(decoder.to_json())
        change(broken["gate"])
        with pytest.raises(ValueError, match=message):
            Decoder.from_dict(broken)


def test_a_decoder_without_a_gate_refuses_it_everywhere(fitted):
    session, decoder, test = fitted
    data = json.loads(decoder.to_json())
    del data["gate"]  # a file older than the gate
    old = Decoder.from_dict(data)
    assert old.gate_ is None and old.activity(session.features) is None
    scorer = TrialScorer(old, session, test)
    on = {"gate": np.full(3, 0.1)}
    with pytest.raises(ValueError, match="no activity"):
        scorer.output(old.thresholds_, old.gains_, stages=on)
    result = optimize_parameters(scorer, stages=("gate",))  # nothing to tune: left off
    assert result.stage_arrays["gate"].tolist() == [0.0, 0.0, 0.0]
    from handtune.clock import VirtualClock
    from handtune.live import LiveLoop
    from handtune.signals.sources import ReplaySource

    params = LiveParams.build(old.thresholds_, old.gains_, stages=on)
    with pytest.raises(ValueError, match="gate: this decoder has no activity"):
        LiveLoop(old, ReplaySource(session.features), params, clock=VirtualClock())
    loop = LiveLoop(old, ReplaySource(session.features),
                    LiveParams.build(old.thresholds_, old.gains_), clock=VirtualClock())
    with pytest.raises(ValueError, match="no activity"):
        loop.set_params(params)


def test_a_live_tick_equals_the_batch_form(fitted):
    session, decoder, test = fitted
    d = 3
    thresholds, gains = np.full((d, 2), 0.1), np.full((d, 2), 1.2)
    arrays = {"gate": np.array([0.1, 0.0, 0.15]), "dominance": np.array([2.0, 0.0, 0.0]),
              "latch": np.array([30.0, np.nan, np.nan])}
    scorer = TrialScorer(decoder, session, test)
    batch = scorer.output(thresholds, gains, stages=arrays)
    params = LiveParams.build(thresholds, gains, stages=arrays)
    stepper, loop = decoder.stepper(), OutputStages(d)
    stepper.set_gains(gains)
    command, ticks = np.zeros(d), []
    for frame in session.features[:600]:
        state = stepper.step(frame)
        output, command = loop.step(state, command, params, 1 / 30, stepper.inputs)
        ticks.append(output)
    np.testing.assert_allclose(np.array(ticks), batch[:600], rtol=0, atol=1e-9)
    plain = modify(scorer.state(gains), thresholds, gains)
    assert np.abs(batch).sum() < np.abs(plain).sum()  # it did suppress something


def test_the_registry_describes_it():
    stage = registry.get("gate")
    assert stage.inputs == ("activity",) and stage.tuning is not None
    assert stage.describe()["max"] == GATE_MAX and stage.default == 0.0
    with pytest.raises(ValueError, match="gate"):
        LiveParams.build(np.full((2, 2), 0.1), np.ones((2, 2)),
                         stages={"gate": np.full(2, 0.5)})


def test_fit_needs_two_classes_and_a_valid_shrinkage():
    x = np.abs(np.random.default_rng(0).normal(size=(50, 3)))
    with pytest.raises(ValueError, match="two classes"):
        MovementGate().fit(x, [REST] * 50, np.zeros((50, 2)), 30.0)
    with pytest.raises(ValueError, match="shrinkage"):
        MovementGate(shrinkage=2.0).fit(x, [REST] * 25 + ["a"] * 25, np.zeros((50, 2)), 30.0)


def test_a_recording_of_many_movements_gets_no_pair_classes():
    rng = np.random.default_rng(1)
    names = [REST] + [f"m{i}" for i in range(40)]  # 40 directions on 20 DOFs: 760 pairs
    labels = np.repeat(names, 20)
    cues = np.zeros((len(labels), 20))
    for i in range(40):
        cues[labels == f"m{i}", i // 2] = 1.0 if i % 2 == 0 else -1.0
    x = np.abs(rng.normal(size=(len(labels), 6))) + 1.0
    gate = MovementGate().fit(x, labels, cues, 30.0)
    assert len(gate.classes_) == 41  # bounded: the recorded movements and rest only
    keep = np.isin(labels, [REST, "m0", "m1", "m2"])  # m0, m1 on DOF 0, m2 on DOF 1
    few = MovementGate().fit(x[keep], labels[keep], cues[keep], 30.0)
    assert [c for c in few.classes_ if " + " in c] == ["m0 + m2", "m1 + m2"]
