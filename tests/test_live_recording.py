"""Cued recordings in the live process's services (docs/design.md, "Signals and recording"):
a real LSL raw outlet on loopback fed by a simulated participant who follows the cue the hand
shows (closed loop), exact sample bookkeeping (the recorded features are those of the samples
sent, the cue is the one shown for each frame, the raw file gives the same features again),
redo, pause and cancel at exact frames, virtual-clock recordings of a simulator and a replay,
and the hand shared with the live loop."""

from __future__ import annotations

import json

import numpy as np
import pytest

from handtune.evaluate import evaluate_decoder, fit_on_split
from handtune.features import emg_features, neural_features, raw_to_session
from handtune.live.service import LiveError, LiveService
from handtune.live.tick import Feedback
from handtune.movements import DOF_NAMES
from handtune.session import load_session
from handtune.signals.acquisition import SignalService
from handtune.signals.recording import CuePlan, RecordingConfig, RecordingRun
from handtune.signals.sources import SimulatorSource
from handtune.simulate import Participant, cue_trajectory, simulate_session
from recording_support import CueViewer, LockStepParticipant, wait_for

pytest.importorskip("pylsl")


def _record(svc, spec, config, tmp_path, **kwargs):
    out = {"session": str(tmp_path / "session.npz"), "raw": str(tmp_path / "raw.npz")}
    state = svc.record(spec, config, clock=kwargs.pop("clock", "real"), out=out,
                       meta=kwargs.pop("meta", {"participant": "P"}),
                       exclude=kwargs.pop("exclude", None), tmp_dir=str(tmp_path), **kwargs)
    return state["id"], out


def _finish(svc, ident, timeout=600):
    # the whole state as text on failure (pytest shortens an object's repr in the message)
    assert wait_for(lambda: svc.recording(ident)["state"] in ("saved", "failed", "cancelled"),
                    timeout, 0.05), json.dumps(svc.recording(ident), default=str)
    return svc.recording(ident)


def _source_frames(session):
    return np.concatenate([np.arange(src, src + n)
                           for _, src, n in session.meta["recording"]["segments"]])


def _sent_features(participant, n_frames):
    """Batch features (handtune.features) of every sample the participant sent."""
    neural = neural_features(participant.samples("neural"), 30000.0)
    emg = emg_features(participant.samples("emg"), 2000.0)
    return np.concatenate([neural[:n_frames], emg[:n_frames]], axis=1)


def _kf(session):
    decoder, _, _ = fit_on_split(session)
    scores = evaluate_decoder(decoder, session, traces=False)["kf"]
    return scores["intended_rmse"], scores["unintended_rmse"]


# -- the plan -------------------------------------------------------------------------------------
def test_plan_played_through_is_the_simulators_cue():
    config = RecordingConfig(trials=2, hold_s=1.0, rest_s=1.0)
    run = RecordingRun(CuePlan(config), 3)
    while run.state == "running":
        run.push(np.zeros((1, 3)))
    session = run.session(channel_kinds=["emg"] * 3, channel_names=["a", "b", "c"], meta={})
    kinematics, bounds, labels = cue_trajectory(None, 2, 1.0, 1.0)
    np.testing.assert_allclose(session.kinematics, kinematics, rtol=0, atol=1e-12)
    assert np.array_equal(session.trial_bounds, bounds)
    assert session.trial_movements == labels
    assert run.segments() == [[0, 0, len(kinematics)]]


def test_interleaved_order_is_rounds_of_every_movement():
    config = RecordingConfig(movements=("thumb_flex+", "index_flex-"), trials=3,
                             order="interleaved")
    assert CuePlan(config).labels == ["thumb_flex+", "index_flex-"] * 3
    assert CuePlan(RecordingConfig(movements=("thumb_flex+", "index_flex-"), trials=2)).labels \
        == ["thumb_flex+", "thumb_flex+", "index_flex-", "index_flex-"]
    with pytest.raises(ValueError, match="movements\\[0\\]"):
        RecordingConfig(movements=("thumb_wiggle+",))


