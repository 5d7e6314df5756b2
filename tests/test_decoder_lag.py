"""The one lag search (FFT cross-correlation, exact argmax) and the BLAS thread limit of the
decoder's and the optimiser's entry points."""

from __future__ import annotations

import threading

import numpy as np
import pytest
from threadpoolctl import threadpool_info, threadpool_limits

from conftest import make_session
from handtune.decoder import Decoder, kalman, model, threads
from handtune.decoder.lag import (
    MAX_LAG_S,
    best_lag,
    direct_lag_scores,
    estimate_lag,
    lag_scores,
    max_lag_samples,
)
from handtune.evaluate import optimize_decoder, split_trials
from handtune.live import cross_lag, make_plan, task
from handtune.live.task import TaskConfig
from handtune.simulate import MOVEMENTS_13, simulate_session


# -- references: the direct computations the FFT search replaced --------------------------
def reference_scores(a, b, max_lag):
    """One dot product per lag, the formula best_lag must reproduce bit for bit."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    n = len(a)
    scores = []
    for lag in range(int(min(max_lag, n - 2)) + 1):
        x, y = a[: n - lag].ravel(), b[lag:].ravel()
        scores.append(np.dot(x, y) / (np.linalg.norm(x) * np.linalg.norm(y) + 1e-300))
    return np.array(scores)


def reference_lag(a, b, max_lag):
    scores = reference_scores(a, b, max_lag)
    return int(np.argmax(scores)) if len(scores) else 0


def old_estimate_lag(kinematics, features, rate_hz, max_lag_s=1.0):
    """estimate_lag as it was before the FFT (one normalised dot product per lag)."""
    cue = np.abs(np.asarray(kinematics, dtype=np.float64)).sum(axis=1)
    z = np.asarray(features, dtype=np.float64)
    std = z.std(axis=0)
    informative = std > 0
    if not informative.any() or cue.std() == 0:
        return 0
    activity = ((z[:, informative] - z[:, informative].mean(axis=0)) / std[informative]).sum(axis=1)
    cue = cue - cue.mean()
    activity = activity - activity.mean()
    n = len(cue)
    max_lag = int(min(round(max_lag_s * rate_hz), n - 2))
    scores = np.array(
        [
            np.dot(cue[: n - lag], activity[lag:])
            / (np.linalg.norm(cue[: n - lag]) * np.linalg.norm(activity[lag:]) + 1e-300)
            for lag in range(max_lag + 1)
        ]
    )
    return int(np.argmax(scores))


def old_cross_lag(command, target, rate_hz, max_lag_s=1.0):
    """The task's cross_lag as it was before the FFT."""
    command = np.asarray(command, dtype=np.float64)
    target = np.asarray(target, dtype=np.float64)
    c = np.nan_to_num(command - np.nanmean(command, axis=0))
    g = np.nan_to_num(target - np.nanmean(target, axis=0))
    n = len(c)
    best, best_score = 0, -np.inf
    for lag in range(int(min(round(max_lag_s * rate_hz), n - 2)) + 1):
        a, b = g[: n - lag], c[lag:]
        score = np.sum(a * b) / (np.linalg.norm(a) * np.linalg.norm(b) + 1e-300)
        if score > best_score:
            best, best_score = lag, score
    return best


