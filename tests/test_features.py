"""handtune.features: filters, frame timing, EMG MAV, threshold crossings, streaming == batch,
non-finite input, feature names, raw session files."""

from __future__ import annotations

import itertools
import json
import tracemalloc

import numpy as np
import pytest
import scipy.signal

from handtune.features import (
    EmgFeatures,
    FrameSchedule,
    NeuralFeatures,
    RawFormatError,
    emg_feature_names,
    emg_features,
    emg_filter_parts,
    emg_sos,
    feature_kinds,
    feature_names,
    neural_features,
    neural_features_from_spikes,
    neural_sos,
    raw_to_session,
    split_spikes,
)

EXACT = {"rtol": 0.0, "atol": 1e-12}


def db(sos: np.ndarray, freqs, fs: float) -> np.ndarray:
    _, h = scipy.signal.sosfreqz(sos, worN=np.asarray(freqs, dtype=float), fs=fs)
    return 20 * np.log10(np.maximum(np.abs(h), 1e-300))


def random_chunks(x: np.ndarray, rng: np.random.Generator, high: int) -> list[np.ndarray]:
    """x cut at random places, including empty and one-sample chunks."""
    out, i = [], 0
    while i < len(x):
        n = int(rng.choice([0, 1, int(rng.integers(1, high))]))
        out.append(x[i : i + n])
        i += n
    return out


def spike_train(n: int, electrodes: int, positions: list[np.ndarray], amplitude: float, seed: int):
    """Unit white noise plus a sharp negative spike (crossing once) at each position."""
    rng = np.random.default_rng(seed)
    x = rng.standard_normal((n, electrodes))
    shape = amplitude * np.array([-0.4, -1.0, -1.0, -0.4, 0.2, 0.3, 0.1])
    for e, pos in enumerate(positions):
        for p in pos:
            x[p : p + len(shape), e] += shape
    return x


# -- filters --------------------------------------------------------------------------------
def test_emg_notches_attenuate_mains_by_30_db():
    for fs in (1000.0, 2000.0):
        assert np.all(db(emg_sos(fs), [60, 120, 180], fs) <= -30.0)
        parts = emg_filter_parts(fs)
        for f0 in (60, 120, 180):
            assert db(parts[f"notch{f0}"], [f0], fs)[0] <= -30.0


def test_emg_passband_is_flat_away_from_the_notches():
    freqs = np.arange(30.0, 300.5, 0.5)
    away = np.all(np.abs(freqs[:, None] - np.array([60, 120, 180])) >= 10, axis=1)
    gain = db(emg_sos(1000.0), freqs[away], 1000.0)
    assert np.max(np.abs(gain)) <= 1.0


def test_emg_corners_are_at_minus_3_db():
    parts = emg_filter_parts(1000.0)
    assert db(parts["highpass"], [15], 1000.0)[0] == pytest.approx(-3.0, abs=0.5)
    assert db(parts["lowpass"], [375], 1000.0)[0] == pytest.approx(-3.0, abs=0.5)
    whole = db(emg_sos(1000.0), [15, 375], 1000.0)
    np.testing.assert_allclose(whole, [-3.0, -3.0], atol=0.5)
    assert len(parts["highpass"]) == 3 and len(parts["lowpass"]) == 1  # orders 6 and 2


def test_neural_highpass_corner_and_passband():
    sos = neural_sos(30000.0)
    assert sos.shape == (2, 6)  # 4th order
    assert db(sos, [250], 30000.0)[0] == pytest.approx(-3.0, abs=0.5)
    assert np.max(np.abs(db(sos, np.linspace(1000, 7000, 50), 30000.0))) < 0.1
    assert db(sos, [30], 30000.0)[0] < -70


