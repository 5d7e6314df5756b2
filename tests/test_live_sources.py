"""Sources: replay, the closed-loop simulated participant, and LSL on loopback."""

from __future__ import annotations

import time
import uuid

import numpy as np
import pytest

from handtune.decoder import modify
from handtune.live import (
    Feedback,
    LiveLoop,
    LslCommandOutlet,
    LslSource,
    Recorder,
    ReplaySource,
    SimulatorSource,
    SourceError,
    movement_programme,
)
from live_support import plain, tiny_decoder


def feedback(slot, target=None, command=(0.0, 0.0)):
    return Feedback(seq=slot, slot=slot, t=slot / 30, target=None if target is None else
                    np.asarray(target, float), command=np.asarray(command, float))


def test_replay_follows_the_slot_and_loops_or_falls_silent():
    features = np.arange(12.0).reshape(4, 3)
    looping = ReplaySource(features, np.zeros((4, 2)))
    np.testing.assert_array_equal(looping.read(feedback(5)), features[1])
    once = ReplaySource(features, loop=False)
    assert once.read(feedback(4)) is None and once.cue(1) is None
    with pytest.raises(ValueError, match="replay cue"):
        ReplaySource(features, np.zeros((3, 2)))


class EchoParticipant:
    """Stands in for handtune.simulate.Participant: the frame is the intent itself."""

    lag_samples = 3
    rate_hz = 30.0
    n_channels = 6

    def stream(self, seed=0):
        class Stream:
            def step(self, intent):
                return np.array(intent, dtype=float)

        return Stream()


def test_simulator_reacts_late_and_corrects_toward_the_target():
    source = SimulatorSource(EchoParticipant(), ["thumb_flex", "wrist_pron"], correction=0.5)
    source.open()
    target = [0.5, -0.5]
    frames = [source.read(feedback(k, target, command=[0.2, 0.0])) for k in range(6)]
    for k in range(3):  # target and hand seen 3 ticks late: still rest
        np.testing.assert_array_equal(frames[k], np.zeros(6))
    # intent = T + 0.5 (T - c) on the thumb_flex (index 0) and wrist_pron (5) channels
    np.testing.assert_allclose(frames[3], [0.5 + 0.5 * 0.3, 0, 0, 0, 0, -0.5 - 0.25])
    assert frames[5][1:5].tolist() == [0, 0, 0, 0]


def test_simulator_programme_gives_its_own_targets():
    from handtune.simulate import MOVEMENTS_16

    programme = movement_programme(MOVEMENTS_16[:2], hold_s=1.0, rest_s=0.5)
    assert programme.shape == (2 * 45, 6)
    source = SimulatorSource(EchoParticipant(), ["thumb_flex", "thumb_abd"], programme=programme)
    np.testing.assert_array_equal(source.cue(20), [0.5, 0.0])  # thumb_flex+ held at 0.5
    np.testing.assert_array_equal(source.cue(0), [0.0, 0.0])


def test_simulator_drives_a_real_participant():
    from handtune.simulate import Participant

    participant = Participant.from_preset("intact-semg", 2)
    source = SimulatorSource(participant, ["thumb_flex", "index_flex"])
    source.open()
    frame = source.read(feedback(0, [0.5, 0.0]))
    assert frame.shape == (participant.n_channels,) and np.all(np.isfinite(frame))


def test_lsl_source_refuses_a_missing_stream_or_a_wrong_channel_count():
    import pylsl

    with pytest.raises(ValueError, match="exactly one"):
        LslSource(5)
    with pytest.raises(SourceError, match="no LSL stream"):
        LslSource(5, name=f"absent-{uuid.uuid4().hex}", timeout_s=0.2).open()
    name = f"handtune-test-{uuid.uuid4().hex}"
    outlet = pylsl.StreamOutlet(pylsl.StreamInfo(name, "EMG", 3, 30, pylsl.cf_float32, name))
    with pytest.raises(SourceError, match="3 channels"):
        LslSource(5, name=name, timeout_s=2).open()
    del outlet


def _pull_all(inlet, into, seconds):
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        samples, _ = inlet.pull_chunk(timeout=0.05)
        into.extend(samples)