# -- the closed loop over LSL ---------------------------------------------------------------------
def test_closed_loop_lsl_recording_trains_like_an_offline_session(tmp_path):
    """The participant follows the hand; the session's KF errors are within 25 % of an
    offline simulated session of the same participant; features, cue and raw file exact.

    All 13 movements x 4 trials (2 train, 2 test each) with 0.3 s ramps, holds and rests:
    1,881 frames. Over participant seeds 1-40 the larger of the two relative differences had
    a median of 11 % and a 90th percentile of 21 %, 1 seed over 25 % (1 s holds and rests,
    5,334 frames: 14 %, 23 %, 2 seeds over 25 %). Seed 1: 11 % intended, 3 % unintended."""
    viewer = CueViewer()
    participant = LockStepParticipant(viewer, seed=1, neural_electrodes=4).start()
    svc = SignalService(viewer)
    config = RecordingConfig(trials=4, hold_s=0.3, rest_s=0.3, ramp_s=0.3)
    try:
        ident, out = _record(svc, participant.spec, config, tmp_path)
        state = _finish(svc, ident, 300)
    finally:
        participant.stop()
        svc.shutdown()
    assert state["state"] == "saved", state
    session = load_session(out["session"])
    plan = CuePlan(config)
    assert session.n_trials == plan.n_units == 52
    assert session.n_samples == plan.total_frames
    rec = session.meta["recording"]
    assert rec["warmup_frames"] == 30 and rec["discarded_frames"] == 0
    assert rec["segments"] == [[0, 30, plan.total_frames]]
    assert rec["cue_delay_frames"] == {"0": rec["source_frames"]}  # lock step: none late
    for kind in ("emg", "neural"):
        assert rec["streams"][kind]["skipped_for_alignment"] == 0
        assert rec["streams"][kind]["lost_samples"] == 0

    # the features are those of the samples sent, the cue the one shown, frame for frame
    src = _source_frames(session)
    sent = _sent_features(participant, rec["source_frames"])
    assert np.array_equal(session.features, sent[src])
    assert np.array_equal(session.kinematics, np.array(participant.seen)[src])
    # and the raw file gives them again
    assert session.meta["raw"]["kept"]
    again = raw_to_session(out["raw"])
    assert np.array_equal(again.features[src], session.features)
    assert np.array_equal(again.kinematics[src], session.kinematics)

    # the offline session has the same paradigm: the same cue, trial for trial
    offline_session = simulate_session("amputee-emg", 1, trials=config.trials,
                                       hold_s=config.hold_s, rest_s=config.rest_s,
                                       ramp_s=config.ramp_s)
    assert session.trial_movements == offline_session.trial_movements
    assert np.array_equal(session.trial_bounds, offline_session.trial_bounds)
    np.testing.assert_allclose(session.kinematics, offline_session.kinematics, rtol=0,
                               atol=1e-12)
    recorded = _kf(session)
    offline = _kf(offline_session)
    print(f"KF intended / unintended RMSE: recorded {recorded[0]:.4f} / {recorded[1]:.4f}, "
          f"offline {offline[0]:.4f} / {offline[1]:.4f}")
    for got, want in zip(recorded, offline):
        assert abs(got - want) <= 0.25 * want, (recorded, offline)


def test_redo_and_pause_at_exact_frames_keep_only_whole_trials(tmp_path):
    config = RecordingConfig(movements=("thumb_flex+", "index_flex-"), trials=2, hold_s=0.3,
                             rest_s=0.5, ramp_s=0.2)
    plan = CuePlan(config)  # units of 15 rest + 21 cue frames, a final 15
    svc_box: dict = {}
    warm = 30
    # frames of the source: unit u starts at warm + u * 36 when nothing is thrown away
    redo_at = warm + 36 + 20  # in unit 1's cue: unit 1 again, from its rest
    pause_at = warm + 36 + 20 + 36 + 36 + 5  # in unit 3's rest (units 1 again and 2 done)
    resume_at = pause_at + 10

    def on_frame(k):
        svc, ident = svc_box.get("svc"), svc_box.get("id")
        if svc is None:
            return
        for at, name in ((redo_at, "redo"), (pause_at, "pause"), (resume_at, "resume")):
            if k == at:
                svc.command(ident, name)

    viewer = CueViewer()
    participant = LockStepParticipant(viewer, seed=2, neural_electrodes=4, on_frame=on_frame)
    svc = SignalService(viewer)
    try:
        ident, out = _record(svc, participant.spec, config, tmp_path)
        svc_box.update(svc=svc, id=ident)
        participant.start()
        state = _finish(svc, ident, 300)
    finally:
        participant.stop()
        svc.shutdown()
    assert state["state"] == "saved", state
    assert state["redos"] == 1 and state["pauses"] == 1
    session = load_session(out["session"])
    assert session.n_trials == 4
    assert session.trial_movements == ("thumb_flex+", "thumb_flex+", "index_flex-", "index_flex-")
    assert session.n_samples == plan.total_frames
    rec = session.meta["recording"]
    # thrown away: 20 frames of unit 1, then 5 of unit 3's rest; 10 frames paused
    assert rec["discarded_frames"] == 20 + 5
    assert rec["paused_frames"] == 10
    assert rec["segments"] == [[0, warm, 36], [36, redo_at, 72], [108, resume_at, 51]]
    assert [e["event"] for e in rec["events"]] == ["redo", "pause", "resume"]
    src = _source_frames(session)
    n_sent = rec["source_frames"]
    sent = np.concatenate([neural_features(participant.samples("neural"), 30000.0)[:n_sent],
                           emg_features(participant.samples("emg"), 2000.0)[:n_sent]], axis=1)
    assert np.array_equal(session.features, sent[src])
    assert np.array_equal(session.kinematics, np.array(participant.seen)[src])
    # each kept trial's cue is whole: every window is the full ramp, hold and return
    for start, stop in session.trial_bounds:
        assert stop - start == plan.n_window
        assert np.allclose(np.abs(session.kinematics[start:stop]).max(axis=1), plan.profile)


