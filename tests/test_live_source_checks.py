"""The source checks of the monitor and the recordings (docs/design.md, "Source checks"): the
definitions on their own, then each attack on a real LSL outlet on loopback — a gap in the
sender's timestamps, non-finite samples, a stall, an outlet killed mid-trial and back at
another rate, one that never returns, a raw stream given as 30 Hz frames — and what the
recording keeps: never a frame a bad sample touched, the trial in progress thrown away, the
reason shown, resume refused while the source cannot be recorded from."""

from __future__ import annotations

import re
import time

import numpy as np
import pytest

from handtune.features import emg_features
from handtune.features.framing import FrameSchedule
from handtune.session import load_session
from handtune.signals.acquisition import Refusal, SignalService
from handtune.signals.recording import CuePlan, RecordingConfig
from handtune.signals.source_checks import (
    GAP_S,
    NO_DATA,
    STALL_S,
    SourceWatch,
    StreamWatch,
    check_frame_rate,
)
from recording_support import CueViewer, LockStepParticipant, wait_for

# one movement, two trials: units of 9 rest + 21 cue frames, a final rest of 9 (69 frames);
# a raw source's 30 warm-up frames first, so unit 1 starts at source frame 60
CONFIG = {"movements": ("thumb_flex+",), "trials": 2, "hold_s": 0.3, "rest_s": 0.3,
          "ramp_s": 0.2}
WARM, UNIT = 30, 30
K = WARM + UNIT + 15  # the attack's frame: in unit 1's cue (its rest is 9 frames)


def _record(svc, spec, tmp_path, **settings):
    out = {"session": str(tmp_path / "session.npz"), "raw": str(tmp_path / "raw.npz")}
    clock = settings.pop("clock", "real")
    config = RecordingConfig(**{**CONFIG, **settings})
    state = svc.record(spec, config, clock=clock, out=out, meta={"participant": "P"},
                       exclude=None, tmp_dir=str(tmp_path))
    return state["id"], out


def _until(svc, ident, states, timeout=120):
    assert wait_for(lambda: svc.recording(ident)["state"] in states, timeout, 0.02), \
        svc.recording(ident)
    return svc.recording(ident)


def _paused_by(svc, ident, check, timeout=30):
    def paused():
        reason = svc.recording(ident)["reason"]
        return reason is not None and reason["check"] == check
    assert wait_for(paused, timeout, 0.02), svc.recording(ident)
    return svc.recording(ident)


def _kept(out):
    session = load_session(out["session"])
    rec = session.meta["recording"]
    src = np.concatenate([np.arange(s, s + n) for _, s, n in rec["segments"]])
    return session, rec, src


def _send_until(participant, condition, timeout):
    """Send rest frames, 0.1 s at a time, until ``condition`` (a deadline, never a sleep)."""
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            return False
        participant.stream_free(seconds=0.1)
        wait_for(condition, 0.05)
    return True


def _participant(on_frame, seed=1):
    viewer = CueViewer()
    return viewer, LockStepParticipant(viewer, seed=seed, neural_rate_hz=None,
                                       on_frame=on_frame)


# -- the definitions ------------------------------------------------------------------------------
def test_stream_watch_finds_gaps_by_the_declared_rate_and_a_changed_effective_rate():
    watch = StreamWatch("x-emg", 2000.0, 4)
    ts = np.arange(1000) / 2000
    assert watch.timestamps(ts) == ([], [])
    # 0.5 s missing after sample 999: a jump of 0.5 + 1/2000 s is 1000 samples never sent
    gaps, problems = watch.timestamps(1000 / 2000 + 0.5 + np.arange(100) / 2000)
    assert gaps == [(0, 1000)] and watch.missing == 1000 and watch.gaps == 1
    assert [p.check for p in problems] == ["gap"] and "1000 samples" in problems[0].message
    # a jump of exactly GAP_S is not a gap; one just beyond it is
    last = watch.last_ts
    assert watch.timestamps(np.array([last + GAP_S]))[0] == []
    assert watch.timestamps(np.array([last + 2 * GAP_S + 0.0005]))[0] == [(0, 500)]
    # 2 s of samples at 1000 Hz by their timestamps: the effective rate is off, once
    t = watch.last_ts + 0.001 + np.arange(2100) / 1000
    problems = [p for chunk in np.array_split(t, 7) for p in watch.timestamps(chunk)[1]]
    assert [p.check for p in problems] == ["rate"]
    assert watch.effective_hz == pytest.approx(1000.0)
    assert "1000.0 samples/s" in watch.blocking()
    assert [p.check for p in watch.announce(1000.0, 6)] == ["rate", "channels"]
    assert watch.announce(1000.0, 6) == []  # once per change


