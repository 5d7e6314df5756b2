"""The simulated participant online (handtune.simulate.behaviour, docs/simulator.md): reaction
delay, the planned movement and its integral correction, the dead zone overcome, the learned
gain, holding with the plain Kalman filter, determinism and cost."""

from __future__ import annotations

import time

import numpy as np
import pytest

from handtune.decoder import modify
from handtune.simulate import Participant
from handtune.simulate.behaviour import ONLINE_BEHAVIOURS, Behaviour, Controller

RATE = 30.0
# A deterministic participant: no decision-time jitter, effort noise or co-activation.
QUIET = Behaviour().replace(decision_s=(0.0, 0.0), drift_sd=0.0, motor_sd=0.0, tremor_sd=0.0,
                            spill_sd=0.0)


def toy_loop(controller: Controller, targets: np.ndarray, *, k: float = 1.0,
             threshold: float = 0.0, gain: float = 1.0, tau: float = 12.0):
    """Drive a controller with a toy hand: a first-order lag (tau ticks; 0.4 s, about a
    decoder's) of k times the intent, modified by a threshold and a gain. Returns (commands,
    intents, efforts)."""
    n = targets.shape[1]
    thresholds, gains = np.full((n, 2), threshold), np.full((n, 2), gain)
    state, command = np.zeros(n), np.zeros(n)
    commands, intents, efforts = [], [], []
    for target in targets:
        intent = controller.step(target, command)
        state = state + (k * intent - state) / tau
        command = modify(state, thresholds, gains)
        commands.append(command)
        intents.append(intent.copy())
        efforts.append(controller.effort.copy())
    return np.array(commands), np.array(intents), np.array(efforts)


def trials(n_trials: int, n: int = 2, dof: int = 0, target: float = 0.5,
           rest: int = 30, hold: int = 210) -> np.ndarray:
    block = np.zeros((rest + hold, n))
    block[rest:, dof] = target
    return np.concatenate([block] * n_trials)


def controller(behaviour: Behaviour = QUIET, n: int = 2, reaction: int = 9, seed: int = 0):
    return Controller(behaviour, n, reaction, RATE, np.random.default_rng(seed))


# -- the controller on a toy hand ----------------------------------------------------------------
def test_reaction_delay_seen_in_the_intent_and_in_the_command():
    targets = trials(1)
    onsets = {}
    for reaction in (0, 6, 15):
        commands, intents, _ = toy_loop(controller(reaction=reaction), targets)
        # Nothing moves before the participant has seen the target: exactly `reaction` ticks.
        first = int(np.flatnonzero(intents[:, 0] != 0)[0])
        assert first == 30 + reaction
        onsets[reaction] = int(np.argmax(commands[:, 0] > 0.1))
    # Measured from the command, the delay grows by the reaction delay exactly.
    assert onsets[6] - onsets[0] == 6 and onsets[15] - onsets[0] == 15


def test_decision_time_adds_to_the_reaction_on_average():
    targets = trials(40, rest=30, hold=45)
    starts = np.flatnonzero(np.diff((targets[:, 0] != 0).astype(int)) == 1) + 1
    delays = {}
    for decision in ((0.0, 0.0), (0.2, 0.1)):
        _, intents, _ = toy_loop(controller(QUIET.replace(decision_s=decision), reaction=6),
                                 targets)
        delays[decision] = [int(np.flatnonzero(intents[s:s + 45, 0] > 0.05)[0])
                            for s in starts]
    quick, deciding = np.array(delays[(0.0, 0.0)]), np.array(delays[(0.2, 0.1)])
    assert np.all(quick == quick[0]) and quick[0] >= 6  # the reaction, then the first rise
    assert deciding.min() >= quick[0]
    assert np.mean(deciding - quick) == pytest.approx(0.2 * RATE, abs=1.0)  # + 0.2 s


