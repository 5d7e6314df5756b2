"""Decoder benchmark: selection 720 -> 48, KF fit, batch decode, stepper latency, and the same
fit + decode with Neural_Decoding's KalmanFilterDecoder on identical data (as a ratio).

Run: .venv/bin/python bench/decoder.py   (a standard session: 13 movements x 4 trials)
"""

from __future__ import annotations

import contextlib
import io
import time
import warnings

import numpy as np

from handtune.decoder import Decoder, KalmanFilter, select_channels, training_samples
from handtune.simulate import simulate_session


def best_of(fn, repeat=5):
    times = []
    for _ in range(repeat):
        started = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - started)
    return min(times), result


def main() -> None:
    session = simulate_session(preset="amputee-emg", seed=0, trials=4, hold_s=5.0)
    print(f"session: {session.n_samples} samples x {session.n_channels} channels, "
          f"{session.n_trials} trials")
    index, pairs = training_samples(session, np.arange(session.n_trials))
    kinematics = session.kinematics[index]
    features = session.features[index] - session.features[index].mean(axis=0)

    t_select, chosen = best_of(lambda: select_channels(kinematics, features, 48))
    z = features[:, chosen]
    t_fit, kf = best_of(lambda: KalmanFilter().fit(kinematics, z, pairs))
    t_decode, _ = best_of(lambda: kf.decode(z))
    t_train, _ = best_of(lambda: Decoder(channels=48).fit(session), repeat=3)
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

    t_reference, _ = best_of(reference, repeat=2)
    t_ours, _ = best_of(lambda: KalmanFilter().fit(kinematics, z, pairs).decode(z), repeat=3)

    per_10k = 1e4 / len(z)
    print(f"selection 720 -> 48:        {t_select * 1000:8.1f} ms")
    print(f"KF fit (48 ch, with gains): {t_fit * 1000:8.1f} ms  ({len(kf.gains_)} gain steps)")
    print(f"selection + fit:            {(t_select + t_fit) * 1000:8.1f} ms  (target <= 1000)")
    print(f"Decoder.fit (lag..KF):      {t_train * 1000:8.1f} ms")
    print(f"batch decode per 10k:       {t_decode * per_10k * 1000:8.1f} ms  (target <= 50)")
    print(f"stepper latency:            mean {latencies.mean() * 1e6:.1f} us, "
          f"p99 {np.percentile(latencies, 99) * 1e6:.1f} us  (target <= 50)")
    print(f"Neural_Decoding fit+decode: {t_reference * 1000:8.1f} ms")
    print(f"handtune fit+decode:        {t_ours * 1000:8.1f} ms")
    print(f"speed-up vs Neural_Decoding: {t_reference / t_ours:.1f}x  (target >= 20)")


if __name__ == "__main__":
    main()