def test_timestamps_that_go_back_are_a_clock_problem_not_a_rate():
    """The sender restarted or reset its clock: its timestamps jump back. Before, nothing was
    said and the effective rate mixed the two clocks."""
    watch = StreamWatch("x-emg", 2000.0, 4)
    watch.timestamps(100.0 + np.arange(4000) / 2000)
    gaps, problems = watch.timestamps(np.arange(4000) / 2000)  # 102 s -> 0 s
    assert gaps == [] and [p.check for p in problems] == ["clock"]
    assert "went back 101.999 s" in problems[0].message
    assert watch.timestamps(2.0 + np.arange(4000) / 2000) == ([], [])  # measured anew


def test_source_watch_stalls_after_stall_s_and_times_out():
    watch = SourceWatch("source lsl-raw")
    watch.restart(10.0)
    assert watch.observe(0, 10.0 + STALL_S - 0.01) is None
    stall = watch.observe(0, 10.0 + STALL_S)
    assert stall.check == "stall" and watch.stalled
    assert watch.observe(0, 12.5) is None  # once per stall
    assert watch.timed_out(14.9, 5.0) is None
    assert watch.timed_out(15.0, 5.0).startswith("timeout: no samples from source lsl-raw")
    assert watch.observe(3, 15.1) is None and not watch.stalled
    assert watch.quiet_s(15.6) == pytest.approx(0.5)


def test_frame_rate_and_timeout_limits_are_refused_with_their_names():
    check_frame_rate("frames", 30.0)
    with pytest.raises(ValueError, match="'emg-raw': nominal rate 2000 Hz.*'lsl-raw'"):
        check_frame_rate("emg-raw", 2000.0)
    with pytest.raises(ValueError, match="irregular"):
        check_frame_rate("events", 0.0)
    with pytest.raises(ValueError, match="source_timeout_s: expected 2 to 900 s, got 1"):
        RecordingConfig(source_timeout_s=1)


# -- attacks on a raw LSL outlet -------------------------------------------------------------------
def test_a_gap_pauses_at_the_first_frame_it_touches_and_no_filled_sample_is_kept(tmp_path):
    """The sender's timestamps jump 1 s at frame K (2000 samples at 2 kHz never came): the
    trial in progress is thrown away at source frame K, the recording pauses with the gap as
    its reason, and after resume every kept frame is clean."""
    box: dict = {}
    resume_at = K + 15  # source frame K + 45: past the fill (30 frames) and its window (8)

    def on_frame(k):
        if k == K:
            participant.t0 += 1.0
        if k == K + 5:
            box["paused"] = box["svc"].recording(box["id"])
        if k == resume_at:
            box["svc"].command(box["id"], "resume")

    viewer, participant = _participant(on_frame)
    svc = box["svc"] = SignalService(viewer)
    try:
        box["id"], out = _record(svc, participant.spec, tmp_path)
        participant.start()
        state = _until(svc, box["id"], ("saved", "failed", "cancelled"))
    finally:
        participant.stop()
        svc.shutdown()
    paused = box["paused"]
    assert paused["phase"] == "paused" and paused["reason"]["check"] == "gap"
    assert paused["reason"]["source_frame"] == K and paused["trials_done"] == 1
    assert "2000 samples" in paused["reason"]["message"]
    assert state["state"] == "saved", state
    session, rec, src = _kept(out)
    assert rec["discarded_frames"] == K - WARM - UNIT
    assert rec["segments"] == [[0, WARM, UNIT], [UNIT, resume_at + 30, UNIT + 9]]
    assert [i["check"] for i in rec["interruptions"]] == ["gap"]
    assert rec["streams"]["emg"]["lost_samples"] == 2000 and rec["streams"]["emg"]["gaps"] == 1
    # the kept features are the batch features of what came, the gap filled; none is bad
    sent = participant.sent["emg"]
    filled = np.concatenate(sent[:K] + [np.full((2000, sent[0].shape[1]), np.nan)] + sent[K:])
    features, bad = emg_features(filled, 2000.0, return_bad=True)
    assert np.array_equal(session.features, features[src])
    assert not bad[src].any() and bad[K : K + 38].all()
    assert np.isfinite(session.features).all()


