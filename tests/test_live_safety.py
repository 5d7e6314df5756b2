"""Safety rules: a bad frame (non-finite, wrong length, implausible) holds the command, then
ramps to rest; bad frames that keep coming latch a fault until resumed; a silent source ramps
to rest; commands stay finite and in [-1, 1]; stopping leaves the hand at rest."""

from __future__ import annotations

import numpy as np

from handtune.live import Safety, SafetyConfig, Verdict
from live_support import Hook, ScriptedSource, plain, run_virtual, tiny_decoder


def test_verdicts_and_counts():
    s = Safety(3, 1 / 30)
    assert s.check(np.ones(3))[0] is Verdict.OK
    assert s.check(np.array([1.0, np.nan, 0.0]))[0] is Verdict.NONFINITE
    assert s.check(np.array([1.0, np.inf, 0.0]))[0] is Verdict.NONFINITE
    assert s.check(np.ones(4))[0] is Verdict.WRONG_LENGTH
    assert s.check(np.ones((3, 1)))[0] is Verdict.WRONG_LENGTH
    assert s.check(["a", "b", "c"])[0] is Verdict.NONFINITE
    verdicts = [s.check(None)[0] for _ in range(7)]
    assert verdicts == [Verdict.SILENT] * 5 + [Verdict.STALLED] * 2
    s.check(np.ones(3))
    assert s.check(None)[0] is Verdict.SILENT  # a frame ends the stall
    c = s.counts()
    assert (c.nonfinite_frames, c.wrong_length_frames, c.silent_ticks, c.stalls) == (3, 2, 8, 1)


def test_ramp_reaches_rest_in_half_a_second():
    s = Safety(1, 1 / 30, SafetyConfig(ramp_s=0.5))
    command = np.array([1.0, -0.5, 0.01])
    steps = 0
    while np.any(command):
        command = s.ramp(command)
        steps += 1
    assert steps == 15  # full deflection -> rest in 0.5 s at 30 Hz
    assert np.all(s.guard(np.array([np.nan, 2.0, -3.0])) == [0.0, 1.0, -1.0])
    assert s.counts().nonfinite_commands == 1


def test_a_bad_frame_holds_the_command_and_does_not_reach_the_filter():
    decoder, frame_for = tiny_decoder()
    frames = frame_for(np.array([[0.8, -0.5] if k < 40 else [0.3, 0.2] for k in range(60)]))
    bad = frames.copy()
    bad[30, 2] = np.nan
    loop, rec = run_virtual(decoder, ScriptedSource(6, lambda k: bad[k]), plain(), 60)
    r = rec.recording()
    assert np.all(np.isfinite(r.command)) and np.all(np.abs(r.command) <= 1)
    np.testing.assert_array_equal(r.output[30], [0, 0])
    np.testing.assert_array_equal(r.command[30], r.command[29])  # held, not dropped to rest
    np.testing.assert_array_equal(r.raw[30], r.raw[29])  # the filter held its state
    assert abs(r.command[29, 0]) > 0.5 and abs(r.command[31, 0]) > 0.5  # and goes on
    # After the bad frame the filter continues as if that frame had never come.
    expected = decoder.decode(np.delete(frames, 30, axis=0), gains=np.ones((2, 2)))
    np.testing.assert_allclose(r.raw[31:], expected[30:59], atol=1e-12)
    status = loop.status()
    assert status.faults.nonfinite_frames == 1 and status.fault is None


def test_wrong_length_frame_holds_the_command():
    decoder, frame_for = tiny_decoder()
    frame = frame_for([0.8, 0.0])
    _, rec = run_virtual(
        decoder, ScriptedSource(6, lambda k: frame[:4] if k == 20 else frame), plain(), 30
    )
    r = rec.recording()
    np.testing.assert_array_equal(r.command[20], r.command[19])
    assert r.command[19, 0] > 0.5 and r.command[21, 0] > 0.5


def _total_variation(command: np.ndarray) -> float:
    return float(np.abs(np.diff(command, axis=0)).sum())


def test_alternating_nan_and_good_frames_never_make_the_hand_oscillate():
    """Every other frame NaN for 3 s: the hand holds, then the loop latches a fault and ramps
    to rest; the command's total variation is no more than that of the good frames alone."""
    decoder, frame_for = tiny_decoder()
    frames = frame_for(np.array([[0.8, -0.5]] * 120))
    alternating = frames.copy()
    alternating[30::2, 0] = np.nan  # from 1 s on
    loop, rec = run_virtual(decoder, ScriptedSource(6, lambda k: alternating[k]), plain(), 120)
    _, clean = run_virtual(decoder, ScriptedSource(6, lambda k: frames[k]), plain(), 120)
    c, good = rec.recording().command, clean.recording().command
    # Once bad frames begin, the command moves no more than the good stream's own settling
    # plus one trip to rest: no swing between rest and the deflection.
    peak = np.abs(c[29:]).max(axis=0).sum()
    assert _total_variation(c[29:]) <= 2 * _total_variation(good[29:]) + peak + 1e-9
    assert np.all(np.abs(c[29:]) <= np.abs(good[29:]) + 1e-9)  # never beyond the good
    reversals = np.diff(np.sign(np.diff(c[29:, 0]).round(9)[np.diff(c[29:, 0]).round(9) != 0]))
    assert np.count_nonzero(reversals) <= 1
    status = loop.status()
    assert status.state == "stopped" and status.fault is not None
    assert "of the last 30 ticks" in status.fault and status.faults.faults == 1
    np.testing.assert_array_equal(c[-1], [0, 0])


