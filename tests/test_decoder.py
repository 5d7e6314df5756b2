"""Kalman filter, channel selection, output modification and the trained Decoder."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from conftest import make_session, require_ninapro
from handtune.decoder import (
    Decoder,
    KalmanFilter,
    default_parameters,
    effective_gains,
    estimate_lag,
    modify,
    select_channels,
    state_bounds,
    training_samples,
)


def random_walk_data(t=3000, d=3, c=12, informative=4, seed=0):
    rng = np.random.default_rng(seed)
    x = np.clip(np.cumsum(rng.normal(0, 0.05, (t, d)), axis=0) * 0.3, -1, 1)
    h = rng.normal(size=(c, d))
    h[informative:] = 0.0
    z = x @ h.T + rng.normal(size=(t, c))
    return x, z, h


def textbook_decode(kf, z, lower=-np.inf, upper=np.inf, x0=None):
    """The per-step Kalman loop of Wu et al. (2003), state clipped after every update."""
    a, w, h, q = kf.A_, kf.W_, kf.H_, kf.Q_
    d = a.shape[0]
    x = np.zeros(d) if x0 is None else x0.copy()
    p = np.zeros((d, d))
    out = []
    for zt in z:
        x_prior = a @ x
        p_prior = a @ p @ a.T + w
        k = p_prior @ h.T @ np.linalg.inv(h @ p_prior @ h.T + q)
        x = x_prior + k @ (zt - h @ x_prior)
        p = (np.eye(d) - k @ h) @ p_prior
        x = np.clip(x, lower, upper)
        out.append(x)
    return np.array(out)


# -- Kalman filter -------------------------------------------------------------------------
def test_fit_matches_the_least_squares_formulas():
    x, z, _ = random_walk_data()
    kf = KalmanFilter().fit(x, z)
    x1, x2 = x[:-1].T, x[1:].T
    a = x2 @ x1.T @ np.linalg.inv(x1 @ x1.T)
    np.testing.assert_allclose(kf.A_, a, atol=1e-12)
    residual = x2 - a @ x1
    np.testing.assert_allclose(kf.W_, residual @ residual.T / x1.shape[1], atol=1e-12)
    h = z.T @ x @ np.linalg.inv(x.T @ x)
    np.testing.assert_allclose(kf.H_, h, atol=1e-10)
    r = z.T - h @ x.T
    np.testing.assert_allclose(kf.Q_, r @ r.T / len(x), atol=1e-10)


def test_decode_equals_the_textbook_loop_clipped():
    x, z, _ = random_walk_data()
    kf = KalmanFilter().fit(x, z)
    lower, upper = np.array([-0.2, -1.0, -0.5]), np.array([0.3, 0.1, 1.0])
    fast = kf.decode(z, lower, upper)
    slow = textbook_decode(kf, z, lower, upper)
    np.testing.assert_allclose(fast, slow, atol=1e-9)
    assert np.any(fast == upper) and np.any(fast == lower), "the bounds were never reached"


def test_stepper_equals_batch_decode_step_for_step():
    x, z, _ = random_walk_data()
    kf = KalmanFilter().fit(x, z)
    batch = kf.decode(z, -0.5, 0.5)
    stepper = kf.stepper(-0.5, 0.5)
    live = np.array([stepper.step(frame) for frame in z])
    np.testing.assert_allclose(live, batch, atol=1e-12)


def test_stepper_bounds_change_on_the_next_step():
    x, z, _ = random_walk_data()
    kf = KalmanFilter().fit(x, z)
    stepper = kf.stepper()
    for frame in z[:100]:
        stepper.step(frame)
    stepper.set_bounds(-0.01, 0.01)
    assert np.all(np.abs(stepper.step(z[100])) <= 0.01)


def test_pairs_exclude_transitions_across_segments():
    x, z, _ = random_walk_data(t=400)
    pairs = np.ones(399, dtype=bool)
    pairs[199] = False  # samples 199 -> 200 are not consecutive
    kf = KalmanFilter().fit(x, z, pairs)
    x1 = np.concatenate([x[:199], x[200:-1]]).T
    x2 = np.concatenate([x[1:200], x[201:]]).T
    np.testing.assert_allclose(kf.A_, x2 @ x1.T @ np.linalg.inv(x1 @ x1.T), atol=1e-12)


def test_a_dof_that_never_moves_does_not_break_training():
    x, z, _ = random_walk_data()
    x[:, 1] = 0.0
    kf = KalmanFilter().fit(x, z)
    out = kf.decode(z)
    assert np.all(np.isfinite(out))
    np.testing.assert_allclose(out[:, 1], 0.0, atol=1e-12)


def test_decode_before_fit_and_wrong_shape_raise():
    with pytest.raises(RuntimeError, match="not fitted"):
        KalmanFilter().decode(np.zeros((3, 2)))
    x, z, _ = random_walk_data(t=100)
    kf = KalmanFilter().fit(x, z)
    with pytest.raises(ValueError, match=r"expected shape \(T, 12\)"):
        kf.decode(z[:, :5])


def test_against_neural_decoding_kalman_filter_decoder():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        neural_decoding = pytest.importorskip("Neural_Decoding.decoders")
    x, z, _ = random_walk_data(t=2000)
    reference = neural_decoding.KalmanFilterDecoder(C=1)
    reference.fit(z, x)
    a, w, h, q = (np.asarray(m) for m in reference.model)
    kf = KalmanFilter().fit(x, z)
    for ours, theirs in ((kf.A_, a), (kf.W_, w), (kf.H_, h), (kf.Q_, q)):
        np.testing.assert_allclose(ours, theirs, rtol=1e-8, atol=1e-10)
    # Their decoder starts at the true first state and consumes z[1:]; start both at rest.
    x_test, z_test, _ = random_walk_data(t=500, seed=1)
    x_test[0] = 0.0
    theirs = reference.predict(z_test, x_test)
    ours = kf.decode(z_test[1:], -np.inf, np.inf)
    np.testing.assert_allclose(ours, theirs[1:], atol=1e-8)


# -- channel selection ---------------------------------------------------------------------
def direct_gram_schmidt(x, z, k):
    """The selection written out on the data, as docs/design.md, "Channel selection", states it."""
    x = x - x.mean(axis=0)
    z = z - z.mean(axis=0)
    z = z / np.linalg.norm(z, axis=0)
    e = np.zeros_like(x)
    chosen = []
    for _ in range(k):
        r = x - e
        rn = r / np.linalg.norm(r, axis=0)
        score = np.abs(z.T @ rn)
        score[chosen] = -1
        best = int(np.unravel_index(np.argmax(score), score.shape)[0])
        q = z[:, best].copy()
        e += np.outer(q, q @ r) / (q @ q)
        z = z - np.outer(q, q @ z) / (q @ q)
        norms = np.linalg.norm(z, axis=0)
        z = z / np.where(norms > 1e-12, norms, 1.0)
        z[:, best] = 0
        chosen.append(best)
    return chosen


def test_selection_picks_informative_channels_first_and_never_repeats():
    x, z, _ = random_walk_data(c=40, informative=6)
    chosen = select_channels(x, z, k=10)
    assert len(chosen) == len(set(chosen)) == 10
    assert set(chosen[:6]) == set(range(6))


def test_selection_equals_the_direct_formulation():
    x, z, _ = random_walk_data(c=30, informative=8, seed=3)
    assert select_channels(x, z, k=15) == direct_gram_schmidt(x, z, 15)


def test_selection_skips_duplicate_and_constant_columns():
    x, z, _ = random_walk_data(c=6, informative=3)
    z = np.column_stack([z, z[:, 0], np.ones(len(z))])  # column 6 duplicates 0, 7 is constant
    chosen = select_channels(x, z, k=8)
    assert 7 not in chosen
    assert not ({0, 6} <= set(chosen))
    assert len(chosen) == len(set(chosen)) <= 7


# -- output modification -------------------------------------------------------------------
X = np.linspace(-1.2, 1.2, 241)[:, None].repeat(2, axis=1)
T = np.array([[0.2, 0.3], [0.1, 0.0]])
G = np.array([[1.0, 2.0], [1.5, 0.7]])


def test_modify_hand_computed_values():
    # Columns are DOFs: DOF 0 has t = (0.2, 0.3), g = (1, 2); DOF 1 has t = (0.1, 0), g = (1.5, 0.7).
    x = np.array([[0.5, -0.5], [0.1, 0.05], [-0.2, 0.9]])
    y = modify(x, T, G)
    assert y[0, 0] == pytest.approx((0.5 * 1.0 - 0.2) / 0.8)
    assert y[0, 1] == pytest.approx(-0.5 * 0.7)
    assert y[1, 0] == 0.0  # 0.1 is inside the 0.2 threshold
    assert y[1, 1] == 0.0  # 0.05 * 1.5 < 0.1
    assert y[2, 0] == pytest.approx((-0.2 * 2.0 + 0.3) / 0.7)
    assert y[2, 1] == 1.0  # (0.9 * 1.5 - 0.1) / 0.9 > 1 is clipped


def test_modify_keeps_sign_is_monotone_bounded_and_zero_inside_threshold():
    thresholds = np.array([[0.2, 0.1], [0.3, 0.25]])
    gains = np.array([[1.0, 1.5], [2.0, 0.7]])
    y = modify(X, thresholds, gains)
    assert np.all(np.sign(y) * np.sign(X) >= 0)
    assert np.all(np.diff(y, axis=0) >= 0)
    assert np.all(np.abs(y) <= 1.0)
    for d in range(2):
        pos_dead = (X[:, d] >= 0) & (X[:, d] * gains[d, 0] <= thresholds[d, 0])
        neg_dead = (X[:, d] < 0) & (-X[:, d] * gains[d, 1] <= thresholds[d, 1])
        assert np.all(y[pos_dead | neg_dead, d] == 0.0)


def test_gain_comes_before_the_threshold():
    # x = 0.15 with t = 0.2 and g = 2: gain first gives (0.3 - 0.2)/0.8; threshold first gives 0.
    y = modify(np.array([[0.15]]), np.array([[0.2, 0.2]]), np.array([[2.0, 1.0]]))
    assert y[0, 0] == pytest.approx(0.125)


def test_zero_gain_disables_a_direction():
    y = modify(X, np.array([[0.2, 0.2], [0.0, 0.0]]), np.array([[0.0, 1.0], [1.0, 0.0]]))
    assert np.all(y[X[:, 0] > 0, 0] == 0) and np.any(y[X[:, 0] < 0, 0] < 0)
    assert np.all(y[X[:, 1] < 0, 1] == 0) and np.any(y[X[:, 1] > 0, 1] > 0)


def test_state_bounds_are_inverse_gains():
    lower, upper = state_bounds(np.array([[2.0, 4.0], [0.0, 0.5]]))
    np.testing.assert_allclose(lower, [-0.25, -2.0])
    np.testing.assert_allclose(upper, [0.5, 1.0])
    with pytest.raises(ValueError, match="gains"):
        state_bounds(np.array([[-1.0, 1.0]]))


def test_defaults_disable_uncued_directions():
    thresholds, gains = default_parameters(np.array([[True, False], [True, True]]))
    np.testing.assert_array_equal(thresholds, 0.2)
    np.testing.assert_array_equal(gains, [[1.0, 0.0], [1.0, 1.0]])
    np.testing.assert_array_equal(effective_gains(gains, [False, True]), [[0, 0], [1, 1]])


# -- lag and the trained decoder -----------------------------------------------------------
def test_estimate_lag_finds_a_known_delay():
    session = make_session(n_trials=8, n_channels=6)
    features = np.zeros_like(session.features)
    features[7:] = session.features[:-7]
    assert estimate_lag(session.kinematics, features, 30.0) == 7


def test_decoder_fit_decode_and_json_round_trip():
    session = make_session(n_trials=8, n_channels=10)
    decoder = Decoder(channels=4).fit(session, train_trials=[0, 1, 2, 3])
    assert len(decoder.channels_) == 4
    assert decoder.kf_.H_.shape == (4, 2)
    np.testing.assert_array_equal(decoder.cued_, [[True, True], [True, True]])
    out = decoder.decode(session.features)
    assert out.shape == (session.n_samples, 2)
    corr = np.corrcoef(out[:, 0], session.kinematics[:, 0])[0, 1]
    assert corr > 0.7
    restored = Decoder.from_json(decoder.to_json())
    np.testing.assert_array_equal(restored.decode(session.features), out)
    np.testing.assert_array_equal(restored.predict(session.features), decoder.predict(session.features))
    stepper = restored.stepper()
    live = np.array([stepper.step(f) for f in session.features])
    np.testing.assert_allclose(live, out, atol=1e-12)


def test_decoder_disables_directions_its_training_trials_never_cue():
    session = make_session(n_trials=8, n_channels=10)
    decoder = Decoder(channels=4).fit(session, train_trials=[0, 1])  # only positive cues
    np.testing.assert_array_equal(decoder.gains_, [[1.0, 0.0], [1.0, 0.0]])


def test_training_pairs_stay_inside_each_trial_segment():
    session = make_session(n_trials=4)
    index, pairs = training_samples(session, [1, 2])  # adjacent: segments [60, 110), [110, 160)
    np.testing.assert_array_equal(index, np.arange(60, 160))
    assert pairs.shape == (99,)
    assert not pairs[49]  # 109 -> 110 crosses from trial 1's segment into trial 2's
    assert pairs.sum() == 98
    index, pairs = training_samples(session, [0, 2])  # apart: 59 -> 110 is no pair either
    assert not pairs[59] and pairs.sum() == len(index) - 2


def test_decoder_json_rejects_mismatched_matrices():
    session = make_session(n_trials=8, n_channels=10)
    data = Decoder(channels=4).fit(session).to_dict()
    data["kalman"]["W"] = [[1.0]]
    with pytest.raises(ValueError, match=r"^decoder: kalman.W: shape \(1, 1\), expected \(2, 2\)"):
        Decoder.from_dict(data)
    data = Decoder(channels=4).fit(session).to_dict()
    data["kalman"]["Q"][0][0] = float("nan")
    with pytest.raises(ValueError, match="^decoder: kalman.Q: 1 non-finite values"):
        Decoder.from_dict(data)


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("version", True, "version True is not 1"),
        ("channels", -5, r"channels: -5 is outside \[1, "),
        ("channels", 3, "channels: 3, but 4 channels are selected"),
        ("channels", float("inf"), "channels: expected an integer"),
        ("channels", "abc", "channels: expected an integer"),
        ("lag_samples", -100, "lag_samples: -100 is outside"),
        ("lag_samples", 10**30, "lag_samples: .* is outside"),
        ("rate_hz", 0, r"rate_hz: 0 is outside \[0.001, 1000000.0\]"),
        ("rate_hz", -30.0, "rate_hz: -30.0 is outside"),
        ("rate_hz", 10**400, "rate_hz: expected a finite number"),
        ("rate_hz", float("nan"), "rate_hz: expected a finite number"),
        ("rate_hz", "nan", "rate_hz: expected a finite number"),
        ("timings_s", {"a": float("nan")}, "timings_s: expected an object of seconds"),
        ("timings_s", {"a": "x"}, "timings_s: expected an object of seconds"),
        ("timings_s", {"a": 1e308, "b": 1e308}, "timings_s: expected an object of seconds"),
        ("train_trials", [10**400], r"train_trials: values must be in \[0, "),
        ("baseline", [10**400] * 10, r"baseline: expected a \(10,\) array of numbers"),
        ("baseline", [1e300] * 10, "baseline: values beyond"),
        ("thresholds", [[10**400, 0.2], [0.2, 0.2]], r"thresholds: expected a \(2, 2\) array"),
        ("thresholds", [[1.0, 0.2], [0.2, 0.2]], r"thresholds: must be finite and in \[0, 1\)"),
        ("selected_channels", [0, 0, 1, 2], "selected_channels: repeated values"),
        ("selected_channels", [0, 1, 2, 2**70], r"selected_channels: values must be in \[0, 10\)"),
        ("selected_channels", [0, 1, 2, 3.5], "selected_channels: expected a list of integers"),
        ("selected_channels", [0, 1, 2, True], "selected_channels: expected a list of integers"),
        ("train_trials", [], "train_trials: empty"),
        ("train_trials", [-1, -2], r"train_trials: values must be in \[0"),
        ("dof_names", ["a", "a"], "dof_names: repeated names"),
        ("channel_kinds", ["ecg"] * 10, "channel_kinds: unknown"),
        ("cued", [[1, 0], [1, 0]], r"cued: expected a \(2, 2\) array of true/false"),
        ("kalman", [1, 2], "kalman: expected an object with A, W, H and Q"),
        ("thresholds", [[0.2, 0.2]], r"thresholds: shape \(1, 2\), expected \(2, 2\)"),
        ("gains", [[1.0, -1.0], [1.0, 1.0]], "gains"),
    ],
)
def test_decoder_json_names_the_bad_field(field, value, message):
    session = make_session(n_trials=8, n_channels=10)
    data = Decoder(channels=4).fit(session).to_dict()
    data[field] = value
    with pytest.raises(ValueError, match=f"^decoder: {message}"):
        Decoder.from_dict(data)


def test_decoder_json_names_a_bad_matrix_entry():
    session = make_session(n_trials=8, n_channels=10)
    data = Decoder(channels=4).fit(session).to_dict()
    data["kalman"]["A"] = [["a", 0.0], [0.0, 1.0]]
    with pytest.raises(ValueError, match=r"kalman.A: expected a \(2, 2\) array of numbers"):
        Decoder.from_dict(data)


def test_decoder_json_rejects_garbage():
    with pytest.raises(ValueError, match="not valid JSON"):
        Decoder.from_json("{nope")
    with pytest.raises(ValueError, match="not a handtune-decoder"):
        Decoder.from_json('{"format": "other"}')


def test_real_data_decoder_follows_held_out_cue_on_every_cued_dof():
    """NinaPro DB1 (Atzori et al. 2014): trained on half the repetitions of each movement, the
    filter state correlates with the held-out cue on every cued DOF (10 envelope channels and a
    linear decoder: r is modest, 0.2-0.6, but clearly positive on ~3000 held-out samples)."""
    folder = require_ninapro()
    from handtune.evaluate import split_trials
    from handtune.importers import import_ninapro

    for path in sorted(folder.glob("S*_A1_E1.mat")):
        session = import_ninapro(path)
        train, test = split_trials(session, seed=0)
        decoder = Decoder(channels=10).fit(session, train_trials=train)
        out = decoder.decode(session.features)
        aligned = session.aligned(decoder.lag_)
        index = np.concatenate([np.arange(a, b) for a, b in aligned.segments()[test]])
        cued = np.flatnonzero(aligned.intended()[test].any(axis=0))
        assert list(cued) == [0, 1, 2, 3], "thumb, thumb abduction, index and middle are cued"
        r = [np.corrcoef(out[index, d], aligned.kinematics[index, d])[0, 1] for d in cued]
        assert min(r) > 0.15, f"{path.name}: per-DOF r = {np.round(r, 2)}"
        assert np.mean(r) > 0.3, f"{path.name}: per-DOF r = {np.round(r, 2)}"


def test_training_on_a_cue_that_never_moves_is_a_clear_error():
    base = make_session(n_trials=4, n_channels=5)
    still = make_session(n_trials=4, n_channels=5, kinematics=np.zeros_like(base.kinematics))
    with pytest.raises(ValueError, match=r"^selection: no channel explains any of the cue in "
                                         r"the 4 training trials"):
        Decoder(channels=3).fit(still)


def test_decoder_remembers_its_session_and_scoring_another_is_refused():
    from handtune.evaluate import optimize_decoder

    session, other = make_session(n_trials=8, seed=0), make_session(n_trials=8, seed=1)
    assert session.fingerprint() == make_session(n_trials=8, seed=0).fingerprint()
    assert session.fingerprint() != other.fingerprint()  # same cue, other features
    decoder = Decoder(channels=4).fit(session, train_trials=[0, 1, 2, 3])
    again = Decoder.from_json(decoder.to_json())
    assert again.session_fingerprint_ == decoder.session_fingerprint_ == session.fingerprint()
    with pytest.raises(ValueError, match="^session: not the one this decoder was trained on"):
        optimize_decoder(again, other)
    optimize_decoder(again, other, trials=[4, 5, 6, 7])  # explicit trials: the caller's call
    older = decoder.to_dict()
    del older["session_fingerprint"]  # files written before the field existed still load
    assert Decoder.from_dict(older).session_fingerprint_ is None