def test_nonfinite_samples_pause_and_are_never_kept(tmp_path):
    box: dict = {}
    resume_at = K + 20  # the NaN frames K..K+9 and the 8 whose window reaches them are bad

    def on_frame(k):
        if k == K + 12:
            box["paused"] = box["svc"].recording(box["id"])
        if k == resume_at:
            box["svc"].command(box["id"], "resume")

    viewer, participant = _participant(on_frame, seed=2)
    participant.nan_frames = set(range(K, K + 10))
    svc = box["svc"] = SignalService(viewer)
    try:
        box["id"], out = _record(svc, participant.spec, tmp_path)
        participant.start()
        state = _until(svc, box["id"], ("saved", "failed", "cancelled"))
    finally:
        participant.stop()
        svc.shutdown()
    n_nan = sum(len(participant.sent["emg"][k]) for k in range(K, K + 10))
    reason = box["paused"]["reason"]
    assert reason["check"] == "nonfinite" and reason["source_frame"] == K
    # what had come when it paused: at least one sample of frame K, at most all the NaN ones
    # (how many of them the acquisition had pulled depends on the machine's load)
    counted = re.search(r"non-finite: (\d+) samples of stream", reason["message"])
    assert counted is not None and 1 <= int(counted.group(1)) <= n_nan, reason["message"]
    assert state["state"] == "saved", state
    session, rec, src = _kept(out)
    assert rec["segments"] == [[0, WARM, UNIT], [UNIT, resume_at, UNIT + 9]]
    assert rec["streams"]["emg"]["nonfinite_samples"] == n_nan
    features, bad = emg_features(participant.samples("emg"), 2000.0, return_bad=True)
    assert np.array_equal(session.features, features[src]) and not bad[src].any()
    assert bad[K : K + 18].all() and not bad[K + 18 :].any()


def test_a_stall_pauses_refuses_resume_until_samples_come_and_then_records(tmp_path):
    box: dict = {}

    def on_frame(k):
        svc, ident = box["svc"], box["id"]
        if k == K:  # the sender stalls here until the recording has noticed
            box["paused"] = _paused_by(svc, ident, "stall")
            box["status"] = svc.status()
            box["levels"] = svc.levels()
            with pytest.raises(Refusal, match="cannot resume: no samples") as refused:
                svc.command(ident, "resume")
            box["refused"] = refused.value.status
        if k == K + 10:
            svc.command(ident, "resume")

    viewer, participant = _participant(on_frame, seed=3)
    svc = box["svc"] = SignalService(viewer)
    try:
        box["id"], out = _record(svc, participant.spec, tmp_path)
        participant.start()
        state = _until(svc, box["id"], ("saved", "failed", "cancelled"))
    finally:
        participant.stop()
        svc.shutdown()
    paused, status = box["paused"], box["status"]
    assert paused["phase"] == "paused" and paused["trials_done"] == 1
    assert paused["discarded_frames"] == K - WARM - UNIT
    assert paused["resume_blocked"].startswith("no samples from the source")
    assert box["refused"] == 409
    # the monitor says so: no levels, the no_data flag on every channel
    assert status["no_data"] and status["last_sample_s"] >= STALL_S
    assert status["problem"]["check"] == "stall"
    assert all(c["level"] is None and c["flags"] == [NO_DATA] for c in status["channels"])
    assert box["levels"]["no_data"] and set(map(tuple, box["levels"]["flags"])) == {(NO_DATA,)}
    assert state["state"] == "saved", state
    session, rec, src = _kept(out)
    assert rec["segments"] == [[0, WARM, UNIT], [UNIT, K + 10, UNIT + 9]]
    assert [i["check"] for i in rec["interruptions"]] == ["stall"]
    features = emg_features(participant.samples("emg"), 2000.0)
    assert np.array_equal(session.features, features[src])