def test_integral_correction_reaches_the_target_whatever_the_hand_gain():
    for k in (0.6, 1.0, 1.6):
        commands, _, efforts = toy_loop(controller(), trials(1), k=k)
        assert np.all(np.abs(commands[180:, 0] - 0.5) <= 0.05)  # the last 2 s in the window
        # ... and at the end near the participant's dead band (0.02) of the target (the
        # internal model's prediction converges more slowly when the gain is 0.6 of the
        # believed one: the model attributes part of the error to the effort in flight).
        assert abs(commands[-1, 0] - 0.5) <= QUIET.band + 0.01
        assert efforts[-1, 0] == pytest.approx(0.5 / k, rel=0.06)
        assert np.all(np.abs(commands[:, 1]) < 1e-12)  # the other DOF stays at rest


def test_a_dead_zone_is_overcome_by_a_harder_push():
    # Threshold 0.3: the hand shows nothing below an effort of 0.3 and needs 0.65 for 0.5.
    commands, _, efforts = toy_loop(controller(), trials(1), threshold=0.3)
    assert np.abs(commands[150:, 0] - 0.5).max() <= 0.05
    assert efforts[-1, 0] == pytest.approx(0.5 * 0.7 + 0.3, abs=0.03)
    # A dead zone wider than the planned effort (threshold 0.45, gain 0.8: nothing below
    # 0.56): the hand does not move at all at first; the participant pushes harder (x push)
    # and gets there sooner than without.
    reached = {}
    for push in (1.0, 3.0):
        b = QUIET.replace(push=push)
        commands, _, efforts = toy_loop(controller(b), trials(1), threshold=0.45, gain=0.8)
        assert np.all(commands[:60, 0] == 0.0)
        inside = np.flatnonzero(np.abs(commands[:, 0] - 0.5) <= 0.05)
        reached[push] = int(inside[0])
        assert np.abs(commands[-30:, 0] - 0.5).max() <= 0.05
        assert efforts[-1, 0] == pytest.approx((0.5 * 0.55 + 0.45) / 0.8, abs=0.03)
    assert reached[3.0] < reached[1.0] - 8


def test_a_learned_dead_zone_speeds_the_onset_through_a_threshold():
    # learn_onset (off as calibrated): the participant learns where the hand starts to move and
    # jumps across that dead zone; on a threshold hand the reach's first 1.5 s get closer to
    # the target than with the gain model alone, and no dead zone is believed without one.
    targets = trials(8)

    def onset_error(b: Behaviour, threshold: float) -> tuple[float, Controller]:
        c = controller(b)
        commands, _, _ = toy_loop(c, targets, threshold=threshold)
        starts = [i * 240 + 30 + 9 + 8 for i in range(4, 8)]  # after reaction and lag
        return float(np.mean([np.mean((commands[a:a + 45, 0] - 0.5) ** 2) for a in starts])), c

    plain, _ = onset_error(QUIET, 0.16)
    learned, c = onset_error(QUIET.replace(learn_onset=0.6), 0.16)
    assert learned < 0.6 * plain
    # The toy hand's dead zone is the threshold (0.16) and its slope beyond 1 / (1 - 0.16);
    # the other direction gets the generalised share only.
    assert c.onset[0, 0] == pytest.approx(0.16, abs=0.02)
    assert c.gain[0, 0] == pytest.approx(1 / 0.84, abs=0.05)
    assert c.onset[0, 1] < 0.7 * c.onset[0, 0]
    _, none = onset_error(QUIET.replace(learn_onset=0.6), 0.0)
    assert np.all(none.onset == 0.0)
    # Off, the participant is the calibrated one: the same intent tick for tick.
    a = toy_loop(controller(QUIET), targets, threshold=0.16)[1]
    b = toy_loop(controller(QUIET.replace(learn_onset=0.0, onset_floor=0.2)), targets,
                 threshold=0.16)[1]
    np.testing.assert_array_equal(a, b)


def test_the_gain_model_is_learned_from_what_the_hand_shows():
    # A hand twice as sensitive as expected: the first reach overshoots; a few trials later
    # the participant believes the gain and plans the right effort.
    c = controller()
    commands, _, _ = toy_loop(c, trials(4), k=2.0)
    assert c.gain[0, 0] == pytest.approx(2.0, rel=0.1)
    assert 1.0 < c.gain[0, 1] < c.gain[0, 0] - 0.5  # the other direction: generalised less
    hold = 210 + 30

    def overshoot(i: int) -> float:
        return float(commands[i * hold + 30: (i + 1) * hold, 0].max() - 0.5)

    assert overshoot(0) > 0.2 and overshoot(3) < 0.08


