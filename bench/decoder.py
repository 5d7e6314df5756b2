"""Decoder benchmark: Decoder.fit and its lag search, selection 720 -> 48, KF fit, batch decode,
stepper latency, numba's compile and cache costs, and the KF fit + decode against
Neural_Decoding's KalmanFilterDecoder on identical data, idle and with every core busy.

Decoder.fit trains on the standard split's training half (split_trials(session, seed=0)),
the figure of the goal (<= 300 ms); the parts are its own timings_ and the lag search timed
alone on the same samples. The handtune fit + decode runs as Decoder.fit and decode run it,
with one BLAS thread (handtune.decoder.threads); Neural_Decoding runs as it comes (BLAS at
its default threads), and once per condition with one BLAS thread for comparison.

The ratio (issue 31: >= 100x idle, >= 40x with both cores busy, in 5 of 5 runs): 5 runs idle,
then 5 runs while busy-loop processes (bench/load.py's busy_cores, one per core) keep every
core busy; each run times Neural_Decoding and handtune best of 3, in this process.

Run: .venv/bin/python bench/decoder.py [--runs 5] [--busy N]
     (a standard session: 13 movements x 4 trials; about two minutes)
"""

from __future__ import annotations

import argparse
import contextlib
import io
import os
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from handtune.decoder import Decoder, KalmanFilter, select_channels, training_samples
from handtune.decoder.lag import estimate_lag
from handtune.decoder.threads import blas_threads
from handtune.evaluate import split_trials
from handtune.simulate import simulate_session

sys.path.insert(0, str(Path(__file__).resolve().parent))
from load import busy_cores

IDLE_TARGET, BUSY_TARGET = 100.0, 40.0
# A fresh process: numba's import, then the kernels compiled or loaded from NUMBA_CACHE_DIR.
KERNEL_COST = """
import time
started = time.perf_counter()
import numba
imported = time.perf_counter()
from handtune.decoder import kernels
assert kernels.compiled() is not None
print(imported - started, time.perf_counter() - imported)
"""


def best_of(fn, repeat=5):
    times = []
    for _ in range(repeat):
        started = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - started)
    return min(times), result


def kernel_costs() -> tuple[float, float, float]:
    """(numba import, compile from nothing, load from the cache) in seconds, each in a fresh
    process with its own empty cache directory."""
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache}
        runs = [subprocess.run([sys.executable, "-c", KERNEL_COST], env=env, check=True,
                               capture_output=True, text=True).stdout.split()
                for _ in range(2)]
    return float(runs[1][0]), float(runs[0][1]), float(runs[1][1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=int, default=5, help="runs per condition (default 5)")
    parser.add_argument("--busy", type=int, default=os.cpu_count() or 1,
                        help="busy-loop processes in the busy runs (default: one per core)")
    args = parser.parse_args()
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

    # The whole decoder's stepper (baseline, selection, Kalman step) with and without the
    # movement gate's classifier, and the gate's batch activity.
    def step_all(decoder: Decoder) -> np.ndarray:
        stepper, out = decoder.stepper(), np.empty(len(session.features))
        for i, frame in enumerate(session.features):
            started = time.perf_counter()
            stepper.step(frame)
            out[i] = time.perf_counter() - started
        return out

    gated_steps = step_all(fitted)
    gate, fitted.gate_ = fitted.gate_, None
    plain_steps = step_all(fitted)
    fitted.gate_ = gate
    t_activity, _ = best_of(lambda: fitted.activity(session.features), repeat=3)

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

    import_s, compile_s, load_s = kernel_costs()
    ratios = {}
    reference_1 = {}
    for condition, busy in (("idle", 0), ("busy", args.busy)):
        with busy_cores(busy):
            runs = []
            for _ in range(args.runs):
                t_reference, _ = best_of(reference, repeat=3)
                t_ours, _ = best_of(ours, repeat=3)
                runs.append((t_reference, t_ours))
            with threadpool_limits(1, user_api="blas"):
                reference_1[condition] = best_of(reference, repeat=3)[0]
            load = os.getloadavg()[0]  # the 1-minute average, after the runs
        ratios[condition] = (runs, load)

    per_10k = 1e4 / len(z)
    timings = fitted.timings_
    print(f"Decoder.fit (train half):   {t_train * 1000:8.1f} ms  (target <= 300; best of 5)")
    print(f"  lag search alone:         {t_lag * 1000:8.1f} ms  (lag {lag} samples)")
    print(f"  lag + baseline (timings_): {timings['lag_baseline'] * 1000:7.1f} ms, selection "
          f"{timings['selection'] * 1000:.1f} ms, Kalman {timings['kalman'] * 1000:.1f} ms, "
          f"movement gate {timings['gate'] * 1000:.1f} ms (one run)")
    print(f"selection 720 -> 48:        {t_select * 1000:8.1f} ms  (all trials)")
    print(f"KF fit (48 ch, with gains): {t_fit * 1000:8.1f} ms  ({len(kf.gains_)} gain steps)")
    print(f"selection + fit:            {(t_select + t_fit) * 1000:8.1f} ms  (target <= 1000)")
    print(f"batch decode per 10k:       {t_decode * per_10k * 1000:8.1f} ms  (target <= 50)")
    print(f"stepper latency:            mean {latencies.mean() * 1e6:.1f} us, "
          f"p99 {np.percentile(latencies, 99) * 1e6:.1f} us  (target <= 50)")
    print(f"decoder stepper:            mean {plain_steps.mean() * 1e6:.1f} us without the "
          f"gate, {gated_steps.mean() * 1e6:.1f} us with it ({gated_steps.mean() / plain_steps.mean():.2f}x; "
          f"p99 {np.percentile(gated_steps, 99) * 1e6:.1f} us)")
    print(f"gate activity per 10k:      {t_activity * 1e4 / len(session.features) * 1000:8.1f} ms "
          f"({len(gate.classes_)} classes)")
    print(f"numba kernels:              import {import_s * 1000:.0f} ms, compile "
          f"{compile_s * 1000:.0f} ms (first run on a machine), load from the cache "
          f"{load_s * 1000:.0f} ms (every later process)")
    print("KF fit + decode against Neural_Decoding (best of 3 each, per run):")
    for condition, target in (("idle", IDLE_TARGET), ("busy", BUSY_TARGET)):
        runs, load = ratios[condition]
        cores = "" if condition == "idle" else f", {args.busy} busy-loop processes"
        print(f"  {condition} (load average {load:.1f}{cores}):")
        for i, (t_reference, t_ours) in enumerate(runs, 1):
            print(f"    run {i}: Neural_Decoding {t_reference * 1000:7.1f} ms, handtune "
                  f"{t_ours * 1000:5.2f} ms: {t_reference / t_ours:6.1f}x")
        met = sum(t_reference / t_ours >= target for t_reference, t_ours in runs)
        worst = min(t_reference / t_ours for t_reference, t_ours in runs)
        best_ours = min(t_ours for _, t_ours in runs)
        print(f"  {condition}: {met} of {len(runs)} runs >= {target:.0f}x (lowest "
              f"{worst:.1f}x); against Neural_Decoding on one BLAS thread "
              f"({reference_1[condition] * 1000:.1f} ms) {reference_1[condition] / best_ours:.1f}x")


if __name__ == "__main__":
    main()
