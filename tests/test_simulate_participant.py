"""Synthetic participants: identity, channel layout, signal properties, stream == batch."""

from __future__ import annotations

import numpy as np
import pytest

from handtune.simulate import (
    PRESETS,
    Participant,
    cue_trajectory,
    movement_target,
    simulate_session,
)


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
            assert (
                emg_best[weakest] < 0.4 and r[kinds == "neural", weakest].max() > emg_best[weakest]
            )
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


def test_participant_rejects_bad_input():
    p = Participant.from_preset("amputee-emg", 0)
    with pytest.raises(ValueError, match="intent"):
        p.features(np.zeros((10, 5)))
    with pytest.raises(ValueError, match="intent"):
        p.stream().step(np.full(6, np.nan))
    with pytest.raises(ValueError, match="preset"):
        Participant.from_preset("amputee-xyz")
