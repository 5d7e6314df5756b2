"""The signal monitor and the raw sources (docs/design.md, "Signals and recording"): flags on
synthetic signals and on a real LSL raw outlet (a flat, a clipped and a 50 Hz channel are
flagged, the clean ones are not), raw streams turned into the batch import's features sample
for sample, the raw traces, the exclude switches, and the live loop's ``lsl-raw`` source."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from handtune.decoder import Decoder
from handtune.features import emg_features, neural_features
from handtune.live.control import LiveParams
from handtune.live.service import LiveService
from handtune.movements import DOF_NAMES
from handtune.session import Session
from handtune.signals.acquisition import SignalService
from handtune.signals.monitor import Channel, SignalMonitor
from handtune.signals.raw_sources import LslRawSource, RawFrames, RawStream, raw_kind
from handtune.signals.sources import SourceError
from handtune.simulate import Participant, cue_trajectory
from handtune.simulate.raw_stream import CueFollower, RawParticipantStream
from recording_support import CueViewer, LockStepParticipant, wait_for


# -- the monitor on synthetic signals ----------------------------------------------------------
def _monitor(x: np.ndarray, rate: float, kind: str = "emg", chunk: int = 67) -> SignalMonitor:
    channels = [Channel(i, f"{kind}{i}", kind, 0, rate) for i in range(x.shape[1])]
    monitor = SignalMonitor(channels, [(rate, True)])
    for a in range(0, len(x), chunk):
        monitor.push(0, x[a : a + chunk].astype(np.float32))
    return monitor


def test_flat_clipped_and_mains_channels_are_flagged_and_clean_ones_are_not():
    rng = np.random.default_rng(0)
    rate = 2000.0
    t = np.arange(int(2.5 * rate)) / rate
    x = rng.standard_normal((len(t), 10)) * 5.0
    x[:, 1] = 4.0  # flat: a constant
    x[:, 2] = np.clip(x[:, 2], -6.0, 6.0)  # clipped at the rails
    x[:, 3] += 80.0 * np.sin(2 * np.pi * 50.0 * t + 0.4)  # 50 Hz hum
    x[:, 4] += 60.0 * np.sin(2 * np.pi * 60.0 * t) + 20 * np.sin(2 * np.pi * 180.0 * t)
    x[:, 5] *= 12.0  # broadband, far above the others
    x[:, 6] = 30.0 * np.sin(2 * np.pi * 37.0 * t)  # a pure sine at another frequency
    monitor = _monitor(x, rate)
    assert monitor.settled
    assert monitor.flags() == [[], ["flat"], ["saturated"], ["mains"], ["mains"], ["noisy"],
                               [], [], [], []]
    assert monitor.channel(3)["stats"]["mains_hz"] == 50.0
    assert monitor.channel(4)["stats"]["mains_hz"] == 60.0
    levels = monitor.levels()
    assert levels[1] == 0.0
    assert 4.5 < levels[0] < 5.5  # the RMS of the 5 uV noise


def test_flags_wait_for_a_full_second_and_levels_come_ten_times_a_second():
    rate = 1000.0
    x = np.random.default_rng(1).standard_normal((900, 4))
    x[:, 0] = 0.0
    monitor = _monitor(x, rate, chunk=33)
    assert monitor.bins == 9 and not monitor.settled
    assert monitor.flags() == [[], [], [], []]  # not judged yet
    monitor.push(0, np.zeros((100, 4), np.float32))
    assert monitor.bins == 10 and monitor.settled


def test_feature_frames_are_judged_without_mains():
    x = np.abs(np.random.default_rng(2).standard_normal((60, 6))) + 1.0
    x[:, 0] = 0.0  # a silent electrode's rate
    channels = [Channel(i, f"f{i}", "emg", 0, 30.0) for i in range(6)]
    monitor = SignalMonitor(channels, [(30.0, False)])
    monitor.push(0, x)
    assert monitor.flags()[0] == ["flat"] and monitor.flags()[1:] == [[]] * 5
    assert monitor.levels()[1] == pytest.approx(x[-30:, 1].mean(), abs=1e-4)  # the mean



def test_feature_frames_have_rules_of_their_own():
    rng = np.random.default_rng(3)
    t = 60
    rates = rng.poisson(3.0, (t, 8)) * (10 / 3)  # crossings per 300 ms as Hz: 0, 3.3, 6.7, ...
    rates[:, 0] = 0.0  # a silent electrode: legitimately 0
    rates[:, 1] = 10.0  # a steady unit: a constant rate
    rates[:, 2] = 60.0 + rng.poisson(1.0, t)  # hum crossing the threshold every cycle
    rates[:, 3] = np.where(np.arange(t) // 2 % 2, 20.0, 0.0)  # runs at the extremes: a count
    envelopes = 4.0 + rng.gamma(4.0, 0.05, (t, 10))  # MAV floors of about 4 uV
    envelopes[:, 0] = 0.0  # a dead electrode's MAV
    envelopes[:, 1] = 3.7  # a frozen feed: a constant envelope
    envelopes[:, 2] *= 12.0  # a poor contact: the floor far above the others
    envelopes[:, 3] *= 6.0  # a moving muscle's envelope: above its peers, not noise
    x = np.concatenate([rates, envelopes], axis=1)
    kinds = ["neural"] * 8 + ["emg"] * 10
    channels = [Channel(i, f"f{i}", k, 0, 30.0) for i, k in enumerate(kinds)]
    monitor = SignalMonitor(channels, [(30.0, False)])
    monitor.push(0, x)
    assert monitor.settled
    assert monitor.flags() == [[], [], ["noisy"], [], [], [], [], [],
                               ["flat"], ["flat"], ["noisy"], [], [], [], [], [], [], []]
    assert list(monitor.rules) == ["rate"] * 8 + ["envelope"] * 10
    # the same signals as raw ones keep the raw rules: the zero and the constant are flat,
    # the alternating channel sits at its extremes
    raw = SignalMonitor([Channel(i, f"r{i}", k, 0, 30.0) for i, k in enumerate(kinds)],
                        [(30.0, True)])
    raw.push(0, x)
    assert raw.flags()[0] == ["flat"] and raw.flags()[1] == ["flat"]
    assert "saturated" in raw.flags()[3]


@pytest.mark.parametrize("preset", ["amputee-emg", "amputee-neural", "intact-semg"])
def test_a_simulated_participant_at_rest_or_moving_is_not_flagged(preset):
    from handtune.signals.adapters import FrameAdapter

    for cued in (np.zeros(len(DOF_NAMES)), None):  # at rest, then going through the movements
        source = FrameAdapter({"kind": "simulator", "preset": preset, "seed": 0})
        source.open()
        monitor = SignalMonitor(source.channels, [(r, source.raw) for r in source.rates])
        worst, judged = 0, 0
        for _ in range(240):  # 8 s of frames
            if monitor.push(0, source.pull(0.0, cued)["frames"]) and monitor.settled:
                judged += 1
                worst = max(worst, sum(1 for f in monitor.flags() if f))
        assert judged == 71  # a second to settle, then ten judgements a second
        assert worst <= 0.02 * len(source.channels), (preset, cued is None, worst)

# -- a real LSL raw outlet -----------------------------------------------------------------------
def test_lsl_raw_monitor_flags_the_faulty_channels_only():
    pytest.importorskip("pylsl")
    viewer = CueViewer()
    faults = {"emg3": "flat", "emg7": "clipped", "emg12": "mains50"}
    participant = LockStepParticipant(viewer, seed=6, neural_electrodes=8, faults=faults)
    svc = SignalService(viewer)
    try:
        status = svc.start(participant.spec)
        assert status["state"] == "running"
        assert [s["kind"] for s in status["source"]["streams"]] == ["neural", "emg"]
        names = [c["name"] for c in status["channels"]]
        assert names == [f"neural{i}" for i in range(8)] + [f"emg{i}" for i in range(32)]
        assert status["n_features"] == 8 + 32 + 496
        participant.stream_free(seconds=1.6)
        assert wait_for(lambda: svc.status()["settled"] and svc.status()["streams"][1]["samples"]
                        >= 3000, 30)
        flags = {c["name"]: c["flags"] for c in svc.status()["channels"]}
        assert flags.pop("emg3") == ["flat"]
        assert flags.pop("emg7") == ["saturated"]
        assert flags.pop("emg12") == ["mains"]
        assert all(f == [] for f in flags.values()), {k: v for k, v in flags.items() if v}
        # the WebSocket's message: one level and one flag list per channel
        levels = svc.levels()
        assert len(levels["levels"]) == 40 and levels["flags"][8 + 3] == ["flat"]

        # raw traces: the last samples' envelope, exactly
        traces = svc.traces([8 + 5, 2], seconds=0.5, max_points=100)["traces"]
        emg = participant.samples("emg")[:, 5].astype(np.float64)
        n = svc.status()["streams"][1]["samples"]
        last = emg[n - 1000 : n].reshape(100, 10)  # 0.5 s at 2 kHz in 100 points
        assert traces[0]["name"] == "emg5" and traces[0]["step"] == 10
        np.testing.assert_allclose(traces[0]["hi"], last.max(axis=1), atol=1e-3)
        np.testing.assert_allclose(traces[0]["lo"], last.min(axis=1), atol=1e-3)
        assert traces[1]["kind"] == "neural" and traces[1]["rate_hz"] == 30000.0

        # the exclude switches
        status = svc.exclude(["emg3", "neural2"])
        assert [c["name"] for c in status["channels"] if c["excluded"]] == ["neural2", "emg3"]
        with pytest.raises(Exception, match="no channel 'emg99'"):
            svc.exclude(["emg99"])
        assert [c["name"] for c in svc.exclude(["neural2"], False)["channels"]
                if c["excluded"]] == ["emg3"]
    finally:
        participant.stop()
        svc.shutdown()


# -- raw streams -> features, sample for sample -----------------------------------------------------
@pytest.mark.parametrize("emg_rate", [500.0, 1111.0, 2000.0, 4000.0])
def test_raw_frames_equal_the_batch_import_for_any_chunking(emg_rate):
    rng = np.random.default_rng(int(emg_rate))
    seconds = 2.2
    emg = (rng.standard_normal((int(seconds * emg_rate), 6)) * 20).astype(np.float32)
    neural = (rng.standard_normal((int(seconds * 30000), 3)) * 8).astype(np.float32)
    neural[rng.random(neural.shape) < 0.002] -= 90.0  # spikes
    frames = RawFrames([RawStream("neural", "n", 30000.0, ("a", "b", "c")),
                        RawStream("emg", "e", emg_rate, tuple(f"e{i}" for i in range(6)))])
    out, at = [], {"emg": 0, "neural": 0}
    while at["emg"] < len(emg) or at["neural"] < len(neural):  # uneven, random chunks
        block = {}
        for kind, x in (("emg", emg), ("neural", neural)):
            n = int(rng.integers(0, len(x) // 7))
            block[kind] = x[at[kind] : at[kind] + n]
            at[kind] += len(block[kind])
        out.append(frames.push(block))
    got = np.concatenate(out)
    batch_neural = neural_features(neural, 30000.0)
    batch_emg = emg_features(emg, emg_rate)
    n = min(len(batch_neural), len(batch_emg))
    assert len(got) == n
    assert np.array_equal(got, np.concatenate([batch_neural[:n], batch_emg[:n]], axis=1))
    assert frames.names[:4] == ["a", "b", "c", "e0"] and frames.names[-1] == "e4-e5"


def test_raw_stream_kinds_by_rate():
    assert raw_kind(500.0, 32) == "emg" and raw_kind(4000.0, 8) == "emg"
    assert raw_kind(30000.0, 96) == "neural"
    for rate, n in ((30.0, 8), (6000.0, 8), (2000.0, 33)):
        with pytest.raises(SourceError):
            raw_kind(rate, n)


# -- the live loop's lsl-raw source ---------------------------------------------------------------------
def _raw_decoder(participant: Participant, tmp_path) -> str:
    """A decoder trained on features made from the participant's raw signals (EMG, 2
    neural electrodes): the layout an lsl-raw stream of that participant gives."""
    stream = RawParticipantStream(participant, neural_electrodes=2, seed=9)
    follower = CueFollower(participant, seed=9)
    frames = RawFrames([RawStream("neural", "n", 30000.0, tuple(stream.neural_names)),
                        RawStream("emg", "e", 2000.0, tuple(stream.emg_names))])
    kinematics, bounds, labels = cue_trajectory(None, 1, 1.0, 1.0)
    features = np.concatenate([frames.push(stream.frame(follower.step(c))) for c in kinematics])
    session = Session(features=features, kinematics=kinematics, rate_hz=30.0,
                      trial_bounds=bounds, channel_kinds=tuple(frames.kinds),
                      dof_names=DOF_NAMES, channel_names=tuple(frames.names),
                      trial_movements=labels)
    path = tmp_path / "decoder.json"
    path.write_text(Decoder(channels=24).fit(session).to_json())
    return str(path)


def test_the_live_loop_decodes_an_lsl_raw_stream(tmp_path):
    pytest.importorskip("pylsl")
    viewer = CueViewer()
    sender = LockStepParticipant(viewer, seed=7, neural_electrodes=2)
    decoder_file = _raw_decoder(sender.participant, tmp_path)
    decoder = Decoder.from_json(Path(decoder_file).read_text())
    # a source giving another number of features is refused at open
    wrong = LslRawSource(100, stream_type=sender.stream_type, timeout_s=5.0)
    with pytest.raises(SourceError, match="give 530 features, the decoder expects 100"):
        wrong.open()

    service = LiveService(viewer)
    spec = {**sender.spec, "max_backlog": 3000}
    params = LiveParams.build(decoder.thresholds_, decoder.gains_, version=1)
    status = service.start_spec("dec-raw", decoder_file, params, spec,
                                source_info={"kind": "lsl-raw"})
    try:
        assert status["state"] == "running" and status["source"] == {"kind": "lsl-raw"}
        for _ in range(45):  # 1.5 s of signal, sent as the loop runs
            sender.send(np.zeros(len(DOF_NAMES)))
            time.sleep(1 / 60)
        loop = service.running_loop()
        sent = {kind: len(sender.samples(kind)) for kind in ("neural", "emg")}

        def arrived() -> dict | None:  # every sample sent, taken by the source
            stats = loop.source.streams.stats()
            done = all(stats[k]["samples"] + stats[k]["skipped_for_alignment"] == n
                       for k, n in sent.items())
            return stats if done else None

        assert wait_for(lambda: arrived() is not None, 30), (sent, loop.source.streams.stats())
        stats = arrived()
        # The streams are aligned on their first stamps as each inlet's clock correction
        # (estimated apart) puts them; closer than ALIGN_TOLERANCE_S (2 ms) they start
        # together. Should the estimates still differ by more, the earlier stream's first
        # samples are skipped and the first frame is never complete in it (nothing comes
        # after the 45th frame here). Never more than that frame.
        skipped = {k: s["skipped_for_alignment"] for k, s in stats.items()}
        assert all(n < stats[k]["rate_hz"] / 30 for k, n in skipped.items()), stats
        whole = 45 if not any(skipped.values()) else 44
        # every frame whose samples all came becomes features, and steps the filter
        assert wait_for(lambda: loop.source.frames.frames_ == whole, 30), \
            (loop.source.frames.frames_, stats)
        assert wait_for(lambda: service.status()["ticks"]["count"] > 60, 30)
        assert service.status()["faults"]["wrong_length_frames"] == 0
    finally:
        service.shutdown()
        sender.stop()