def test_proportional_behaviour_is_the_plain_loop():
    b = Behaviour.proportional(correction=0.5, integral=2.0)
    c = controller(b, reaction=0)
    target, command = np.array([0.5, 0.0]), np.array([0.2, 0.1])
    e = 2.0 / RATE * (target - command)
    np.testing.assert_allclose(c.step(target, command), target + 0.5 * (target - command) + e)


def test_unseen_co_activation_and_noise_come_from_the_behaviour_stream():
    b = Behaviour().replace(decision_s=(0.0, 0.0))
    a = toy_loop(controller(b, seed=4), trials(2))[1]
    again = toy_loop(controller(b, seed=4), trials(2))[1]
    other = toy_loop(controller(b, seed=5), trials(2))[1]
    np.testing.assert_array_equal(a, again)
    assert not np.array_equal(a, other)
    # The DOF the target does not move gets a co-activation of the order of spill_sd x effort.
    assert 0.0 < np.abs(a[100:240, 1]).mean() < 3 * b.spill_sd * 0.5


# -- the participant in the loop ---------------------------------------------------------------
@pytest.fixture(scope="module")
def trained():
    from handtune.decoder import Decoder
    from handtune.simulate import simulate_session

    session = simulate_session("amputee-emg", seed=3, trials=2, hold_s=3.0)
    return Decoder().fit(session), Participant.from_preset("amputee-emg", 3)


def run_task(decoder, participant, params: dict, *, labels=("index_flex+", "wrist_flex-",
             "thumb_abd+", "middle_flex-"), trials: int = 2, **source):
    from handtune.live import (
        LiveLoop,
        SimulatorSource,
        TaskConfig,
        TaskRun,
        VirtualClock,
        make_plan,
    )
    from handtune.simulate import MOVEMENTS_16

    movements = tuple((label, tuple(float(v) for v in d)) for label, d in MOVEMENTS_16
                      if label in labels)
    config = TaskConfig(movements=movements, trials=trials, conditions=tuple(params), seed=1)
    plan = make_plan(config, decoder.dof_names_, decoder.rate_hz_)
    run = TaskRun(plan, params)
    src = SimulatorSource(participant, decoder.dof_names_, seed=1, **source)
    loop = LiveLoop(decoder, src, next(iter(params.values())), sinks=[run], clock=VirtualClock(),
                    priority=None)
    loop.set_director(run)
    loop.run(max_ticks=plan.n_slots + 1)
    assert run.done.is_set()
    return plan, run


def hold_phase(plan, run):
    """Per trial: the intended DOFs' command and target over the hold's last 5 s."""
    for trial in plan.trials:
        a, b = trial["window"]
        moved = plan.target[a] != 0
        yield run.command[a + 60:b, moved], plan.target[a + 60:b, moved]


def test_participant_holds_near_the_target_with_the_plain_filter(trained):
    from handtune.live import LiveParams

    decoder, participant = trained
    plan, run = run_task(decoder, participant, {"kf": LiveParams.kalman(6)})
    shares, shares_2w, biases = [], [], []
    for command, target in hold_phase(plan, run):
        error = command - target
        shares.append(np.mean(np.abs(error) <= 0.05))
        shares_2w.append(np.mean(np.abs(error) <= 0.10))
        biases.append(np.mean(error * np.sign(target)))
    # The intended DOF is inside the ±5 % window ~30 % of the last 5 s (0.29 measured) and
    # inside ±10 % most of the time; no offset is left (the integral correction).
    assert np.mean(shares) >= 0.2
    assert np.mean(shares_2w) >= 0.5
    assert abs(np.mean(biases)) <= 0.03
    result = run.result()
    assert 6 <= result["lag_samples"] <= 30


