"""The compiled Kalman filter (decoder/kernels.py) against the numpy loops it replaced: the
least-squares fit as it was written, the gain sequence in the covariance form and the clipped
recursion one numpy step per sample. Max absolute difference of the decoded states <= 1e-12
on every simulator preset and on NinaPro DB1 subjects 1-3 (skipped when ../shared/data is
absent)."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from conftest import require_ninapro
from handtune.decoder import Decoder, KalmanFilter, kernels, state_bounds, training_samples
from handtune.decoder.kalman import (
    _reduced_observation,
    covariance_gains,
    gains_and_transitions,
    stepwise_decode,
)
from handtune.evaluate import split_trials
from handtune.simulate import PRESETS, simulate_session

TOLERANCE = 1e-12
SUBJECTS = ("S1", "S2", "S3")


def reference_fit(x, z, pairs):
    """fit_kalman as it was: W and Q as differences of products (Wu et al. 2003)."""
    x1, x2 = x[:-1][pairs].T, x[1:][pairs].T
    a = x2 @ x1.T @ np.linalg.pinv(x1 @ x1.T)
    w = (x2 @ x2.T - a @ x1 @ x2.T) / x1.shape[1]
    xt, zt = x.T, z.T
    h = zt @ xt.T @ np.linalg.pinv(xt @ xt.T)
    q = (zt @ zt.T - h @ xt @ zt.T) / len(x)
    return a, (w + w.T) / 2, h, (q + q.T) / 2


def exact_fit(x, z, pairs):
    """The least-squares model in long double (64-bit mantissa), rounded to float64 at the end:
    ~2000x finer than the float64 fits, so their distance from it is their own error."""
    x, z = x.astype(np.longdouble), z.astype(np.longdouble)
    x1, x2 = x[:-1][pairs], x[1:][pairs]
    a = solve_long(x1.T @ x1, x1.T @ x2).T  # A = X2X1ᵀ (X1X1ᵀ)⁻¹, X1X1ᵀ symmetric
    h = solve_long(x.T @ x, x.T @ z).T
    r, e = x2 - x1 @ a.T, z - x @ h.T
    return tuple(m.astype(np.float64) for m in (a, r.T @ r / len(x1), h, e.T @ e / len(x)))


def solve_long(m, b):
    """m⁺ b by Gauss-Jordan elimination with partial pivoting, in m's precision, for a
    symmetric m whose null space is spanned by coordinate axes (a DOF that never moves: its
    row and column of XXᵀ are 0, and the pseudo-inverse leaves its row of the result 0)."""
    moving = np.flatnonzero(np.diag(m) != 0)
    out = np.zeros_like(b)
    out[moving] = _gauss_jordan(m[np.ix_(moving, moving)], b[moving])
    return out


def _gauss_jordan(m, b):
    m, b = m.copy(), b.copy()
    for i in range(len(m)):
        pivot = i + int(np.argmax(np.abs(m[i:, i])))
        m[[i, pivot]], b[[i, pivot]] = m[[pivot, i]], b[[pivot, i]]
        b[i] /= m[i, i]
        m[i] /= m[i, i]
        for j in range(len(m)):
            if j != i:
                b[j] -= m[j, i] * b[i]
                m[j] -= m[j, i] * m[i]
    return b


def reference_decode(a, w, h, q, z, lower, upper):
    """Covariance-form gains, then one numpy step per sample: the decode as it was."""
    gains = covariance_gains(a, w, h, q)
    transitions = (np.eye(a.shape[0]) - gains @ h) @ a
    head = min(len(gains), len(z))
    drive = z @ gains[-1].T
    drive[:head] = np.einsum("tdk,tk->td", gains[:head], z[:head])
    return stepwise_decode(transitions, drive, lower, upper)


def training_data(decoder: Decoder, session):
    aligned = session.aligned(decoder.lag_)
    index, pairs = training_samples(aligned, decoder.train_trials_)
    z = aligned.features[index][:, decoder.channels_] - decoder.baseline_[decoder.channels_]
    return aligned.kinematics[index], z, pairs


def assert_session_equivalent(session, exact=False):
    """The compiled decode against the numpy loops on the same fitted model, at the KF's
    bounds, the MKF defaults' and tuned ones; with ``exact`` also the fit against the
    long-double least squares (the float64 fit as it was, W and Q as differences of
    products, is up to 9.1e-13 away from it in the decoded states; the residual form
    fit_kalman uses now, 0.9e-14 to 1.2e-13)."""
    decoder = Decoder(channels=48).fit(session, split_trials(session, seed=0)[0])
    kf = decoder.kf_
    # What is checked is the compiled form (numba is a dependency: its absence is a fault).
    assert kernels.compiled() is not None
    assert _reduced_observation(kf.H_, kf.Q_) is not None
    x, z_train, pairs = training_data(decoder, session)
    # Today's formula to rounding: W and Q are differences of products that nearly cancel,
    # so their rounding is relative to those products (X2 X2ᵀ / M1, Z Zᵀ / M).
    x2 = x[1:][pairs]
    scales = (np.abs(kf.A_).max(), np.abs(x2.T @ x2).max() / len(x2), np.abs(kf.H_).max(),
              np.abs(z_train.T @ z_train).max() / len(z_train))
    for new, old, scale in zip((kf.A_, kf.W_, kf.H_, kf.Q_), reference_fit(x, z_train, pairs),
                               scales):
        assert np.max(np.abs(new - old)) <= 1e-13 * scale
    model = (kf.A_, kf.W_, kf.H_, kf.Q_)
    best = exact_fit(x, z_train, pairs) if exact else None
    z = decoder.observations(session.features)
    tuned = np.where(decoder.cued_, [[1.6, 0.7]], 0.0)
    clipped = 0
    for lower, upper in (state_bounds(np.ones_like(tuned)), state_bounds(decoder.gains_),
                         state_bounds(tuned)):
        fast = kf.decode(z, lower, upper)
        loop = reference_decode(*model, z, lower, upper)
        assert np.max(np.abs(fast - loop)) <= TOLERANCE
        clipped += int(np.sum((fast == lower) | (fast == upper)))
        if best is not None:
            assert np.max(np.abs(loop - reference_decode(*best, z, lower, upper))) <= 3e-13
    assert clipped > 1000, "the bounds were hardly ever active: a weak check"


@pytest.mark.parametrize("preset", sorted(PRESETS))
def test_every_preset_decodes_as_the_numpy_loop(preset):
    for seed in (0, 1):
        assert_session_equivalent(simulate_session(preset=preset, seed=seed), exact=seed == 0)


@pytest.mark.realdata
@pytest.mark.parametrize("subject", SUBJECTS)
def test_ninapro_subjects_decode_as_the_numpy_loop(subject):
    from handtune.importers import import_ninapro

    assert_session_equivalent(import_ninapro(require_ninapro() / f"{subject}_A1_E1.mat"),
                              exact=True)


def model(d=3, k=12, steps_scale=1.0, seed=0):
    """A random Kalman model: stable A, W and Q positive definite, H of full rank."""
    rng = np.random.default_rng(seed)
    a = 0.9 * np.eye(d) + 0.02 * rng.normal(size=(d, d))
    g = rng.normal(size=(d, d))
    w = 1e-3 * steps_scale * (g @ g.T + d * np.eye(d))
    h = rng.normal(size=(k, d))
    g = rng.normal(size=(k, k))
    q = g @ g.T / k + np.eye(k)
    return a, w, h, q


def test_gain_recursion_equals_the_covariance_form_past_its_first_allocation():
    a, w, h, q = model(d=3, k=12, steps_scale=1e-3)  # slow convergence: > 512 gain steps
    a = 0.999 * np.eye(3)
    gains, transitions = gains_and_transitions(a, w, h, q)
    reference = covariance_gains(a, w, h, q)
    assert len(reference) > kernels._INITIAL_STEPS
    n = min(len(gains), len(reference))
    assert abs(len(gains) - len(reference)) <= 3  # the stop can differ by rounding
    assert np.max(np.abs(gains[:n] - reference[:n])) <= 1e-12 * np.max(np.abs(reference))
    np.testing.assert_allclose(transitions, (np.eye(3) - gains @ h) @ a, atol=1e-12)


def test_fewer_channels_than_dofs():
    a, w, h, q = model(d=4, k=2, seed=1)
    gains, _ = gains_and_transitions(a, w, h, q)
    reference = covariance_gains(a, w, h, q)
    n = min(len(gains), len(reference))
    assert gains.shape[1:] == (4, 2)
    assert np.max(np.abs(gains[:n] - reference[:n])) <= 1e-12 * np.max(np.abs(reference))


def test_ill_conditioned_noise_takes_the_covariance_form_exactly():
    a, w, h, q = model(d=3, k=6, seed=2)
    q[:, 0] = q[:, 1] = q[0] = q[1] = 0.0
    q[0, 0] = q[1, 1] = 1.0
    q[0, 1] = q[1, 0] = 1.0 - 1e-9  # two channels almost the same: cond(Q) ~ 1e9
    assert _reduced_observation(h, q) is None
    gains, transitions = gains_and_transitions(a, w, h, q)
    np.testing.assert_array_equal(gains, covariance_gains(a, w, h, q))
    np.testing.assert_array_equal(transitions, (np.eye(3) - gains @ h) @ a)


def test_without_numba_decode_is_the_numpy_loop_exactly(monkeypatch):
    a, w, h, q = model(d=3, k=12, seed=3)
    rng = np.random.default_rng(3)
    z = 3.0 * rng.normal(size=(4000, 12)) + np.sin(np.arange(4000) / 40.0)[:, None] * 5.0
    lower, upper = np.array([-0.3, -1.0, -0.2]), np.array([0.25, 0.1, 1.0])
    compiled = KalmanFilter.from_matrices(a, w, h, q).decode(z, lower, upper)
    monkeypatch.setattr(kernels, "compiled", lambda: None)
    fallback_kf = KalmanFilter.from_matrices(a, w, h, q)
    fallback = fallback_kf.decode(z, lower, upper)
    np.testing.assert_array_equal(fallback, reference_decode(a, w, h, q, z, lower, upper))
    np.testing.assert_array_equal(fallback_kf.gains_, covariance_gains(a, w, h, q))
    assert np.max(np.abs(compiled - fallback)) <= TOLERANCE
    assert np.any(fallback == lower) and np.any(fallback == upper)


def test_non_finite_features_propagate_as_in_numpy():
    a, w, h, q = model(d=3, k=12, seed=4)
    kf = KalmanFilter.from_matrices(a, w, h, q)
    z = np.random.default_rng(4).normal(size=(600, 12))
    z[300, 2] = np.nan
    z[450, 5] = np.inf
    fast = kf.decode(z)
    reference = stepwise_decode(kf.transitions_, kf.drive(z), -np.ones(3), np.ones(3))
    np.testing.assert_array_equal(np.isnan(fast), np.isnan(reference))
    assert np.isnan(fast[300:]).all() and np.isfinite(fast[:300]).all()


def test_the_stepper_imports_without_numba():
    code = ("import sys; from handtune.decoder.step import DecoderStepper; "
            "import handtune.decoder.kalman; "
            "print('numba' in sys.modules, 'scipy' in sys.modules)")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          check=True, timeout=120)
    assert done.stdout.split() == ["False", "False"]