def test_a_source_that_never_returns_fails_after_source_timeout_s(tmp_path):
    box: dict = {}
    viewer, participant = _participant(lambda k: "stop" if k == K else None, seed=4)
    svc = SignalService(viewer)
    try:
        ident, _ = _record(svc, participant.spec, tmp_path, source_timeout_s=2.0)
        participant.start()
        box["paused"] = _paused_by(svc, ident, "stall")
        state = _until(svc, ident, ("saved", "failed", "cancelled"), 30)
        status = svc.status()
    finally:
        participant.stop()
        svc.shutdown()
    assert box["paused"]["state"] == "running"  # paused, not done, while it may return
    assert state["state"] == "failed"
    assert state["error"].startswith("timeout: no samples") and "source_timeout_s 2" in \
        state["error"]
    assert state["trials_done"] == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == []  # no session, raw or parts
    assert status["state"] == "running" and status["no_data"] and status["recording"] is None


def test_an_outlet_killed_mid_trial_and_back_at_another_rate_is_never_resumed(tmp_path):
    """The finding: the outlet killed, back later at 1 kHz instead of 2 kHz. The recording
    pauses (stall), the samples that come back are a gap and at another rate: resume is
    refused naming the rate, nothing is ever "done"."""
    box: dict = {}

    def on_frame(k):
        if k == K:
            participant.kill()
            return "stop"
        return None

    viewer, participant = _participant(on_frame, seed=5)
    svc = SignalService(viewer)
    try:
        ident, _ = _record(svc, participant.spec, tmp_path)
        participant.start()
        box["stall"] = _paused_by(svc, ident, "stall")
        participant.restart(emg_rate_hz=1000.0)
        # liblsl re-connects the inlet within a few seconds: send until samples come
        assert _send_until(participant, lambda: not svc.status()["no_data"], 30)
        participant.stream_free(seconds=2.5)
        box["rate"] = _paused_by(svc, ident, "rate")
        with pytest.raises(Refusal, match="cannot resume: .*1000") as refused:
            svc.command(ident, "resume")
        assert wait_for(lambda: svc.status()["streams"][0]["announced_rate_hz"] == 1000.0, 20)
        status = svc.status()
        cancelled = svc.command(ident, "cancel")
    finally:
        participant.stop()
        svc.shutdown()
    assert box["stall"]["trials_done"] == 1 and box["stall"]["discarded_frames"] == 15
    assert refused.value.status == 409 and box["rate"]["state"] == "running"
    assert box["rate"]["interruptions"] >= 2  # the stall, the gap, the rate
    emg = status["streams"][0]
    assert emg["rate_hz"] == 2000.0 and emg["gaps"] == 1 and emg["missing_samples"] > 0
    assert status["problem"]["check"] in ("rate", "gap")
    assert cancelled["state"] == "cancelled" and cancelled["trials_done"] == 1
    assert not (tmp_path / "session.npz").exists()


def test_kind_lsl_refuses_a_raw_stream_at_start(tmp_path):
    import pylsl

    name = f"emg-raw-{tmp_path.name[-8:]}"
    outlet = pylsl.StreamOutlet(pylsl.StreamInfo(name, name, 4, 2000.0, pylsl.cf_float32, name))
    svc = SignalService()
    spec = {"kind": "lsl", "name": name, "type": None, "timeout_s": 5.0}
    try:
        with pytest.raises(Refusal, match=f"'{name}': nominal rate 2000 Hz") as refused:
            _record(svc, spec, tmp_path)
        with pytest.raises(Refusal, match="'lsl-raw' source"):
            svc.start(spec)
    finally:
        svc.shutdown()
        del outlet
    assert refused.value.status == 422