def _decoded(rec) -> int:
    """Frames the filter has stepped on so far (each changes the state)."""
    raw = np.array([t.raw for t in list(rec.ticks)])
    return 0 if len(raw) < 2 else int(np.sum(np.any(np.diff(raw, axis=0) != 0, axis=1)))


def test_lsl_loopback_features_in_commands_out():
    import pylsl

    decoder, frame_for = tiny_decoder()
    rng = np.random.default_rng(4)
    states = np.clip(np.cumsum(rng.normal(0, 0.1, (45, 2)), axis=0), -0.9, 0.9)
    frames = frame_for(states).astype(np.float32)
    tag = uuid.uuid4().hex
    feature_outlet = pylsl.StreamOutlet(
        pylsl.StreamInfo(f"features-{tag}", f"handtune-test-{tag}", 6, 30, pylsl.cf_float32, tag)
    )
    source = LslSource(6, stream_type=f"handtune-test-{tag}", timeout_s=5, max_backlog=1000)
    command_sink = LslCommandOutlet(decoder.dof_names_, 30.0, name=f"commands-{tag}",
                                    source_id=f"cmd-{tag}").open()
    rec = Recorder()
    loop = LiveLoop(decoder, source, plain(), sinks=[rec, command_sink])
    loop.open()
    found = pylsl.resolve_byprop("name", f"commands-{tag}", 1, 5.0)
    assert found, "the command outlet is not visible on loopback"
    command_inlet = pylsl.StreamInlet(found[0])
    command_inlet.open_stream(5.0)
    assert found[0].channel_count() == 2
    loop.start()
    received: list[list[float]] = []
    _pull_all(command_inlet, received, 0.3)  # the hand at rest before any frame
    feature_outlet.push_chunk(frames.tolist())
    deadline = time.monotonic() + 20  # 45 frames at one per tick: 1.5 s unless the host is busy
    while _decoded(rec) < len(frames) and time.monotonic() < deadline:
        _pull_all(command_inlet, received, 0.1)
    _pull_all(command_inlet, received, 0.2)
    loop.stop()
    _pull_all(command_inlet, received, 0.3)
    r = rec.recording()
    # Every frame stepped the filter once, in order (silent ticks in between hold the state).
    raw = r.raw[np.r_[True, np.any(np.diff(r.raw, axis=0) != 0, axis=1)]]
    raw = raw[np.any(raw != 0, axis=1)]
    expected = decoder.decode(frames.astype(np.float64), gains=np.ones((2, 2)))
    np.testing.assert_allclose(raw, expected, atol=1e-9)
    assert loop.status().faults.nonfinite_frames == 0
    # The commands read back over LSL are the loop's commands (float32 on the wire).
    received_arr = np.array(received)
    assert len(received_arr) >= len(frames)
    commands = r.command[np.any(r.command != 0, axis=1)]
    decoded = modify(expected, np.zeros((2, 2)), np.ones((2, 2)))
    for row in decoded:  # every decoded command arrived
        assert np.min(np.abs(received_arr - row).max(axis=1)) < 1e-6
    assert len(commands) >= len(frames)
    np.testing.assert_array_equal(received_arr[-1], [0.0, 0.0])  # stopped at rest
    del feature_outlet


def test_raw_streams_align_on_their_first_stamps_beyond_the_clock_corrections_noise():
    # Two raw streams of one sender: 10 ms apart, the earlier one's first 10 ms are skipped;
    # 1 ms apart (two inlets' clock corrections, estimated apart, differ so much under load)
    # they start together and no real sample is thrown away.
    from types import SimpleNamespace

    from handtune.signals.lsl_inlets import ALIGN_TOLERANCE_S, LslRawStreams

    def inlet(first_ts, rate_hz):
        return SimpleNamespace(first_ts=first_ts, skip=None,
                               stream=SimpleNamespace(rate_hz=rate_hz))

    streams = LslRawStreams(stream_type="x")
    for lead_s, skips in ((0.010, (0, 20)), (0.001, (0, 0)), (ALIGN_TOLERANCE_S, (0, 0)),
                          (0.0021, (0, 4)), (-0.010, (300, 0))):
        neural, emg = inlet(100.0 + lead_s, 30000.0), inlet(100.0, 2000.0)
        streams._inlets = [neural, emg]
        streams._align()
        assert (neural.skip, emg.skip) == skips, lead_s
