"""Synthetic participants: paradigm, determinism, signal properties, stream == batch, raw mode."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from handtune.session import DOF_NAMES, load_session
from handtune.simulate import (
    MOVEMENTS_13,
    MOVEMENTS_16,
    PRESETS,
    Participant,
    cue_trajectory,
    movement_target,
    parse_cohort,
    save_raw,
    simulate_cohort,
    simulate_raw,
    simulate_session,
)

SHORT = {"trials": 2, "hold_s": 2.0}  # 26 trials, ~5 k samples


@pytest.fixture(scope="module")
def standard() -> dict:
    """A standard session (13 x 4, hold 5 s) of every preset."""
    return {name: simulate_session(name, seed=0) for name in PRESETS}


def shifted(x: np.ndarray, lag: int) -> np.ndarray:
    out = np.zeros_like(x)
    out[lag:] = x[: len(x) - lag]
    return out


def corr(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.corrcoef(a, b)[0, 1])


# -- the paradigm ---------------------------------------------------------------------------
def test_movement_lists_follow_the_paper():
    labels = [label for label, _ in MOVEMENTS_13]
    assert len(labels) == 13 and len(set(labels)) == 13
    for name in DOF_NAMES:
        assert f"{name}+" in labels and f"{name}-" in labels
    assert labels[-1] == "thumb_flex- index_flex-"
    np.testing.assert_array_equal(MOVEMENTS_13[-1][1], [-1, 0, -1, 0, 0, 0])
    extra = [label for label, _ in MOVEMENTS_16[13:]]
    assert extra == [
        "thumb_flex+ index_flex+ middle_flex+",
        "thumb_flex- index_flex- middle_flex-",
        "thumb_flex+ index_flex+",
    ]
    for label, target in MOVEMENTS_16:
        np.testing.assert_array_equal(movement_target(label), target)


@pytest.mark.parametrize("hold_s", [5.0, 2.0, 0.1])
def test_cue_windows_have_the_paper_timing(hold_s):
    kinematics, bounds, labels = cue_trajectory(trials=4, hold_s=hold_s, rest_s=2.0)
    assert bounds.shape == (52, 2) and len(labels) == 52
    window = (0.7 + hold_s + 0.7) * 30
    assert np.all(np.abs(np.diff(bounds, axis=1)[:, 0] - window) <= 1)
    # Blocked: all trials of movement 1, then movement 2, ...
    assert labels == tuple(label for label, _ in MOVEMENTS_13 for _ in range(4))
    # The cue is away from rest exactly inside the windows, and reaches each target.
    inside = np.zeros(len(kinematics), dtype=bool)
    for (start, stop), label in zip(bounds, labels):
        inside[start:stop] = True
        window = kinematics[start:stop]
        assert np.all(np.any(window != 0, axis=1))
        peak = window[np.argmax(np.abs(window).sum(axis=1))]
        np.testing.assert_allclose(peak, movement_target(label), atol=0.02)
    assert not np.any(kinematics[~inside])
    assert np.all(np.abs(kinematics) <= 1)


def test_standard_session_size_and_labels(standard):
    session = standard["amputee-emg"]
    assert 12_500 <= session.n_samples <= 13_500
    assert session.n_trials == 52
    derived = dataclasses.replace(session, trial_movements=None).movements()
    assert derived == session.trial_movements  # labels match the derived format
    assert session.trial_movements[-1] == "thumb_flex- index_flex-"


# -- shapes, validation, determinism --------------------------------------------------------
def test_channel_layout(standard):
    for name in ("amputee-emg", "amputee-neural"):
        session = standard[name]
        assert session.n_channels == 720
        assert session.channel_kinds == ("neural",) * 192 + ("emg",) * 528
        names = session.channel_names
        assert names[0] == "neural0" and names[191] == "neural191"
        assert names[192] == "emg0" and names[223] == "emg31"
        assert (
            names[224] == "emg0-emg1" and names[225] == "emg0-emg2" and names[-1] == "emg30-emg31"
        )
    semg = standard["intact-semg"]
    assert semg.channel_counts() == {"neural": 0, "emg": 528}
    p = Participant.from_preset("intact-semg", 0)
    assert p.channel_names == semg.channel_names and p.n_channels == 528


def test_sessions_validate_and_round_trip(tmp_path, standard):
    for name, session in standard.items():
        session.save(tmp_path / f"{name}.npz")
        loaded = load_session(tmp_path / f"{name}.npz")
        np.testing.assert_array_equal(loaded.features, session.features)
        assert np.all(session.features >= 0)
        assert loaded.meta["participant"] == f"sim-{name}-0"
        assert loaded.meta["date"] == "2026-01-01"
        assert loaded.meta["generator"]["preset"] == name


def test_deterministic_for_a_seed():
    a = simulate_session("amputee-neural", seed=3, **SHORT)
    b = simulate_session("amputee-neural", seed=3, **SHORT)
    assert np.array_equal(a.features, b.features)
    assert a.meta == b.meta
    other = simulate_session("amputee-neural", seed=4, **SHORT)
    assert not np.allclose(a.features, other.features)
    again = simulate_session("amputee-neural", seed=3, session=1, **SHORT)
    assert not np.allclose(a.features, again.features)  # a new session of the same person
    assert again.meta["generator"]["true_lag_samples"] == a.meta["generator"]["true_lag_samples"]
    assert simulate_session("amputee-neural", seed=4, **SHORT).meta["date"] == "2026-01-05"


def test_identity_depends_on_seed_and_preset():
    a, b = Participant.from_preset("amputee-emg", 0), Participant.from_preset("amputee-emg", 0)
    np.testing.assert_array_equal(a.muscle_gain, b.muscle_gain)
    c = Participant.from_preset("amputee-emg", 1)
    assert not np.allclose(a.muscle_gain, c.muscle_gain)
    lags = {Participant.from_preset(name, s).lag_samples for name in PRESETS for s in range(8)}
    assert min(lags) >= 6 and max(lags) <= 12 and len(lags) > 2  # 0.2-0.4 s at 30 Hz
    with pytest.raises(ValueError):
        a.muscle_gain[0, 0] = 1.0  # frozen


# -- behaviour of the signals ---------------------------------------------------------------
def xcorr_peak(kinematics: np.ndarray, features: np.ndarray, max_lag: int = 30) -> int:
    cue = np.abs(kinematics).sum(axis=1)
    sd = features.std(axis=0)
    z = (features[:, sd > 0] - features[:, sd > 0].mean(axis=0)) / sd[sd > 0]
    activity = z.sum(axis=1) - z.sum(axis=1).mean()
    cue = cue - cue.mean()
    n = len(cue)
    scores = [
        np.dot(cue[: n - lag], activity[lag:])
        / (np.linalg.norm(cue[: n - lag]) * np.linalg.norm(activity[lag:]))
        for lag in range(max_lag + 1)
    ]
    return int(np.argmax(scores))


def test_features_follow_the_cue_late(standard):
    for name, session in standard.items():
        p = Participant.from_preset(name, 0)
        assert session.meta["generator"]["true_lag_samples"] == p.lag_samples
        # The reaction lag plus the 300 ms moving average's group delay (4 samples).
        assert p.effective_lag_samples == p.lag_samples + 4
        assert abs(xcorr_peak(session.kinematics, session.features) - p.effective_lag_samples) <= 2


def test_neural_nearly_silent_in_amputee_emg(standard):
    kinds = np.asarray(standard["amputee-emg"].channel_kinds)
    for name, fraction in (("amputee-emg", 0.95), ("amputee-neural", 0.3)):
        rates = standard[name].features[:, kinds == "neural"].mean(axis=0)
        silent = np.mean(rates < 0.5)  # Hz
        assert fraction <= silent <= fraction + 0.03
    emg = standard["amputee-emg"].features[:, kinds == "emg"]
    assert np.all(emg.mean(axis=0) > 0.5)  # uV: every EMG column sees something


def test_informative_channels_correlate_with_their_dof(standard):
    for name in PRESETS:
        session, p = standard[name], Participant.from_preset(name, 0)
        cue = shifted(session.kinematics, p.effective_lag_samples)
        directions = np.concatenate([np.maximum(cue, 0), np.maximum(-cue, 0)], axis=1)
        kinds = np.asarray(session.channel_kinds)
        z = session.features
        zc = (z - z.mean(axis=0)) / (z.std(axis=0) + 1e-12)
        dc = (directions - directions.mean(axis=0)) / directions.std(axis=0)
        r = zc.T @ dc / len(z)  # (C, 2D) correlation of each channel with each direction
        emg_best = r[kinds == "emg"].max(axis=0)
        if name == "amputee-emg":  # implanted leads: each direction has a clear channel
            assert np.all(emg_best > 0.6), emg_best
        elif name == "intact-semg":  # surface: every channel mixes several muscles
            assert np.median(emg_best) > 0.6 and np.all(emg_best > 0.25), emg_best
        else:  # weak residual EMG: where it is weakest the neural channels see more
            assert np.median(emg_best) > 0.5 and np.all(r.max(axis=0) > 0.3)
            weakest = np.argmin(emg_best)
            assert emg_best[weakest] < 0.4 and r[kinds == "neural", weakest].max() > emg_best[weakest]
            tuned = np.flatnonzero(p.neural_tuning.any(axis=0))
            assert 20 <= len(tuned) <= 35  # 0.2 of the 70 % that fire, of 192
            assert np.median(r[tuned].max(axis=1)) > 0.35
            silent = np.flatnonzero(p.neural_baseline < 0.2)
            assert np.all(np.abs(r[silent]) < 0.2)


def test_a_kalman_filter_decodes_with_visible_cross_talk():
    from handtune.decoder import Decoder, modify

    session = simulate_session("amputee-emg", seed=1, trials=4, hold_s=2.0)
    rng = np.random.default_rng(0)
    movements = np.asarray(session.movements())
    train = np.sort(
        np.concatenate(
            [rng.choice(np.flatnonzero(movements == m), 2, replace=False) for m in set(movements)]
        )
    )
    test = np.setdiff1d(np.arange(session.n_trials), train)
    decoder = Decoder(channels=48).fit(session, train)
    x = decoder.decode(session.features)
    aligned = session.aligned(decoder.lag_)
    intended = aligned.intended()

    def rmse(y):
        errors = {True: [], False: []}
        for i in test:
            a, b = aligned.trial_bounds[i]
            for d in range(6):
                e = np.sqrt(np.mean((y[a:b, d] - aligned.kinematics[a:b, d]) ** 2))
                errors[bool(intended[i, d])].append(e)
        return np.mean(errors[True]), np.mean(errors[False])

    correlations = [
        corr(x[a - 30 : b + 30, d], aligned.kinematics[a - 30 : b + 30, d])
        for i in test
        for d in np.flatnonzero(intended[i])
        for a, b in [aligned.trial_bounds[i]]
    ]
    assert 0.6 < np.mean(correlations) < 0.97
    kf_intended, kf_unintended = rmse(x)
    assert kf_unintended > 0.03  # visible cross-talk
    t = np.full((6, 2), 0.2)
    mkf_intended, mkf_unintended = rmse(modify(x, t, np.ones((6, 2))))
    assert mkf_unintended < 0.5 * kf_unintended  # thresholds remove most of it
    assert mkf_intended > kf_intended  # ... at a cost on the intended DOF
    gained, _ = rmse(modify(x, t, np.full((6, 2), 1.5)))
    assert gained < mkf_intended  # gains > 1 win it back: the KF under-shoots


# -- the participant as a live source -------------------------------------------------------
def random_intent(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    steps = rng.normal(0.0, 0.1, (n, 6))
    return np.clip(np.cumsum(steps, axis=0) * 0.3, -1.2, 1.2)


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_stream_equals_batch_exactly(name):
    p = Participant.from_preset(name, 2)
    intent = random_intent(600)
    batch = p.features(intent, seed=5)
    stream = p.stream(seed=5)
    frames = np.array([stream.step(x) for x in intent])
    assert frames.shape == (600, p.n_channels)
    assert np.array_equal(frames, batch)
    # The delayed (cue-following) variant equals the batch of the shifted intent.
    delayed = p.stream(seed=5, delay=True)
    frames = np.array([delayed.step(x) for x in intent])
    assert np.array_equal(frames, p.features(shifted(intent, p.lag_samples), seed=5))
    assert np.array_equal(frames, p.features(intent, seed=5, delay=True))


def test_session_features_are_the_participants_response():
    p = Participant.from_preset("amputee-emg", 4)
    session = p.session(seed=2, trials=1, hold_s=0.1)
    _, bounds, labels = cue_trajectory(trials=1, hold_s=0.1)
    times = (np.arange(session.n_samples) + 0.5) / 30.0
    targets = np.stack([movement_target(label) for label in labels])
    intent = p.respond(times, bounds, targets, seed=2)
    assert np.array_equal(p.features(intent, seed=2), session.features)
    # The participant follows each trial late, with effort around 1.
    lagged = intent[bounds[:, 0] + p.lag_samples + 30]
    efforts = np.abs(lagged[np.arange(len(bounds)), np.argmax(np.abs(targets), axis=1)])
    assert 0.4 <= efforts.min() and efforts.max() <= 1.8


def test_rejects_bad_input():
    p = Participant.from_preset("amputee-emg", 0)
    with pytest.raises(ValueError, match="intent"):
        p.features(np.zeros((10, 5)))
    with pytest.raises(ValueError, match="intent"):
        p.stream().step(np.full(6, np.nan))
    with pytest.raises(ValueError, match="preset"):
        Participant.from_preset("amputee-xyz")
    with pytest.raises(ValueError, match="movement"):
        cue_trajectory(["thumb_twist+"])
    with pytest.raises(ValueError, match="trials"):
        cue_trajectory(trials=0)
    with pytest.raises(ValueError, match="hold_s"):
        cue_trajectory(hold_s=-1.0)


# -- cohorts and raw mode -------------------------------------------------------------------
def test_cohort_writes_one_session_per_participant(tmp_path):
    assert parse_cohort("amputee-emg:66, amputee-neural:22") == {
        "amputee-emg": 66,
        "amputee-neural": 22,
    }
    with pytest.raises(ValueError, match="cohort"):
        parse_cohort("amputee-emg")
    with pytest.raises(ValueError, match="preset"):
        parse_cohort({"nobody": 2})
    paths = simulate_cohort("amputee-emg:2,intact-semg:1", tmp_path, seed=10, trials=1, hold_s=0.1)
    assert [p.name for p in paths] == [
        "amputee-emg-000.npz",
        "amputee-emg-001.npz",
        "intact-semg-000.npz",
    ]
    sessions = [load_session(p) for p in paths]
    assert [s.meta["participant"] for s in sessions] == [
        "sim-amputee-emg-10",
        "sim-amputee-emg-11",
        "sim-intact-semg-10",
    ]
    assert not np.allclose(sessions[0].features, sessions[1].features)


def test_raw_mode_shapes_and_rates(tmp_path):
    movements = ["index_flex+", "wrist_flex-"]
    raw = simulate_raw("amputee-emg", seed=1, trials=1, hold_s=2.0, movements=movements)
    session = simulate_session("amputee-emg", seed=1, trials=1, hold_s=2.0, movements=movements)
    duration = session.duration_s
    assert float(raw["emg_rate_hz"]) == 1000.0 and float(raw["kinematics_rate_hz"]) == 30.0
    assert raw["emg"].shape == (round(duration * 1000), 32)
    np.testing.assert_array_equal(raw["kinematics"], session.kinematics)
    np.testing.assert_allclose(raw["trial_bounds_s"], session.trial_bounds / 30.0)
    assert tuple(raw["dof_names"]) == DOF_NAMES
    assert tuple(raw["trial_movements"]) == session.trial_movements
    assert int(raw["neural_electrodes"]) == 192 and float(raw["duration_s"]) == duration
    times, electrodes = raw["spike_times"], raw["spike_electrodes"]
    assert len(times) == len(electrodes) > 100
    assert np.all(np.diff(times) >= 0) and times[0] >= 0 and times[-1] < duration
    assert electrodes.min() >= 0 and electrodes.max() < 192
    # Spike counts per electrode follow the 30 Hz model's mean rates.
    counts = np.bincount(electrodes, minlength=192) / duration
    model = session.features[:, :192].mean(axis=0)
    assert corr(counts, model) > 0.95
    # EMG: MAV rises with the movement; a little 60 Hz hum.
    emg = raw["emg"].astype(np.float64)
    (a, b), rest = session.trial_bounds[0] * 1000 // 30, slice(0, 1500)
    rise = np.abs(emg[a + 600 : b - 300]).mean(axis=0) / np.abs(emg[rest]).mean(axis=0)
    assert rise.max() > 3 and np.median(rise) > 1
    spectrum = np.abs(np.fft.rfft(emg[rest, 0]))
    freqs = np.fft.rfftfreq(1500, 1e-3)
    assert spectrum[np.argmin(np.abs(freqs - 60))] > 3 * np.median(
        spectrum[(freqs > 40) & (freqs < 80)]
    )
    json.loads(str(raw["meta"]))
    save_raw(tmp_path / "raw.npz", raw)
    with np.load(tmp_path / "raw.npz", allow_pickle=False) as f:
        assert set(f.files) == set(raw)
        np.testing.assert_array_equal(f["emg"], raw["emg"])


def test_raw_mode_without_neural_and_end_to_end():
    from handtune.features import raw_to_session

    raw = simulate_raw("intact-semg", seed=0, trials=1, hold_s=2.0)
    assert "spike_times" not in raw and raw["emg"].shape[1] == 32
    features = raw_to_session(raw).features
    model = simulate_session("intact-semg", seed=0, trials=1, hold_s=2.0).features
    n = min(len(features), len(model))
    r = [corr(features[:n, k], model[:n, k]) for k in range(528)]
    assert np.median(r) > 0.7  # the raw signals carry the same information as the model
    ratio = features[:n].mean(axis=0) / model[:n].mean(axis=0)
    assert 0.8 < np.median(ratio) < 1.1  # and the same MAV scale
