"""Decoder benchmark: Decoder.fit and its lag search, selection 720 -> 48, KF fit, batch decode,
stepper latency, and the same fit + decode with Neural_Decoding's KalmanFilterDecoder on
identical data (as a ratio).

Decoder.fit trains on the standard split's training half (split_trials(session, seed=0)),
the figure of the goal (<= 300 ms); the parts are its own timings_ and the lag search timed
alone on the same samples. The handtune fit + decode runs as Decoder.fit and decode run it,
with one BLAS thread (handtune.decoder.threads); Neural_Decoding runs as it comes (BLAS at
its default threads), and once more with one BLAS thread for comparison.

Run: .venv/bin/python bench/decoder.py   (a standard session: 13 movements x 4 trials)
"""

from __future__ import annotations

import contextlib
import io
import os
import time
import warnings

import numpy as np
from threadpoolctl import threadpool_limits

from handtune.decoder import Decoder, KalmanFilter, select_channels, training_samples
from handtune.decoder.lag import estimate_lag
from handtune.decoder.threads import blas_threads
from handtune.evaluate import split_trials
from handtune.simulate import simulate_session


def best_of(fn, repeat=5):
    times = []
    for _ in range(repeat):
        started = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - started)
    return min(times), result


def main() -> None:
    session = simulate_session(preset="amputee-emg", seed=0)
    print(f"session: {session.n_samples} samples x {session.n_channels} channels, "
          f"{session.n_trials} trials; load average {os.getloadavg()[0]:.1f} on "
          f"{os.cpu_count()} cores")
    train = split_trials(session, seed=0)[0]
    t_train, fitted = best_of(lambda: Decoder(channels=48).fit(session, train), repeat=5)
    half, _ = training_samples(session, np.unique(train))
    t_lag, lag = best_of(lambda: estimate_lag(session.kinematics[half], session.features[half],
                                              session.rate_hz))

    index, pairs = training_samples(session, np.arange(session.n_trials))
    kinematics = session.kinematics[index]
    features = session.features[index] - session.features[index].mean(axis=0)
    with blas_threads():
        t_select, chosen = best_of(lambda: select_channels(kinematics, features, 48))
        z = features[:, chosen]
        t_fit, kf = best_of(lambda: KalmanFilter().fit(kinematics, z, pairs))
        t_decode, _ = best_of(lambda: kf.decode(z))
    stepper = kf.stepper()
    latencies = np.empty(len(z))
    for i, frame in enumerate(z):
        started = time.perf_counter()
        stepper.step(frame)
        latencies[i] = time.perf_counter() - started

    with warnings.catch_warnings(), contextlib.redirect_stdout(io.StringIO()):
        warnings.simplefilter("ignore")
        from Neural_Decoding.decoders import KalmanFilterDecoder

    def reference():
        model = KalmanFilterDecoder(C=1)
        model.fit(z, kinematics)
        return model.predict(z, np.vstack([np.zeros((1, kinematics.shape[1])), kinematics[1:]]))

    def ours():
        with blas_threads():  # as Decoder.fit and Decoder.decode run the filter
            return KalmanFilter().fit(kinematics, z, pairs).decode(z)

    t_reference, _ = best_of(reference, repeat=2)
    with threadpool_limits(1, user_api="blas"):
        t_reference_1, _ = best_of(reference, repeat=2)
    t_ours, _ = best_of(ours, repeat=3)

    per_10k = 1e4 / len(z)
    timings = fitted.timings_
    print(f"Decoder.fit (train half):   {t_train * 1000:8.1f} ms  (target <= 300; best of 5)")
    print(f"  lag search alone:         {t_lag * 1000:8.1f} ms  (lag {lag} samples)")
    print(f"  lag + baseline (timings_): {timings['lag_baseline'] * 1000:7.1f} ms, selection "
          f"{timings['selection'] * 1000:.1f} ms, Kalman {timings['kalman'] * 1000:.1f} ms "
          "(one run)")
    print(f"selection 720 -> 48:        {t_select * 1000:8.1f} ms  (all trials)")
    print(f"KF fit (48 ch, with gains): {t_fit * 1000:8.1f} ms  ({len(kf.gains_)} gain steps)")
    print(f"selection + fit:            {(t_select + t_fit) * 1000:8.1f} ms  (target <= 1000)")
    print(f"batch decode per 10k:       {t_decode * per_10k * 1000:8.1f} ms  (target <= 50)")
    print(f"stepper latency:            mean {latencies.mean() * 1e6:.1f} us, "
          f"p99 {np.percentile(latencies, 99) * 1e6:.1f} us  (target <= 50)")
    print(f"Neural_Decoding fit+decode: {t_reference * 1000:8.1f} ms  "
          f"(one BLAS thread: {t_reference_1 * 1000:.1f} ms)")
    print(f"handtune fit+decode:        {t_ours * 1000:8.1f} ms")
    print(f"speed-up vs Neural_Decoding: {t_reference / t_ours:.1f}x  (target >= 20; "
          f"{t_reference_1 / t_ours:.1f}x against it on one BLAS thread)")


if __name__ == "__main__":
    main()
