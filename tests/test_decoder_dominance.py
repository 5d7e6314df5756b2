"""DOF dominance, the soft winner-take-most stage (handtune.decoder.stages.dominance; issue
25): the formula by hand, off exactly at p = 0, the leader untouched, one tick equal to its
row of a batch, the parameter checks, its place in the chain (before the latch, its JSON key
last) and one live tick of the loop equal to the batch form."""

from __future__ import annotations

import numpy as np
import pytest

from handtune.decoder import modify
from handtune.decoder import stages as registry
from handtune.decoder.stages.dominance import DOMINANCE_MAX, STAGE, dominate
from handtune.live import LiveParams
from handtune.live.stages import OutputStages


def test_each_output_is_scaled_by_its_share_of_the_leaders_to_the_power_p():
    y = np.array([[0.8, -0.4, 0.2, 0.0]])
    out = dominate(y, np.array([2.0, 2.0, 1.0, 8.0]))
    np.testing.assert_allclose(out, [[0.8, -0.4 * 0.5 ** 2, 0.2 * 0.25, 0.0]], rtol=1e-15)


def test_off_where_p_is_0_and_when_every_output_is_0():
    rng = np.random.default_rng(0)
    y = rng.uniform(-1, 1, size=(50, 4))
    np.testing.assert_array_equal(dominate(y, None), y)
    np.testing.assert_array_equal(dominate(y, np.zeros(4)), y)
    out = dominate(y, np.array([0.0, 3.0, 0.0, 3.0]))
    np.testing.assert_array_equal(out[:, [0, 2]], y[:, [0, 2]])  # bit for bit
    np.testing.assert_array_equal(dominate(np.zeros((3, 4)), np.full(4, 5.0)), 0.0)


def test_the_leader_passes_and_no_output_grows_or_changes_sign():
    rng = np.random.default_rng(1)
    y = rng.uniform(-1, 1, size=(200, 5))
    out = dominate(y, np.full(5, 6.0))
    lead = np.argmax(np.abs(y), axis=1)
    rows = np.arange(len(y))
    np.testing.assert_array_equal(out[rows, lead], y[rows, lead])
    assert np.all(np.abs(out) <= np.abs(y)) and np.all(out * y >= 0)


def test_one_tick_is_its_row_of_the_batch():
    rng = np.random.default_rng(2)
    y = rng.uniform(-1, 1, size=(20, 6))
    p = np.array([1.0, 4.0, 0.0, 32.0, 2.5, 8.0])
    batch = dominate(y, p)
    for t in range(len(y)):
        np.testing.assert_array_equal(dominate(y[t], p), batch[t])


def test_parameters_are_checked():
    assert STAGE.default == 0.0 and STAGE.maximum == DOMINANCE_MAX == 32.0
    assert STAGE.parse(2.5) == 2.5 and STAGE.parse(0) == 0.0
    for bad in (-1.0, DOMINANCE_MAX + 1, float("nan"), None, "2"):
        with pytest.raises(ValueError):
            STAGE.parse(bad)
    STAGE.check_array(np.array([0.0, 1.0, DOMINANCE_MAX]))
    with pytest.raises(ValueError, match="dominance"):
        STAGE.check_array(np.array([0.0, -1.0, 2.0]))
    with pytest.raises(ValueError, match="expected 3 values"):
        dominate(np.zeros((2, 3)), np.ones(2))


def test_it_acts_before_the_latch_its_json_key_after_the_others():
    assert registry.names()[-2:] == ("dominance", "gate") and registry.BUILTIN[-2] == "dominance"
    assert registry.names()[:5] == ("latch", "competition", "leak", "lock", "link")
    output = [s.name for s in registry.stages("output")]
    assert output.index("gate") < output.index("dominance") < output.index("latch")
    assert [s.name for s in registry.tunable()] == ["competition", "gate", "dominance", "latch"]
    assert registry.tunable_names() == ("latch", "competition", "dominance", "gate")


def _stream(d: int = 4, t: int = 60):
    rng = np.random.default_rng(5)
    states = np.cumsum(rng.normal(0, 0.15, size=(t, d)), axis=0).clip(-1.2, 1.2)
    thresholds, gains = np.full((d, 2), 0.1), np.ones((d, 2))
    return states, thresholds, gains


def test_off_it_changes_no_other_stages_numbers():
    states, thresholds, gains = _stream()
    d = states.shape[1]
    arrays = {"latch": np.full(d, 30.0), "competition": np.full(d, 0.3)}
    with_off = {**arrays, "dominance": np.zeros(d)}
    np.testing.assert_array_equal(registry.staged_output(states, thresholds, gains, with_off),
                                  registry.staged_output(states, thresholds, gains, arrays))


@pytest.mark.parametrize("others", [False, True])
def test_a_live_tick_equals_the_batch_form(others):
    states, thresholds, gains = _stream()
    d = states.shape[1]
    arrays = {"dominance": np.array([4.0, 0.0, 8.0, 1.5])}
    if others:  # with the stages around it: competition before, the latch after
        arrays.update(latch=np.array([30.0, np.nan, 5.0, 100.0]), competition=np.full(d, 0.3))
    params = LiveParams.build(thresholds, gains, stages=arrays)
    assert params.staged and params.dominance.tolist() == arrays["dominance"].tolist()
    loop = OutputStages(d)
    command = np.zeros(d)
    ticks = []
    for state in states:
        output, command = loop.step(state, command, params, 1 / 30)
        ticks.append(output)
    batch = registry.staged_output(states, thresholds, gains, arrays)
    np.testing.assert_allclose(np.array(ticks), batch, rtol=0, atol=1e-15)
    if not others:
        np.testing.assert_array_equal(
            batch, dominate(modify(states, thresholds, gains), arrays["dominance"]))
    with pytest.raises(ValueError, match="dominance"):
        LiveParams.build(thresholds, gains, stages={"dominance": np.full(d, 40.0)})
