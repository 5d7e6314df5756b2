"""The live loop: replay equals batch decoding, live parameter swaps, the deadline schedule,
the tick message."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest

from handtune.decoder import modify
from handtune.live import LiveLoop, LiveParams, Plan, Recorder, ReplaySource, Tick, VirtualClock
from live_support import Hook, ScriptedSource, plain, run_virtual, tiny_decoder


@pytest.fixture(scope="module")
def fitted():
    from handtune.decoder import Decoder
    from live_support import linear_session

    session, _ = linear_session()
    return Decoder(channels=5).fit(session), session


def test_replay_equals_batch_decoding_and_loops(fitted):
    decoder, session = fitted
    params = LiveParams.build(decoder.thresholds_, decoder.gains_)
    n = session.n_samples
    _, rec = run_virtual(decoder, ReplaySource.from_session(session), params, n + 10)
    r = rec.recording()
    np.testing.assert_allclose(r.raw[:n], decoder.decode(session.features), atol=1e-12)
    np.testing.assert_allclose(r.output[:n], decoder.predict(session.features), atol=1e-12)
    np.testing.assert_array_equal(r.command, r.output)  # position control
    np.testing.assert_array_equal(r.target[:n], session.kinematics)  # the recorded cue
    np.testing.assert_array_equal(r.target[n:], session.kinematics[:10])  # looping
    np.testing.assert_array_equal(r.seq, np.arange(n + 10))
    np.testing.assert_allclose(r.t, np.arange(n + 10) / 30.0)


def test_parameter_swap_changes_output_on_the_next_tick_raw_unchanged(fitted):
    decoder, session = fitted
    before = LiveParams.build(decoder.thresholds_, decoder.gains_)
    after = before.with_(thresholds=np.array([[0.5, 0.05], [0.3, 0.3]]))
    n, k = 300, 120
    holder = {}

    def swap(tick):
        if tick.seq == k - 1:  # as if the PATCH landed between tick k-1 and tick k
            holder["loop"].set_params(after)

    _, plain_rec = run_virtual(decoder, ReplaySource.from_session(session), before, n)
    rec = Recorder()
    loop = LiveLoop(decoder, ReplaySource.from_session(session), before,
                    sinks=[rec, Hook(swap)], clock=VirtualClock())
    holder["loop"] = loop
    loop.run(max_ticks=n)
    a, b = plain_rec.recording(), rec.recording()
    np.testing.assert_array_equal(b.raw, a.raw)  # the filter never noticed
    np.testing.assert_array_equal(b.seq, a.seq)  # no gap in the stream
    np.testing.assert_array_equal(b.output[:k], a.output[:k])
    np.testing.assert_allclose(b.output[k:], modify(a.raw[k:], after.thresholds, after.gains))
    assert np.any(b.output[k:] != a.output[k:])
    assert loop.params is after


def test_gain_swap_moves_the_state_bound(fitted):
    decoder, _ = fitted
    _, frame_for = tiny_decoder()
    frame = frame_for([0.95, 0.0])
    holder = {}
    doubled = plain().with_(gains=np.array([[2.0, 1.0], [1.0, 1.0]]))

    def swap(tick):
        if tick.seq == 59:
            holder["loop"].set_params(doubled)

    rec = Recorder()
    loop = LiveLoop(decoder, ScriptedSource(6, lambda k: frame), plain(),
                    sinks=[rec, Hook(swap)], clock=VirtualClock())
    holder["loop"] = loop
    loop.run(max_ticks=120)
    r = rec.recording()
    assert r.raw[59, 0] > 0.8
    assert np.all(r.raw[60:, 0] <= 0.5 + 1e-12)  # bound 1/g = 0.5 from the next tick on
    np.testing.assert_allclose(r.output[60:, 0], np.clip(2 * r.raw[60:, 0], -1, 1))


def test_params_must_match_the_decoder(fitted):
    decoder, _ = fitted
    loop = LiveLoop(decoder, ScriptedSource(6, lambda k: None), plain(), clock=VirtualClock())
    with pytest.raises(ValueError, match="expected 2 DOFs"):
        loop.set_params(LiveParams.kalman(3))
    with pytest.raises(ValueError, match="6"):
        LiveLoop(decoder, ScriptedSource(8, lambda k: None), plain())


def test_a_slow_tick_drops_the_missed_slots_and_keeps_the_schedule(fitted):
    decoder, _ = fitted
    clock = VirtualClock()

    def slow(tick):
        if tick.seq == 10:
            clock.advance(2.6 / 30)  # this tick overran by 2.6 periods

    rec = Recorder()
    loop = LiveLoop(decoder, ScriptedSource(6, lambda k: np.zeros(6)), plain(),
                    sinks=[rec, Hook(slow)], clock=clock)
    loop.run(max_ticks=20)
    r = rec.recording()
    stats = loop.status().stats
    assert stats.dropped == 2 and stats.ticks == 20
    np.testing.assert_array_equal(r.seq, np.arange(20))  # seq has no gap ...
    slots = np.round(r.t * 30).astype(int)
    np.testing.assert_array_equal(slots, [*range(11), *range(13, 22)])  # ... time does
    assert clock.now() == pytest.approx(21 / 30)  # still on the start + n * period grid


def test_director_sets_target_and_params(fitted):
    decoder, _ = fitted

    class Director:
        def plan(self, slot, seq):
            if seq >= 5:
                return None
            return Plan(np.array([0.5, -0.5]), plain().with_(thresholds=np.full((2, 2), 0.9)))

    loop = LiveLoop(decoder, ScriptedSource(6, lambda k: np.zeros(6)), plain(),
                    clock=VirtualClock())
    rec = Recorder()
    loop.add_sink(rec)
    loop.set_director(Director())
    loop.run(max_ticks=8)
    r = rec.recording()
    np.testing.assert_array_equal(r.target[:5], [[0.5, -0.5]] * 5)
    assert np.all(np.isnan(r.target[5:]))  # director finished: no target
    assert loop.director is None


def test_tick_message_is_well_formed():
    tick = Tick(t=1.0 / 3, seq=7, raw=np.array([0.1234567891, -0.2]), output=np.zeros(2),
                command=np.array([1.0, -1.0]), target=None)
    message = json.loads(tick.to_json())
    assert set(message) == {"t", "seq", "raw", "output", "command", "target"}
    assert message["seq"] == 7 and message["target"] is None
    assert message["raw"] == [0.123457, -0.2] and message["t"] == 0.333333
    with pytest.raises(ValueError):
        tick.command[0] = 0.0  # ticks are immutable snapshots


def test_real_time_thread_runs_and_stops_at_rest(fitted):
    decoder, _ = fitted
    _, frame_for = tiny_decoder()
    frame = frame_for([0.9, 0.0])
    rec = Recorder()
    loop = LiveLoop(decoder, ScriptedSource(6, lambda k: frame), plain(), sinks=[rec]).start()
    deadline = time.monotonic() + 10
    while loop.status().stats.ticks < 20 and time.monotonic() < deadline:
        time.sleep(0.05)
    assert loop.running
    loop.stop()
    status = loop.status()
    assert status.state == "stopped" and not loop.running
    c = rec.recording().command
    assert c[:, 0].max() > 0.8
    np.testing.assert_array_equal(c[-1], [0.0, 0.0])  # the hand was left at rest
    assert status.stats.cost_mean_ms is not None and status.stats.jitter_p99_ms is not None