def test_reaction_measured_from_the_task_matches_the_parameter(trained):
    from handtune.live import LiveParams

    decoder, participant = trained
    quiet = participant.online_behaviour().replace(decision_s=(0.0, 0.0))
    lags, onsets = {}, {}
    for reaction in (6, 15):
        plan, run = run_task(decoder, participant, {"kf": LiveParams.kalman(6)}, trials=1,
                             behaviour=quiet, reaction=reaction)
        lags[reaction] = run.result()["lag_samples"]
        found = []
        for trial in plan.trials:
            a, b = trial["window"]
            moved = np.flatnonzero(plan.target[a])[0]
            y = run.command[a:b, moved] * np.sign(plan.target[a, moved])
            found.append(int(np.argmax(y > 0.1)))
        onsets[reaction] = np.median(found)
    assert lags[15] - lags[6] == pytest.approx(9, abs=1)  # the task's cross-correlation lag
    assert onsets[15] - onsets[6] == pytest.approx(9, abs=2)  # the command's onset


def test_participant_overcomes_a_threshold_with_more_effort(trained):
    from handtune.live import LiveParams

    decoder, participant = trained
    n = len(decoder.dof_names_)
    params = {"kf": LiveParams.kalman(n),
              "t30": LiveParams.build(np.full((n, 2), 0.3), np.ones((n, 2)))}
    plan, run = run_task(decoder, participant, params, trials=2)
    biases: dict[str, list[float]] = {"kf": [], "t30": []}
    for trial, (command, target) in zip(plan.trials, hold_phase(plan, run)):
        error = command - target
        biases[trial["condition"]].append(float(np.mean(error * np.sign(target))))
    # With a 0.3 threshold (output 0 below 0.3, (x - 0.3) / 0.7 above) the filter state must
    # reach 0.65 for 0.5: the hand still gets to the target on average, as with the plain
    # filter, because the participant pushes through the dead zone.
    assert abs(np.mean(biases["t30"])) <= 0.04
    assert abs(np.mean(biases["kf"])) <= 0.04
    result = run.result()["conditions"]
    assert result["t30"]["unintended_rmse"] < 0.6 * result["kf"]["unintended_rmse"]


def test_simulator_source_uses_the_participants_behaviour(trained):
    from handtune.live import Feedback, SimulatorSource

    decoder, participant = trained
    src = SimulatorSource(participant, decoder.dof_names_)
    assert src.behaviour == participant.online_behaviour()
    assert src.behaviour.reaction_s == participant.lag_samples / participant.rate_hz
    assert src.reaction == participant.lag_samples
    assert src.behaviour == ONLINE_BEHAVIOURS["amputee-emg"].replace(
        reaction_s=participant.lag_samples / participant.rate_hz)
    tuned = SimulatorSource(participant, decoder.dof_names_, correction=0.2, integral=0.5)
    assert (tuned.correction, tuned.integral) == (0.2, 0.5)
    # One tick of the live simulator stays well under a millisecond (CPU time).
    src.open()
    target = np.zeros(6)
    target[2] = 0.5
    frames = []
    started = time.process_time()
    for k in range(300):
        frames.append(src.read(Feedback(seq=k, slot=k, t=k / 30, target=target,
                                        command=np.zeros(6))))
    per_tick = (time.process_time() - started) / 300
    assert per_tick < 1e-3
    assert all(f.shape == (participant.n_channels,) and np.all(np.isfinite(f)) for f in frames)


def test_stream_shares_of_the_slow_fluctuations():
    p = Participant.from_preset("amputee-emg", 1)
    intent = np.zeros((300, 6))
    intent[:, 2] = 0.5
    full = p.features(intent, seed=2)
    stream = p.stream(seed=2, wobble=1.0, involuntary=1.0)
    np.testing.assert_array_equal(np.array([stream.step(x) for x in intent]), full)
    steady = p.stream(seed=2, wobble=0.0)
    calm = np.array([steady.step(x) for x in intent])
    emg = slice(192, 224)
    assert calm[60:, emg].std(axis=0).mean() < 0.8 * full[60:, emg].std(axis=0).mean()
