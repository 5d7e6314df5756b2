"""The hand-matching task: counterbalanced blinded schedule, lag-aligned scoring, and a full
run with a simulated participant in virtual time."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from handtune.live import (
    LiveLoop,
    LiveParams,
    SimulatorSource,
    TaskConfig,
    TaskRun,
    VirtualClock,
    cross_lag,
    make_plan,
    score_task,
)
from handtune.live.task import latin_square
from handtune.simulate import MOVEMENTS_13, MOVEMENTS_16

DOFS = ("thumb_flex", "thumb_abd", "index_flex", "middle_flex", "wrist_flex", "wrist_pron")


def config(**changes):
    fields = {"movements": tuple((label, tuple(v)) for label, v in MOVEMENTS_16)}
    fields.update(changes)
    return TaskConfig(**fields)


def test_latin_squares_are_balanced():
    assert latin_square(2) == [[0, 1], [1, 0]]
    for n in (3, 4, 5):
        rows = latin_square(n)
        for row in rows:
            assert sorted(row) == list(range(n))
        follows = {pair: 0 for pair in itertools.permutations(range(n), 2)}
        for row in rows:
            for a, b in itertools.pairwise(row):
                follows[(a, b)] += 1
        assert len(set(follows.values())) == 1  # every ordered pair equally often


def test_plan_is_counterbalanced_and_randomised():
    plan = make_plan(config(), DOFS, 30.0)
    assert len(plan.trials) == 16 * 4 * 2
    order = plan.block_order
    assert len(order) == 8 and order[0] != order[1]
    assert order[:4] == (order[0], order[1], order[1], order[0])  # ABBA ...
    counts = {c: sum(t["condition"] == c for t in plan.trials) for c in ("kf", "current")}
    assert counts == {"kf": 64, "current": 64}
    block0 = [t["movement"] for t in plan.trials if t["block"] == 0]
    assert sorted(block0) == sorted(label for label, _ in MOVEMENTS_16)  # each once a block
    assert plan.n_slots == 128 * 8 * 30 + 30  # trials of 1 s rest + 7 s, then a 1 s tail
    a, b = plan.trials[0]["window"]
    assert b - a == 210 and np.count_nonzero(plan.target[a]) >= 1
    assert set(np.abs(plan.target[a][plan.target[a] != 0])) == {0.5}
    np.testing.assert_array_equal(plan.target[a - 30 : a], 0.0)  # rest before each trial
    other = make_plan(config(seed=1), DOFS, 30.0)
    assert [t["movement"] for t in other.trials] != [t["movement"] for t in plan.trials]
    again = make_plan(config(), DOFS, 30.0)
    np.testing.assert_array_equal(again.target, plan.target)


def test_plan_refuses_movements_the_decoder_lacks():
    with pytest.raises(ValueError, match="lacks"):
        make_plan(config(), DOFS[:2], 30.0)
    with pytest.raises(ValueError, match="conditions"):
        config(conditions=("kf", "kf"))


def test_cross_lag_finds_a_known_delay():
    rng = np.random.default_rng(0)
    target = np.repeat(rng.choice([-0.5, 0, 0.5], (40, 3)), 15, axis=0)
    command = np.zeros_like(target)
    command[12:] = target[:-12]
    assert cross_lag(command + 0.05 * rng.normal(size=command.shape), target, 30.0) == 12


def test_scores_of_a_perfect_late_follower():
    cfg = config(movements=tuple((label, tuple(v)) for label, v in MOVEMENTS_13[:3]), trials=2)
    plan = make_plan(cfg, DOFS, 30.0)
    command = np.zeros_like(plan.target)
    command[9:] = plan.target[:-9]  # follows exactly, 0.3 s late
    # Under "kf" the follower also wobbles an unintended DOF by 0.1 (as late as the rest).
    wobble = np.r_[np.zeros(9, bool), plan.condition[:-9] == 0]
    command[wobble, 5] += np.where(command[wobble, 5] == 0, 0.1, 0.0)
    result = score_task(plan, command)
    assert result["lag_samples"] == 9
    kf, current = result["conditions"]["kf"], result["conditions"]["current"]
    assert current["intended_rmse"] == pytest.approx(0.0, abs=1e-12)
    assert current["unintended_rmse"] == pytest.approx(0.0, abs=1e-12)
    assert current["hold_s"] == pytest.approx(7.0)
    assert kf["intended_rmse"] == pytest.approx(0.0, abs=1e-12)
    assert kf["unintended_rmse"] == pytest.approx(0.1 / 5)  # one of 5 unintended DOFs off
    assert kf["hold_s"] < 1 / 30 + 1e-9  # never all inside the ±0.05 window
    assert len(result["trials"]) == 12 and result["trials"][0]["window_s"][1] == 8.0


@pytest.fixture(scope="module")
def trained():
    from handtune.decoder import Decoder
    from handtune.evaluate import optimize_decoder
    from handtune.simulate import Participant, simulate_session

    session = simulate_session("amputee-emg", seed=3, trials=2, hold_s=3.0)
    decoder = Decoder().fit(session)
    # The paper's online protocol: one optimal threshold for all DOFs (sec. 3.5).
    optimal = optimize_decoder(decoder, session, mode="uniform")
    return decoder, optimal, Participant.from_preset("amputee-emg", 3)


def test_simulated_participant_holds_longer_with_optimised_thresholds(trained):
    decoder, optimal, participant = trained
    current = LiveParams.build(optimal.thresholds, optimal.gains)
    plan = make_plan(config(trials=1, seed=5), decoder.dof_names_, decoder.rate_hz_)
    run = TaskRun(plan, {"kf": LiveParams.kalman(6), "current": current})
    source = SimulatorSource(participant, decoder.dof_names_)
    loop = LiveLoop(decoder, source, current, sinks=[run], clock=VirtualClock())
    loop.set_director(run)
    loop.run(max_ticks=plan.n_slots + 1)
    assert run.done.is_set() and run.progress == 1.0
    assert not np.any(np.isnan(run.command))  # no slot was lost in virtual time
    result = run.result()
    kf, mkf = result["conditions"]["kf"], result["conditions"]["current"]
    assert kf["n_trials"] == mkf["n_trials"] == 16
    assert 6 <= result["lag_samples"] <= 30  # reaction + smoothing + filter, 0.2 - 1 s
    assert mkf["hold_s"] > 1.3 * kf["hold_s"]
    assert mkf["unintended_rmse"] < 0.5 * kf["unintended_rmse"]
    assert {t["condition"] for t in result["trials"]} == {"kf", "current"}