# -- 30 Hz feature frames over LSL, and a replay --------------------------------------------------
def test_lsl_feature_frames_after_a_gap_are_not_kept(tmp_path):
    import pylsl

    name = f"frames-{tmp_path.name[-8:]}"
    outlet = pylsl.StreamOutlet(pylsl.StreamInfo(name, name, 4, 30.0, pylsl.cf_float32, name))
    rng = np.random.default_rng(0)
    frames = rng.uniform(1, 2, (120, 4)).astype(np.float32)
    t0 = pylsl.local_clock()
    stamps = t0 + np.arange(120) / 30 + np.where(np.arange(120) >= 20, 1.0, 0.0)
    svc = SignalService(CueViewer())
    try:
        ident, out = _record(svc, {"kind": "lsl", "name": name, "type": None, "timeout_s": 5},
                             tmp_path, trials=1)
        outlet.push_chunk(frames[:40], stamps[:40].tolist())  # frames 20.. come 1 s late
        paused = _paused_by(svc, ident, "gap")
        assert wait_for(lambda: svc.recording(ident)["source_frames"] == 40, 20)
        svc.command(ident, "resume")
        outlet.push_chunk(frames[40:], stamps[40:].tolist())
        state = _until(svc, ident, ("saved", "failed", "cancelled"))
    finally:
        svc.shutdown()
        del outlet
    assert paused["reason"]["source_frame"] == 20 and paused["discarded_frames"] == 20
    assert state["state"] == "saved", state
    session, rec, src = _kept(out)
    assert rec["segments"] == [[0, 40, 39]]
    assert np.array_equal(session.features, frames[src].astype(np.float64))


def test_a_virtual_replay_that_runs_out_fails_instead_of_waiting(tmp_path):
    from handtune.simulate import simulate_session

    stored = simulate_session("amputee-emg", 5, trials=1, hold_s=0.3, rest_s=0.3)
    path = tmp_path / "stored.npz"
    stored.save(path)
    svc = SignalService()
    spec = {"kind": "replay", "session": "ses-x", "session_path": str(path), "loop": False}
    longer = {"trials": 6, "hold_s": 5.0}
    assert CuePlan(RecordingConfig(**{**CONFIG, **longer})).total_frames > stored.n_samples
    ident, _ = _record(svc, spec, tmp_path, **longer, clock="virtual")
    state = _until(svc, ident, ("saved", "failed", "cancelled"), 60)
    svc.shutdown()
    assert state["state"] == "failed" and state["error"].startswith("stall: no samples")
    assert state["source_frames"] == stored.n_samples


def test_frame_schedule_numbers_the_tests_rely_on():
    """2000 samples are exactly 30 frames at 2 kHz (the gap test's frame shift)."""
    sched = FrameSchedule(2000.0)
    assert int(sched.end(K + 29)) - int(sched.end(K - 1)) == 2000


def test_a_sender_clock_a_day_ahead_fills_a_bounded_gap(tmp_path):
    """The sender's timestamps jump a day at frame K: the gap pauses the recording like any
    other, and its NaN fill is MAX_FILL_S long, not a day of samples (at 2 kHz and 8 channels
    a day's fill would be 5.5 GB); with one stream the recording then resumes and is kept."""
    from handtune.signals.lsl_inlets import MAX_FILL_S

    box: dict = {}

    def on_frame(k):
        if k == K:
            participant.t0 += 86400.0
        if k == K + 15:
            box["svc"].command(box["id"], "resume")

    viewer, participant = _participant(on_frame)
    svc = box["svc"] = SignalService(viewer)
    try:
        box["id"], out = _record(svc, participant.spec, tmp_path)
        participant.start()
        state = _until(svc, box["id"], ("saved", "failed", "cancelled"))
    finally:
        participant.stop()
        svc.shutdown()
    assert state["state"] == "saved", state
    session, rec, _ = _kept(out)
    assert [i["check"] for i in rec["interruptions"]] == ["gap"]
    assert rec["streams"]["emg"]["lost_samples"] == 86400 * 2000
    assert np.isfinite(session.features).all()
    # what the acquisition delivered: the samples sent and MAX_FILL_S of fill, not a day
    sent = sum(len(x) for x in participant.sent["emg"])
    assert rec["streams"]["emg"]["samples"] <= sent + MAX_FILL_S * 2000
