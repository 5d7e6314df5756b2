"""Key figures under load: each measured idle, with one busy core and with every core busy
(busy-loop subprocesses this script starts and stops), side by side with the ratio to idle.

The figures, on the standard session (amputee-emg, seed 0, 13 movements x 4 trials, 720
channels) split by split_trials(session, seed=0):

- Decoder.fit on the training half (best of 3), and its lag search alone (best of 3);
- Kalman fit + decode on the 48 selected channels of every trial, handtune (as Decoder.fit and
  decode run it) and Neural_Decoding's KalmanFilterDecoder (as it comes), and their ratio;
- the per-DOF optimisation (optimize_decoder on the test half, best of 3);
- the frontier of 6 intended weights (frontier on the test half, best of 2);
- the frontier of each NinaPro DB1 subject when ../shared/data/ninapro-db1 exists (once).

Run: .venv/bin/python bench/load.py [--no-ninapro]     (a few minutes; prints, never asserts)
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import io
import os
import subprocess
import sys
import time
import warnings
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np

from handtune.decoder import Decoder, KalmanFilter, select_channels, training_samples
from handtune.decoder.lag import estimate_lag
from handtune.decoder.threads import blas_threads
from handtune.evaluate import frontier, optimize_decoder, split_trials
from handtune.simulate import simulate_session

NINAPRO = Path(__file__).resolve().parents[2] / "shared" / "data" / "ninapro-db1"
SUBJECTS = ("S1", "S2", "S3")


def best_of(fn: Callable[[], object], repeat: int) -> float:
    times = []
    for _ in range(repeat):
        started = time.perf_counter()
        fn()
        times.append(time.perf_counter() - started)
    return min(times)


@contextlib.contextmanager
def busy_cores(n: int) -> Iterator[None]:
    """``n`` subprocesses spinning in a Python loop, stopped (these, by handle) on the way out."""
    loops = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]
    try:
        time.sleep(0.5 if n else 0.0)  # let them start spinning
        yield
    finally:
        for loop in loops:
            loop.terminate()
        for loop in loops:
            try:
                loop.wait(5)
            except subprocess.TimeoutExpired:
                loop.kill()
                loop.wait()


class Figures:
    """Everything measured once per load condition, prepared once."""

    def __init__(self, ninapro: bool):
        self.session = simulate_session(preset="amputee-emg", seed=0)
        session = self.session
        self.train, self.test = split_trials(session, seed=0)
        self.decoder = Decoder(channels=48).fit(session, self.train)
        half, _ = training_samples(session, np.unique(self.train))
        self.lag_inputs = (session.kinematics[half], session.features[half], session.rate_hz)
        index, self.pairs = training_samples(session, np.arange(session.n_trials))
        self.kinematics = session.kinematics[index]
        features = session.features[index] - session.features[index].mean(axis=0)
        self.z = features[:, select_channels(self.kinematics, features, 48)]
        with warnings.catch_warnings(), contextlib.redirect_stdout(io.StringIO()):
            warnings.simplefilter("ignore")
            from Neural_Decoding.decoders import KalmanFilterDecoder
        self.reference_class = KalmanFilterDecoder
        self.ninapro = []
        if ninapro and NINAPRO.is_dir():
            from handtune.importers import import_ninapro

            for subject in SUBJECTS:
                recording = import_ninapro(NINAPRO / f"{subject}_A1_E1.mat")
                train, test = split_trials(recording, seed=0)
                self.ninapro.append(
                    (subject, recording, Decoder(channels=48).fit(recording, train), test)
                )

    def ours(self) -> np.ndarray:
        with blas_threads():  # as Decoder.fit and Decoder.decode run the filter
            return KalmanFilter().fit(self.kinematics, self.z, self.pairs).decode(self.z)

    def reference(self) -> np.ndarray:
        model = self.reference_class(C=1)
        model.fit(self.z, self.kinematics)
        previous = np.vstack([np.zeros((1, self.kinematics.shape[1])), self.kinematics[1:]])
        return model.predict(self.z, previous)

    def measure(self) -> dict[str, float]:
        session = self.session
        out = {
            "Decoder.fit, ms": 1000 * best_of(
                lambda: Decoder(channels=48).fit(session, self.train), 3),
            "  its lag search, ms": 1000 * best_of(lambda: estimate_lag(*self.lag_inputs), 3),
            "KF fit+decode handtune, ms": 1000 * best_of(self.ours, 3),
            "KF fit+decode Neural_Decoding, ms": 1000 * best_of(self.reference, 2),
        }
        out["speed-up vs Neural_Decoding, x"] = (
            out["KF fit+decode Neural_Decoding, ms"] / out["KF fit+decode handtune, ms"]
        )
        out["per-DOF optimisation, s"] = best_of(
            lambda: optimize_decoder(self.decoder, session, self.test), 3)
        out["frontier of 6 weights, s"] = best_of(
            lambda: frontier(self.decoder, session, self.test), 2)
        for subject, recording, decoder, test in self.ninapro:
            out[f"NinaPro {subject} frontier, s"] = best_of(
                functools.partial(frontier, decoder, recording, test), 1)
        return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--no-ninapro", action="store_true", help="skip the NinaPro frontiers")
    args = parser.parse_args()
    cores = os.cpu_count() or 1
    conditions = [("idle", 0), ("1 busy", 1)] + ([(f"{cores} busy", cores)] if cores > 1 else [])
    print(f"{cores} cores; load average {os.getloadavg()[0]:.1f} before the run (other work "
          "on the machine counts as load too)")
    started = time.perf_counter()
    figures = Figures(ninapro=not args.no_ninapro)
    print(f"prepared in {time.perf_counter() - started:.1f} s; "
          f"session {figures.session.n_samples} x {figures.session.n_channels}, "
          f"{len(figures.ninapro)} NinaPro subjects")
    results = {}
    for label, n in conditions:
        load = os.getloadavg()[0]
        started = time.perf_counter()
        with busy_cores(n):
            results[label] = figures.measure()
        print(f"  {label}: measured in {time.perf_counter() - started:.0f} s "
              f"(load average {load:.1f} when it began)")

    labels = [label for label, _ in conditions]
    header = f"{'figure':<36}" + "".join(f"{label:>11}" for label in labels)
    header += "".join(f"{label + ' / idle':>15}" for label in labels[1:])
    print()
    print(header)
    print("-" * len(header))
    for name in results["idle"]:
        values = [results[label][name] for label in labels]
        row = f"{name:<36}" + "".join(f"{v:>11.3g}" for v in values)
        row += "".join(f"{v / values[0]:>14.2f}x" for v in values[1:])
        print(row)


if __name__ == "__main__":
    main()