def test_cancel_keeps_nothing(tmp_path):
    config = RecordingConfig(movements=("thumb_flex+",), trials=2, hold_s=0.3, rest_s=0.5)
    svc_box: dict = {}

    def on_frame(k):
        if k == 50 and svc_box:
            svc_box["state"] = svc_box["svc"].command(svc_box["id"], "cancel")

    viewer = CueViewer()
    participant = LockStepParticipant(viewer, seed=3, neural_electrodes=2, on_frame=on_frame)
    svc = SignalService(viewer)
    try:
        ident, _ = _record(svc, participant.spec, config, tmp_path)
        svc_box.update(svc=svc, id=ident)
        participant.start()
        assert wait_for(lambda: "state" in svc_box, 60)
        state = _finish(svc, ident, 30)
    finally:
        participant.stop()
        svc.shutdown()
    assert state["state"] == "cancelled"
    assert sorted(p.name for p in tmp_path.iterdir()) == []  # no session, raw or parts
    with pytest.raises(Exception, match="cancelled, not saved"):
        svc.recording_result(ident)


# -- virtual clock: a simulator and a replay -------------------------------------------------------
SIMULATOR = {"kind": "simulator", "preset": "amputee-emg", "seed": 4, "stream_seed": 0,
             "reaction_ticks": None, "correction": 0.3, "integral": 0.0}


def test_virtual_simulator_recording_keeps_what_the_simulator_sent(tmp_path):
    svc = SignalService()
    config = RecordingConfig(movements=("wrist_flex+", "wrist_flex-"), trials=2, hold_s=0.5,
                             rest_s=0.5)
    ident, out = _record(svc, SIMULATOR, config, tmp_path, clock="virtual",
                         exclude=["emg5", "neural7"])
    state = _finish(svc, ident, 120)
    assert state["state"] == "saved", state
    session = load_session(out["session"])
    assert session.meta["excluded_channels"] == ["emg5", "neural7"]
    names = list(session.channel_names)
    assert session.meta["excluded_columns"] == sorted([names.index("emg5"),
                                                       names.index("neural7")])
    assert session.meta["raw"] == {"kept": False,
                                   "reason": "the source gives features, not raw signals"}
    # The same simulated participant shown the same cue, frame by frame, gives the same frames
    # (mimicking it: the hand shows the cue).
    source = SimulatorSource(Participant.from_preset("amputee-emg", 4), DOF_NAMES, mimic=True)
    source.open()
    again = np.stack([source.read(Feedback(k, k, k / 30, cue, cue))
                      for k, cue in enumerate(session.kinematics)])
    assert np.array_equal(again, session.features)
    decoder, _, _ = fit_on_split(session, exclude=session.meta["excluded_columns"])
    assert not set(decoder.channels_) & set(session.meta["excluded_columns"])


def test_virtual_replay_recording_replays_frame_for_frame(tmp_path):
    stored = simulate_session("amputee-emg", 5, trials=1, hold_s=0.5, rest_s=0.5)
    path = tmp_path / "stored.npz"
    stored.save(path)
    svc = SignalService()
    config = RecordingConfig(movements=("thumb_flex+",), trials=1, hold_s=0.5, rest_s=0.5)
    spec = {"kind": "replay", "session": "ses-x", "session_path": str(path), "loop": True}
    ident, out = _record(svc, spec, config, tmp_path, clock="virtual")
    _finish(svc, ident, 60)
    session = load_session(out["session"])
    assert np.array_equal(session.features, stored.features[: session.n_samples])
    assert session.meta["recording"]["segments"] == [[0, 0, session.n_samples]]


def test_virtual_clock_is_refused_for_lsl(tmp_path):
    svc = SignalService()
    with pytest.raises(Exception, match="virtual"):
        _record(svc, {"kind": "lsl-raw", "name": None, "type": "x", "timeout_s": 0.1},
                RecordingConfig(), tmp_path, clock="virtual")


# -- the hand is the loop's or the recording's ----------------------------------------------------
def test_recording_and_live_loop_exclude_each_other(tmp_path, monkeypatch):
    service = LiveService(CueViewer())
    monkeypatch.setattr(LiveService, "running_decoder", property(lambda self: "dec-1"))
    with pytest.raises(LiveError, match="drives the hand") as refused:
        service.record_start(SIMULATOR, {"trials": 1}, clock="real",
                             out={"session": str(tmp_path / "s.npz")}, meta={}, exclude=None,
                             tmp_dir=str(tmp_path))
    assert refused.value.status == 409
    monkeypatch.setattr(LiveService, "running_decoder", property(lambda self: None))
    state = service.record_start(SIMULATOR, {"trials": 1, "hold_s": 5.0}, clock="real",
                                 out={"session": str(tmp_path / "s.npz"),
                                      "raw": str(tmp_path / "r.npz")},
                                 meta={}, exclude=None, tmp_dir=str(tmp_path))
    try:
        assert service.recording_busy() == state["id"]
        with pytest.raises(LiveError, match="shows its cue on the hand") as refused:
            service.start("dec-1", None, None, None)  # type: ignore[arg-type]
        assert refused.value.status == 409
        assert service.record_command(state["id"], "cancel")["state"] == "cancelled"
        assert service.recording_busy() is None
    finally:
        service.shutdown()