def test_filters_refuse_rates_below_their_nyquist():
    with pytest.raises(ValueError, match="rate_hz"):
        emg_sos(300.0)  # the 180 Hz notch needs a Nyquist frequency above it
    with pytest.raises(ValueError, match="rate_hz"):
        neural_sos(400.0)
    # 500 Hz EMG (lsl-raw takes 500 Hz - 4 kHz): no 375 Hz low-pass above its Nyquist frequency
    assert emg_sos(500.0).shape == (6, 6) and emg_sos(751.0).shape == (7, 6)


# -- frame timing -------------------------------------------------------------------------
def test_frame_schedule_is_exactly_rational():
    s = FrameSchedule(1000.0)
    k = np.arange(300)
    np.testing.assert_array_equal(s.end(k), ((k + 1) * 1000) // 30)
    np.testing.assert_array_equal(np.diff(s.end(np.arange(-1, 6))), [33, 33, 34, 33, 33, 34])
    assert s.end(29) == 1000 and s.end(89) == 3000  # whole seconds land exactly
    for n in range(0, 2000, 7):
        m = s.frames_within(n)
        assert s.end(m - 1) <= n < s.end(m)
    assert np.all(s.window_samples(np.arange(100)) == 300)
    assert np.all(FrameSchedule(30000.0).window_samples(np.arange(50)) == 9000)
    with pytest.raises(ValueError, match="less than one raw sample"):
        FrameSchedule(20.0)


# -- EMG --------------------------------------------------------------------------------------
def test_emg_mav_of_a_sine_is_2a_over_pi():
    # 31 whole periods per 300-sample window: the samples cover the phase evenly
    fs, f, a = 1000.0, 1000.0 * 31 / 300, 2.0
    t = np.arange(3000) / fs
    sine = a * np.sin(2 * np.pi * f * t)
    raw = np.column_stack([sine, -sine, sine, np.zeros_like(sine)])
    frames = emg_features(raw, fs)
    assert frames.shape == (90, 4 + 6)
    gain = 10 ** (db(emg_sos(fs), [f], fs)[0] / 20)
    settled = frames[30:]  # after 1 s: filter transient gone, window full
    names = emg_feature_names(4)
    col = {name: i for i, name in enumerate(names)}
    expected = 2 * a * gain / np.pi
    np.testing.assert_allclose(settled[:, col["emg0"]], expected, rtol=1e-3)
    np.testing.assert_allclose(settled[:, col["emg1"]], expected, rtol=1e-3)
    np.testing.assert_allclose(settled[:, col["emg0-emg1"]], 2 * expected, rtol=1e-3)
    np.testing.assert_allclose(settled[:, col["emg0-emg2"]], 0.0, atol=1e-12)
    np.testing.assert_allclose(settled[:, col["emg3"]], 0.0, atol=1e-12)
    # the first frames ramp up: zeros before the start count in the 300 ms window
    assert frames[0, 0] < frames[8, 0] * 0.2


def test_emg_has_528_columns_for_32_channels_in_pair_order():
    x = np.random.default_rng(0).standard_normal((400, 32))
    frames = EmgFeatures(1000.0, 32).process(x)
    assert frames.shape == (12, 528)
    i, j = 3, 17
    pair = 32 + list(zip(*np.triu_indices(32, 1), strict=True)).index((i, j))
    filtered = scipy.signal.sosfilt(emg_sos(1000.0), x, axis=0)
    window = slice(int(FrameSchedule(1000.0).end(11)) - 300, int(FrameSchedule(1000.0).end(11)))
    expected = np.mean(np.abs(filtered[window, i] - filtered[window, j]))
    assert frames[11, pair] == pytest.approx(expected, rel=1e-12)
    assert emg_feature_names(32)[pair] == "emg3-emg17"


def test_emg_streaming_equals_batch_for_random_chunks():
    rng = np.random.default_rng(1)
    x = rng.standard_normal((5000, 32)) * 50 + 3.0
    batch = emg_features(x, 1000.0)
    for trial in range(3):
        stream = EmgFeatures(1000.0, 32, block_samples=int(rng.integers(1, 3000)))
        frames = [stream.process(c) for c in random_chunks(x, rng, 900)]
        np.testing.assert_allclose(np.concatenate(frames), batch, **EXACT)
        assert stream.samples_seen_ == 5000 and stream.frames_emitted_ == len(batch) == 150


def test_emg_checks_chunk_shape():
    with pytest.raises(ValueError, match=r"\(n_samples, 32\)"):
        EmgFeatures().process(np.zeros((10, 31)))
    with pytest.raises(ValueError, match="float"):
        EmgFeatures(channels=2).process(np.array([["a", "b"]]))


def test_emg_short_nan_run_is_reported_and_does_not_poison_later_frames():
    rng = np.random.default_rng(2)
    clean = rng.standard_normal((6000, 8)) + 5.0  # with a DC offset
    dirty = clean.copy()
    dirty[2000:2005, 3] = np.nan
    dirty[2100, :] = np.inf
    frames, bad = emg_features(dirty, 1000.0, return_bad=True)
    reference = emg_features(clean, 1000.0)
    assert np.isfinite(frames).all()
    extractor = EmgFeatures(1000.0, 8)
    streamed = np.concatenate([extractor.process(c) for c in random_chunks(dirty, rng, 700)])
    np.testing.assert_allclose(streamed, frames, **EXACT)
    assert extractor.nonfinite_samples_ == 6
    # bad frames: exactly those whose 300 ms window holds sample 2000..2004 or 2100
    sched = FrameSchedule(1000.0)
    k = np.arange(len(frames))
    starts, stops = sched.end(k - 9), sched.end(k)
    touched = ((starts <= 2004) & (stops > 2000)) | ((starts <= 2100) & (stops > 2100))
    np.testing.assert_array_equal(bad, touched)
    assert extractor.bad_frames_ == touched.sum()
    # before the dropout: identical; one second after it: back to the clean values
    np.testing.assert_array_equal(frames[:60], reference[:60])
    np.testing.assert_allclose(frames[k >= 100], reference[k >= 100], rtol=1e-4)
    np.testing.assert_allclose(frames[k >= 150], reference[k >= 150], rtol=1e-6)


# -- neural -------------------------------------------------------------------------------
def reference_counts(x: np.ndarray, rate: float, threshold=6.0, tau=5.0, settle_frames=30):
    """The threshold-crossing counts per frame, written out plainly from the documentation."""
    y = scipy.signal.sosfilt(neural_sos(rate), x, axis=0)
    sched = FrameSchedule(rate)
    n_frames = sched.frames_within(len(x))
    alpha = 1 - np.exp(-1 / (30 * tau))
    m = np.zeros(x.shape[1])
    counts = np.zeros((n_frames, x.shape[1]), dtype=int)
    previous = np.zeros(x.shape[1], dtype=bool)
    for k in range(n_frames):
        seg = y[int(sched.end(k - 1)) : int(sched.end(k))]
        level = -threshold * np.sqrt(m) if k >= settle_frames else np.full(x.shape[1], -np.inf)
        below = seg < level
        prev = np.vstack([previous, below[:-1]])
        counts[k] = np.sum(below & ~prev, axis=0)
        previous = below[-1]
        m = m + max(1 / (k + 1), alpha) * (np.mean(seg**2, axis=0) - m)
    return counts


def window_rates(counts: np.ndarray, rate: float) -> np.ndarray:
    padded = np.vstack([np.zeros((8, counts.shape[1]), dtype=int), counts])
    sums = sum(padded[i : i + len(counts)] for i in range(9))
    return sums / (FrameSchedule(rate).window_samples(np.arange(len(counts)))[:, None] / rate)


def test_spike_counts_are_exact_including_the_settling_period():
    fs = 30000.0
    rng = np.random.default_rng(3)
    # spikes every ~50 ms, at least 20 samples from any frame boundary (frames are 1000 long)
    positions = [
        np.sort(rng.choice(np.arange(90), 50, replace=False)) * 1000
        + 500
        + rng.integers(-300, 300, 50)
        for _ in range(3)
    ]
    x = spike_train(90000, 3, positions, amplitude=25.0, seed=4)
    rates = neural_features(x, fs)
    assert rates.shape == (90, 3)
    expected = np.zeros((90, 3), dtype=int)
    for e, pos in enumerate(positions):
        frames = (pos + 1) // 1000  # the crossing is the spike's second sample
        np.add.at(expected[:, e], frames[frames >= 30], 1)  # nothing counts while settling
    np.testing.assert_array_equal(reference_counts(x, fs), expected)
    np.testing.assert_allclose(rates, window_rates(expected, fs), **EXACT)
    assert np.all(rates[:30] == 0.0) and rates[30:].sum() > 0


def test_running_rms_is_the_plain_mean_while_settling_then_exponential():
    fs = 30000.0
    x = np.random.default_rng(5).standard_normal((60000, 2)) * [1.0, 3.0]
    extractor = NeuralFeatures(fs, 2, rms_tau_s=0.5, settle_s=0.5)
    assert extractor.settle_frames == 15
    y = scipy.signal.sosfilt(neural_sos(fs), x, axis=0)
    squares = np.mean(y.reshape(60, 1000, 2) ** 2, axis=1)
    extractor.process(x[:10000])  # 10 frames, all within the first tau = 15 frames
    np.testing.assert_allclose(extractor.mean_square_, squares[:10].mean(axis=0), rtol=1e-12)
    assert np.all(extractor.threshold_ == -np.inf)  # still settling
    extractor.process(x[10000:])
    m = squares[:15].mean(axis=0)
    alpha = 1 - np.exp(-1 / 15)
    for s in squares[15:]:
        m = m + alpha * (s - m)
    np.testing.assert_allclose(extractor.mean_square_, m, rtol=1e-12)
    np.testing.assert_allclose(extractor.threshold_, -6 * np.sqrt(m), rtol=1e-12)
    np.testing.assert_allclose(np.sqrt(m), [1.0, 3.0], rtol=0.05)


def test_adaptive_threshold_follows_a_noise_change():
    fs = 30000.0
    n = 150000  # 5 s
    positions = [np.arange(20, 150) * 1000 + 500]  # one spike in every frame from 20 on
    x = spike_train(n, 1, positions, amplitude=10.0, seed=6)
    # at 2 s the noise rises from sigma 1 to sigma 5; the spikes stay 10 deep
    x[60000:, 0] += np.random.default_rng(7).standard_normal(n - 60000) * np.sqrt(24.0)
    extractor = NeuralFeatures(fs, 1, rms_tau_s=0.2, settle_s=0.5)
    rates = extractor.process(x)
    counts = reference_counts(x, fs, tau=0.2, settle_frames=15)
    np.testing.assert_allclose(rates, window_rates(counts, fs), **EXACT)
    assert np.all(counts[20:60, 0] == 1)  # threshold ~ -6: every 10-high spike crosses
    assert counts[90:, 0].sum() <= 3  # threshold ~ -30 after the noise rose to sigma 5
    assert extractor.threshold_[0] == pytest.approx(-30.0, rel=0.1)


def test_neural_streaming_equals_batch_for_random_chunks():
    fs = 30000.0
    rng = np.random.default_rng(8)
    positions = [np.sort(rng.choice(60000, 80, replace=False)) for _ in range(4)]
    x = spike_train(66000, 4, positions, amplitude=12.0, seed=9)
    batch = neural_features(x, fs, settle_s=0.3)
    assert batch.sum() > 0
    for _ in range(3):
        stream = NeuralFeatures(fs, 4, settle_s=0.3, block_samples=int(rng.integers(1, 9000)))
        frames = [stream.process(c) for c in random_chunks(x, rng, 20000)]
        np.testing.assert_allclose(np.concatenate(frames), batch, **EXACT)


def test_neural_nan_run_is_reported_and_later_counts_match_a_clean_run():
    fs = 30000.0
    rng = np.random.default_rng(10)
    positions = [np.arange(5, 120) * 1000 + 400 + rng.integers(-100, 100, 115) for _ in range(2)]
    clean = spike_train(120000, 2, positions, amplitude=20.0, seed=11)
    dirty = clean.copy()
    dirty[61000:61090, 1] = np.nan
    extractor = NeuralFeatures(fs, 2)
    rates = extractor.process(dirty)
    reference = neural_features(clean, fs)
    assert extractor.nonfinite_samples_ == 90
    assert np.isfinite(rates).all() and np.isfinite(extractor.mean_square_).all()
    np.testing.assert_array_equal(np.flatnonzero(extractor.last_bad_), np.arange(61, 70))
    # the dropout's frame does not update the running RMS; the hold keeps the filter sane
    np.testing.assert_allclose(extractor.mean_square_, _final_mean_square(clean, fs), rtol=0.02)
    np.testing.assert_array_equal(rates[:61], reference[:61])
    np.testing.assert_array_equal(rates[70:], reference[70:])  # the same spikes are counted
    stream = NeuralFeatures(fs, 2)
    streamed = np.concatenate([stream.process(c) for c in random_chunks(dirty, rng, 5000)])
    np.testing.assert_allclose(streamed, rates, **EXACT)
    assert stream.nonfinite_samples_ == 90 and stream.bad_frames_ == 9


def _final_mean_square(x: np.ndarray, fs: float) -> np.ndarray:
    extractor = NeuralFeatures(fs, x.shape[1])
    extractor.process(x)
    return extractor.mean_square_


def test_spike_times_give_the_same_rates_as_their_counts():
    fs = 30000.0
    rng = np.random.default_rng(12)
    times = [np.sort(rng.uniform(0, 3.0, 200)), np.array([]), np.array([0.0, 1 / 30, 2.9999])]
    rates = neural_features_from_spikes(times, 3.0, fs)
    assert rates.shape == (90, 3)
    counts = np.zeros((90, 3), dtype=int)
    for e, t in enumerate(times):
        np.add.at(counts[:, e], np.floor(t * 30 + 1e-9).astype(int), 1)
    np.testing.assert_allclose(rates, window_rates(counts, fs), **EXACT)
    # streaming in pieces, cut at arbitrary times
    stream = NeuralFeatures(fs, 3)
    cuts = [0.0, 0.01, 0.5, 0.50001, 1.7, 3.0]
    parts = [
        stream.process_spikes([t[(t >= a) & (t < b)] for t in times], b)
        for a, b in itertools.pairwise(cuts)
    ]
    np.testing.assert_allclose(np.concatenate(parts), rates, **EXACT)


def test_spike_input_is_checked():
    stream = NeuralFeatures(30000.0, 2)
    with pytest.raises(ValueError, match="2 arrays"):
        stream.process_spikes([np.array([0.1])], 1.0)
    with pytest.raises(ValueError, match=r"spike_times\[1\]"):
        stream.process_spikes([np.array([0.1]), np.array([1.5])], 1.0)
    stream.process_spikes([np.array([0.1]), np.array([])], 1.0)
    with pytest.raises(ValueError, match="outside"):
        stream.process_spikes([np.array([0.5]), np.array([])], 2.0)  # before 1.0 s: the past
    with pytest.raises(ValueError, match="reset"):
        stream.process(np.zeros((10, 2)))
    np.testing.assert_array_equal(
        np.concatenate(split_spikes([0.3, 0.1, 0.2], [1, 1, 0], 3)), [0.2, 0.1, 0.3]
    )
    with pytest.raises(ValueError, match="outside"):
        split_spikes([0.1], [3], 3)


# -- names ----------------------------------------------------------------------------------
def test_feature_names_scheme_is_zero_based_neural_first():
    names = feature_names(emg_channels=32, neural_electrodes=192)
    assert len(names) == 720 and len(set(names)) == 720
    assert names[0] == "neural0" and names[42] == "neural42" and names[191] == "neural191"
    assert names[192] == "emg0" and names[195] == "emg3" and names[224] == "emg0-emg1"
    assert names[-1] == "emg30-emg31" and "emg3-emg17" in names
    kinds = feature_kinds(32, 192)
    assert kinds.count("neural") == 192 and kinds.count("emg") == 528 and kinds[192] == "emg"
    assert feature_names(2, 1, emg_names=["a", "b"], neural_names=["n"]) == ["n", "a", "b", "a-b"]
    with pytest.raises(ValueError, match="names"):
        feature_names(2, 0, emg_names=["a"])


# -- raw session files ----------------------------------------------------------------------
def raw_arrays(seed: int = 0, spikes: bool = False) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    kin_rate, duration = 100.0, 4.0
    t = np.arange(int(duration * kin_rate)) / kin_rate
    kinematics = np.column_stack([np.clip(np.sin(t), -1, 1), np.zeros_like(t)])
    arrays = {
        "emg": rng.standard_normal((4000, 3)),
        "emg_rate_hz": np.asarray(1000.0),
        "kinematics": kinematics,
        "kinematics_rate_hz": np.asarray(kin_rate),
        "trial_bounds_s": np.array([[0.5, 1.5], [2.0, 3.9]]),
        "dof_names": np.array(["index_flex", "wrist_pron"]),
        "trial_movements": np.array(["a", "b"]),
        "meta": np.asarray(json.dumps({"participant": "P1"})),
    }
    if spikes:
        arrays["spike_times"] = rng.uniform(0, 4.5, 300)  # some beyond the end: dropped
        arrays["spike_electrodes"] = rng.integers(0, 5, 300)
        arrays["neural_electrodes"] = np.asarray(5)
        arrays["neural_rate_hz"] = np.asarray(30000.0)
    else:
        arrays["neural"] = spike_train(120000, 2, [np.arange(40, 110) * 1000 + 300] * 2, 20.0, 1)
        arrays["neural_rate_hz"] = np.asarray(30000.0)
    return arrays


def test_raw_to_session_matches_the_feature_functions(tmp_path):
    arrays = raw_arrays()
    path = tmp_path / "raw.npz"
    np.savez(path, **arrays)
    fractions: list[float] = []
    session = raw_to_session(path, fractions.append, chunk_s=0.1)
    assert session.rate_hz == 30.0 and session.n_samples == 120
    np.testing.assert_allclose(session.features[:, :2], neural_features(arrays["neural"]), **EXACT)
    np.testing.assert_allclose(session.features[:, 2:], emg_features(arrays["emg"]), **EXACT)
    assert session.channel_kinds == ("neural",) * 2 + ("emg",) * 6
    assert session.channel_names[:4] == ("neural0", "neural1", "emg0", "emg1")
    instants = np.arange(1, 121) / 30.0
    samples = np.arange(400) / 100.0
    np.testing.assert_allclose(
        session.kinematics[:, 0], np.interp(instants, samples, np.sin(samples))
    )
    # trial [0.5, 1.5) s owns frames whose instant (k+1)/30 lies in it: k = 14 .. 43
    np.testing.assert_array_equal(session.trial_bounds, [[14, 44], [59, 116]])
    assert session.trial_movements == ("a", "b")
    assert session.meta["participant"] == "P1" and session.meta["emg_rate_hz"] == 1000.0
    assert fractions == sorted(fractions) and fractions[-1] == 1.0 and len(fractions) > 10
    # the same from arrays in memory, and from a compressed file
    same = raw_to_session(arrays)
    np.testing.assert_array_equal(same.features, session.features)
    np.savez_compressed(tmp_path / "c.npz", **arrays)
    np.testing.assert_array_equal(raw_to_session(tmp_path / "c.npz").features, session.features)


def test_features_command_reports_a_non_finite_run(tmp_path, capsys):
    from handtune.cli import main

    arrays = raw_arrays()
    arrays["emg"][1000:1030, 1] = np.nan  # a 30 ms dropout on one electrode
    np.savez(tmp_path / "raw.npz", **arrays)
    assert main(["features", str(tmp_path / "raw.npz"), "-o", str(tmp_path / "s.npz")]) == 0
    err = capsys.readouterr().err
    assert "warning: emg: 30 non-finite raw samples; " in err
    assert "warning: neural" not in err
    np.savez(tmp_path / "clean.npz", **raw_arrays())
    assert main(["features", str(tmp_path / "clean.npz"), "-o", str(tmp_path / "c.npz")]) == 0
    assert "warning" not in capsys.readouterr().err


def test_raw_to_session_from_spike_times():
    arrays = raw_arrays(spikes=True)
    session = raw_to_session(arrays)
    assert session.n_channels == 5 + 6 and session.n_samples == 120
    per_electrode = split_spikes(arrays["spike_times"], arrays["spike_electrodes"], 5)
    expected = neural_features_from_spikes([t[t < 4.0] for t in per_electrode], 4.0)
    np.testing.assert_allclose(session.features[:, :5], expected, **EXACT)
    assert session.meta["features"]["neural"]["input"] == "spikes"


def test_raw_to_session_memory_does_not_grow_with_the_recording(tmp_path):
    rng = np.random.default_rng(0)
    arrays = {k: v for k, v in raw_arrays().items() if k not in ("neural", "emg", "emg_rate_hz")}
    peaks = []
    for seconds in (1, 4):
        neural = rng.standard_normal((30000 * seconds, 48)).astype(np.float32)
        path = tmp_path / f"raw{seconds}.npz"
        np.savez(path, **arrays, neural=neural)
        raw_bytes = neural.nbytes
        del neural
        tracemalloc.start()
        session = raw_to_session(path)
        peaks.append(tracemalloc.get_traced_memory()[1])
        tracemalloc.stop()
        assert session.n_samples == min(30 * seconds, 120)
    assert peaks[1] < 1.2 * peaks[0]
    assert peaks[1] < 0.5 * raw_bytes  # the 4 s signal (23 MB) is never in memory whole


def test_raw_to_session_rejects_malformed_files(tmp_path):
    good = raw_arrays()
    cases = [
        ({**good, "extra": np.zeros(2)}, "extra: unknown key"),
        ({k: v for k, v in good.items() if k != "emg_rate_hz"}, "emg_rate_hz: missing"),
        ({**raw_arrays(spikes=True), "neural": good["neural"]}, "not both"),
        ({k: v for k, v in good.items() if k not in ("emg", "neural")}, "none present"),
        ({**good, "trial_bounds_s": np.array([[1.0, 0.5]])}, "trial_bounds_s: trial 0"),
        ({**good, "emg": np.zeros(10)}, r"emg: expected shape"),
        ({**good, "channel_names": np.array(["x"])}, "channel_names: 1 names"),
        ({**good, "meta": np.asarray("[1]")}, "meta: expected a JSON object"),
    ]
    for arrays, message in cases:
        with pytest.raises(RawFormatError, match=message):
            raw_to_session(arrays)
    with pytest.raises(RawFormatError, match="no such file"):
        raw_to_session(tmp_path / "missing.npz")
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    with pytest.raises(RawFormatError, match="not a .npz"):
        raw_to_session(tmp_path / "bad.npz")


def test_raw_member_read_whole_is_size_checked(tmp_path, monkeypatch):
    from handtune.features import raw, raw_source

    path = tmp_path / "raw.npz"
    np.savez_compressed(path, spike_times=np.zeros(200_000), kinematics=np.zeros((10, 1)))
    monkeypatch.setattr(raw_source, "MAX_WHOLE_MEMBER_BYTES", 1_000_000)  # the sources' limit
    with raw._NpzSource(path) as source, pytest.raises(
        raw.RawFormatError, match="spike_times: declares 1600000 bytes"
    ):
        source.get("spike_times")