def test_garbage_values_are_implausible_and_bring_the_hand_to_rest():
    """Frames of 3e38 on every channel (finite but absurd) are faults: held for 3 ticks, then
    a ramp to rest that takes at most 0.5 s from full deflection."""
    decoder, frame_for = tiny_decoder()
    assert decoder.input_range_.shape == (6, 2)
    frame = frame_for([0.9, -0.7])
    garbage = np.full(6, 3e38)
    loop, rec = run_virtual(decoder, ScriptedSource(6, lambda k: frame if k < 40 else garbage),
                            plain(), 80)
    c = rec.recording().command
    for k in range(40, 43):
        np.testing.assert_array_equal(c[k], c[39])  # hold
    at_rest = 40 + int(np.argmax(np.all(c[40:] == 0, axis=1)))
    assert np.all(c[at_rest:] == 0)
    assert (at_rest - 40) / 30 <= 3 / 30 + 0.5 + 1e-9
    faults = loop.status().faults
    assert faults.implausible_frames == 40 and faults.nonfinite_frames == 0
    assert loop.status().fault is not None and "implausible" in loop.status().fault


def test_plausible_range_is_the_training_range_widened_by_its_span():
    from handtune.live.safety import plausible_bounds

    lo, hi = plausible_bounds(np.array([[0.0, 1.0], [-2.0, 2.0]]), 1.0)
    np.testing.assert_array_equal(lo, [-1.0, -6.0])
    np.testing.assert_array_equal(hi, [2.0, 6.0])
    s = Safety(2, 1 / 30, watched=np.array([1]), input_range=np.array([[-2.0, 2.0]]))
    assert s.check(np.array([1e6, 5.9]))[0] is Verdict.OK  # channel 0 is not read
    assert s.check(np.array([0.0, 6.1]))[0] is Verdict.IMPLAUSIBLE
    assert s.counts().implausible_frames == 1


def test_a_latched_fault_holds_rest_until_resumed_then_ramps_back():
    decoder, frame_for = tiny_decoder()
    frame = frame_for([0.9, 0.0])
    holder = {}

    def script(k):
        return np.full(6, np.nan) if 20 <= k < 30 else frame

    def resume_at_70(tick):
        if tick.seq == 70:
            assert holder["loop"].resume()

    from handtune.live import LiveLoop, Recorder, VirtualClock

    rec = Recorder()
    loop = LiveLoop(decoder, ScriptedSource(6, script), plain(),
                    sinks=[rec, Hook(resume_at_70)], clock=VirtualClock())
    holder["loop"] = loop
    assert not loop.resume()  # no fault to clear yet
    loop.run(max_ticks=120)
    c = rec.recording().command
    np.testing.assert_array_equal(c[45:70], 0.0)  # good frames again, but the hand rests
    step = 1 / 15
    rising = c[71:, 0]
    assert np.all(np.diff(rising[: int(0.85 / step)]) <= step + 1e-12)  # ramps, no jump
    assert rising[-1] > 0.8 and loop.status().fault is None
    assert loop.status().faults.faults == 1


def test_stalled_source_ramps_every_command_to_rest_and_stays_there():
    decoder, frame_for = tiny_decoder()
    frame = frame_for([0.9, -0.7])
    loop, rec = run_virtual(
        decoder, ScriptedSource(6, lambda k: frame if k < 40 else None), plain(), 80
    )
    c = rec.recording().command
    held = c[39]
    assert held[0] > 0.8 and held[1] < -0.6
    for k in range(40, 45):  # up to 5 silent ticks: the hand holds still
        np.testing.assert_array_equal(c[k], held)
    step = 1 / 15  # full range in 0.5 s at 30 Hz
    for k in range(45, 80):
        left = np.abs(c[k - 1]) - step
        expected = np.sign(c[k - 1]) * np.where(left > 1e-9, left, 0)
        np.testing.assert_allclose(c[k], expected, atol=1e-12)
    np.testing.assert_array_equal(c[60:], 0.0)
    faults = loop.status().faults
    assert faults.stalls == 1 and faults.silent_ticks == 40


def test_source_errors_count_as_silence():
    decoder, frame_for = tiny_decoder()
    frame = frame_for([0.9, 0.0])

    def flaky(k):
        if k >= 10:
            raise ConnectionError("sender gone")
        return frame

    loop, rec = run_virtual(decoder, ScriptedSource(6, flaky), plain(), 40)
    assert loop.status().faults.source_errors == 30
    np.testing.assert_array_equal(rec.recording().command[-1], [0, 0])


def test_stop_ramps_to_rest_then_ends():
    decoder, frame_for = tiny_decoder()
    frame = frame_for([0.9, -0.9])
    holder = {}

    def stop_at_30(tick):
        if tick.seq == 30:
            holder["loop"].stop()

    from handtune.live import LiveLoop, Recorder, VirtualClock

    rec = Recorder()
    source = ScriptedSource(6, lambda k: frame)
    loop = LiveLoop(decoder, source, plain(), sinks=[rec, Hook(stop_at_30)], clock=VirtualClock())
    holder["loop"] = loop
    loop.run(max_ticks=1000)
    c = rec.recording().command
    assert len(c) < 60  # ended after the ramp
    np.testing.assert_array_equal(c[-1], [0, 0])
    assert np.all(np.diff(np.abs(c[30:, 0])) <= 0)  # monotone to rest
    assert loop.status().state == "stopped" and source.closed == 1