def random_pair(rng):
    """Signals of many kinds: noise, random walks, delayed noisy copies (inside, at and past
    the bound), small integers and square waves (exact and near ties), sparse spikes."""
    n = int(rng.integers(3, 400))
    shape = (n,) if rng.random() < 0.4 else (n, int(rng.integers(1, 7)))
    max_lag = int(rng.integers(0, n + 4))
    kind = rng.choice(["noise", "walk", "delayed", "integers", "square", "sparse"])
    if kind == "noise":
        a, b = rng.normal(size=shape), rng.normal(size=shape)
    elif kind == "walk":
        a, b = np.cumsum(rng.normal(size=shape), 0), np.cumsum(rng.normal(size=shape), 0)
    elif kind == "delayed":
        a = np.cumsum(rng.normal(size=shape), 0)
        delay = int(rng.integers(0, max(min(max_lag + 3, n - 1), 1)))
        b = np.zeros_like(a)
        b[delay:] = a[: n - delay]
        b += rng.normal(0, float(rng.choice([0.0, 0.01, 1.0])), size=shape)
    elif kind == "integers":
        a, b = rng.integers(-2, 3, size=shape) * 1.0, rng.integers(-2, 3, size=shape) * 1.0
    elif kind == "square":
        period = int(rng.integers(1, 8))
        wave = np.where((np.arange(n) // period) % 2 == 0, 1.0, -1.0)
        a = np.broadcast_to(wave.reshape((n,) + (1,) * (len(shape) - 1)), shape).copy()
        b = a.copy() if rng.random() < 0.5 else np.roll(a, int(rng.integers(0, 2 * period)), 0)
    else:
        a = rng.normal(size=shape) * (rng.random(shape) < 0.05)
        b = rng.normal(size=shape) * (rng.random(shape) < 0.05)
    return a, b, max_lag


# -- the FFT correlation against the direct one ------------------------------------------
def test_best_lag_is_the_direct_argmax_on_many_random_signals():
    rng = np.random.default_rng(0)
    for _ in range(600):
        a, b, max_lag = random_pair(rng)
        expected = reference_lag(a, b, max_lag)
        assert best_lag(a, b, max_lag) == expected
        np.testing.assert_allclose(lag_scores(a, b, max_lag), reference_scores(a, b, max_lag),
                                   rtol=0, atol=1e-9)
        np.testing.assert_array_equal(direct_lag_scores(a, b, max_lag),
                                      reference_scores(a, b, max_lag))


def test_ties_resolve_as_the_direct_computation_does():
    # A square wave against itself scores 1 at every multiple of its period, up to rounding:
    # the lag returned is the one the direct computation rounds highest (the first if equal).
    for n, period in ((97, 3), (300, 5), (64, 1), (1000, 2)):
        wave = np.where((np.arange(n) // period) % 2 == 0, 1.0, -1.0)
        for signal in (wave, np.stack([wave, -wave, wave], axis=1)):
            max_lag = 6 * period
            assert best_lag(signal, signal, max_lag) == reference_lag(signal, signal, max_lag)
    flat = np.ones(50)  # every lag scores 1 but for the rounding of sqrt(n - L)²
    assert best_lag(flat, flat, 10) == reference_lag(flat, flat, 10)
    twice = np.r_[np.zeros(5), np.ones(40), np.zeros(5)]  # numerators and norms tie exactly
    assert best_lag(twice, twice[::-1], 10) == reference_lag(twice, twice[::-1], 10)


def test_the_lag_at_the_bound_and_past_it():
    rng = np.random.default_rng(1)
    a = np.cumsum(rng.normal(size=(600, 3)), axis=0)
    a -= a.mean(axis=0)
    for delay in (0, 1, 29, 30):
        b = np.zeros_like(a)
        b[delay:] = a[: len(a) - delay]
        assert best_lag(a, b, 30) == delay
    b = np.zeros_like(a)
    b[45:] = a[:-45]
    assert best_lag(a, b, 30) == reference_lag(a, b, 30)
    assert best_lag(a, b, 60) == 45


def test_constant_zero_and_short_signals():
    rng = np.random.default_rng(2)
    noise = rng.normal(size=40)
    for n in (0, 1, 2):
        assert best_lag(np.zeros(n), np.zeros(n), 30) == 0
        assert lag_scores(np.ones(n), np.ones(n), 30).shape == (max(n - 1, 0),)
    assert best_lag(noise[:3], noise[1:4], 30) == reference_lag(noise[:3], noise[1:4], 30)
    assert len(lag_scores(noise[:3], noise[:3], 30)) == 2  # lags 0 and 1 (clipped to T - 2)
    zeros = np.zeros(40)
    assert best_lag(zeros, noise, 30) == best_lag(noise, zeros, 30) == 0
    np.testing.assert_array_equal(lag_scores(zeros, zeros, 30), 0.0)
    late = np.r_[np.zeros(35), noise[:5]]  # zero on every overlap of the longer lags
    assert best_lag(noise, late, 30) == reference_lag(noise, late, 30)
    with pytest.raises(ValueError, match="one shape"):
        best_lag(np.zeros(10), np.zeros((10, 2)), 3)


def test_max_lag_is_defined_once():
    assert MAX_LAG_S == 1.0 and max_lag_samples(30.0) == 30 and max_lag_samples(100.0) == 100
    assert task.MAX_LAG_S is MAX_LAG_S  # the task imports it


# -- the decoder's lag and the task's lag, against what they were ------------------------
def test_estimate_lag_equals_the_old_direct_search():
    rng = np.random.default_rng(3)
    for seed in range(20):
        session = make_session(n_trials=6, n_channels=8, seed=seed)
        delay = int(rng.integers(0, 33))
        features = np.zeros_like(session.features)
        features[delay:] = session.features[: len(features) - delay]
        features[:, 0] = 2.5  # a constant column is left out
        for rate in (30.0, 10.0):
            assert estimate_lag(session.kinematics, features, rate) == old_estimate_lag(
                session.kinematics, features, rate
            )
    session = make_session()
    assert estimate_lag(session.kinematics, np.ones_like(session.features), 30.0) == 0
    assert estimate_lag(np.zeros_like(session.kinematics), session.features, 30.0) == 0
    with_nan = session.features.copy()
    with_nan[3, 1] = np.nan  # left out, as the std test always left it out
    assert estimate_lag(session.kinematics, with_nan, 30.0) == old_estimate_lag(
        session.kinematics, with_nan, 30.0)


def test_estimate_lag_on_the_standard_session():
    session = simulate_session(preset="amputee-emg", seed=0)
    train = split_trials(session, seed=0)[0]
    index, _ = model.training_samples(session, np.unique(train))
    kinematics, features = session.kinematics[index], session.features[index]
    lag = estimate_lag(kinematics, features, session.rate_hz)
    assert lag == old_estimate_lag(kinematics, features, session.rate_hz)
    assert 0 < lag < 30


def test_cross_lag_equals_the_old_direct_search():
    cfg = TaskConfig(movements=tuple((label, tuple(v)) for label, v in MOVEMENTS_13[:4]),
                     trials=2)
    plan = make_plan(cfg, ("thumb_flex", "thumb_abd", "index_flex", "middle_flex",
                           "wrist_flex", "wrist_pron"), 30.0)
    rng = np.random.default_rng(4)
    for delay in (0, 5, 17, 30, 40):
        command = np.zeros_like(plan.target)
        command[delay:] = plan.target[: len(command) - delay]
        command += rng.normal(0, 0.05, size=command.shape)
        command[rng.random(len(command)) < 0.02] = np.nan  # dropped slots
        assert cross_lag(command, plan.target, 30.0) == old_cross_lag(command, plan.target, 30.0)
    assert cross_lag(np.zeros_like(plan.target), plan.target, 30.0) == 0


# -- one BLAS thread inside the entry points ---------------------------------------------
def blas_threads_now():
    return [lib["num_threads"] for lib in threadpool_info() if lib["user_api"] == "blas"]


@pytest.fixture
def two_blas_threads():
    """BLAS at 2 threads around the test (skipped where BLAS has one thread only)."""
    with threadpool_limits(2, user_api="blas"):
        if not any(n > 1 for n in blas_threads_now()):
            pytest.skip("BLAS runs one thread here: nothing to limit")
        yield blas_threads_now()


def spy(monkeypatch, owner, name, seen):
    real = getattr(owner, name)

    def recording(*args, **kwargs):
        seen.append(blas_threads_now())
        return real(*args, **kwargs)

    monkeypatch.setattr(owner, name, recording)


def test_fit_and_decode_run_with_one_blas_thread(monkeypatch, two_blas_threads):
    seen: list[list[int]] = []
    spy(monkeypatch, model, "select_channels", seen)
    spy(monkeypatch, kalman.KalmanFilter, "decode", seen)
    session = make_session(n_trials=8, n_channels=10)
    decoder = Decoder(channels=4).fit(session)
    decoder.decode(session.features)
    assert len(seen) == 2 and all(n == 1 for counts in seen for n in counts)
    assert blas_threads_now() == two_blas_threads  # restored on the way out


def test_the_optimiser_runs_with_one_blas_thread(monkeypatch, two_blas_threads):
    session = make_session(n_trials=8, n_channels=10)
    decoder = Decoder(channels=4).fit(session, [0, 1, 2, 3])
    seen: list[list[int]] = []
    spy(monkeypatch, kalman.KalmanFilter, "decode", seen)  # the scorer's cache
    optimize_decoder(decoder, session)
    assert seen and all(n == 1 for counts in seen for n in counts)
    assert blas_threads_now() == two_blas_threads


def test_a_large_fit_keeps_its_blas_threads(monkeypatch, two_blas_threads):
    seen: list[list[int]] = []
    spy(monkeypatch, model, "select_channels", seen)
    monkeypatch.setattr(threads, "LARGE_PROBLEM", 100)  # the small session counts as large
    Decoder(channels=4).fit(make_session(n_trials=8, n_channels=10))
    assert seen == [two_blas_threads]


def test_the_limit_is_shared_by_nested_and_concurrent_entries(two_blas_threads):
    with threads.blas_threads():
        with threads.blas_threads():
            assert set(blas_threads_now()) == {1}
        assert set(blas_threads_now()) == {1}
    assert blas_threads_now() == two_blas_threads
    # A enters, B enters, A leaves (B still limited), B leaves (restored).
    entered, a_left, b_may_leave = threading.Event(), threading.Event(), threading.Event()
    inside_b: list[list[int]] = []

    def b():
        with threads.blas_threads():
            entered.set()
            a_left.wait(5)
            inside_b.append(blas_threads_now())
            b_may_leave.wait(5)

    with threads.blas_threads():
        worker = threading.Thread(target=b)
        worker.start()
        assert entered.wait(5)
    a_left.set()
    while not inside_b:
        worker.join(0.01)
    assert set(inside_b[0]) == {1}
    b_may_leave.set()
    worker.join(5)
    assert blas_threads_now() == two_blas_threads


def test_the_limit_is_lifted_when_fit_raises(two_blas_threads):
    session = make_session()
    with pytest.raises(ValueError):
        Decoder(channels=0).fit(session)
    with pytest.raises(ValueError, match="train_trials"):
        Decoder(channels=2).fit(session, [99])
    assert blas_threads_now() == two_blas_threads
