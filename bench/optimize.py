"""Optimiser benchmark (issue 3): per-DOF optimisation of thresholds and gains on a standard
session (13 movements x 4 trials, amputee-emg, 720 channels), against the naive search of the
paper (sec. 2.9), which retrains the filter for every candidate.

The naive search is timed on a few evaluations and extrapolated to the number of evaluations
the fast search made (the output says so). Two naive variants: retraining the whole decoder
(lag, baseline, Gram-Schmidt selection, Kalman fit) as the paper describes, and retraining only
the Kalman filter on the already selected channels (the cheapest retraining there is). A third
baseline keeps the trained filter but decodes the whole session for every candidate.

Run: .venv/bin/python bench/optimize.py          Targets: per-DOF <= 2 s, >= 50x naive.
"""

from __future__ import annotations

import os
import time

import numpy as np

from handtune.decoder import Decoder, KalmanFilter, modify, state_bounds, training_samples
from handtune.evaluate import TrialScorer, optimize_parameters, split_trials
from handtune.simulate import simulate_session

NAIVE_SAMPLES = 4  # naive evaluations actually timed


def best_of(fn, repeat=3):
    """Best wall time of ``repeat`` runs (and that run's CPU time, printed: on a shared machine
    the CPU time is the fairer figure), and the result."""
    times, result = [], None
    for _ in range(repeat):
        started, cpu = time.perf_counter(), time.process_time()
        result = fn()
        times.append((time.perf_counter() - started, time.process_time() - cpu))
    wall, cpu = min(times)
    CPU[id(result)] = cpu
    return wall, result


CPU: dict[int, float] = {}


def main() -> None:
    session = simulate_session(preset="amputee-emg", seed=0, trials=4, hold_s=5.0)
    train, test = split_trials(session, seed=0)
    print(
        f"session: {session.n_samples} samples x {session.n_channels} channels, "
        f"{session.n_trials} trials ({len(train)} train / {len(test)} test), "
        f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores"
    )
    decoder = Decoder(channels=48).fit(session, train)

    def fast(**options):
        scorer = TrialScorer(decoder, session, test)  # the cache is part of the cost
        return optimize_parameters(scorer, **options)

    t_plain, plain = best_of(lambda: fast())
    t_joint, joint = best_of(lambda: fast(joint=True))
    t_uniform, uniform = best_of(lambda: fast(mode="uniform"))
    print(
        f"per-DOF (the paper's sequence t+, t-, g+, g-; default): {t_plain:.3f} s "
        f"(CPU {CPU[id(plain)]:.3f} s), "
        f"{plain.n_evaluations} objective evaluations, objective {plain.objective:.4f}"
    )
    print(
        f"per-DOF (joint threshold-gain search, joint=True): {t_joint:.3f} s "
        f"(CPU {CPU[id(joint)]:.3f} s), "
        f"{joint.n_evaluations} evaluations, objective {joint.objective:.4f}"
    )
    print(
        f"uniform threshold: {t_uniform:.3f} s (CPU {CPU[id(uniform)]:.3f} s), "
        f"{uniform.n_evaluations} evaluations, "
        f"objective {uniform.objective:.4f}"
    )

    # -- naive: retrain for every candidate, then decode the session and score the test half
    aligned = session.aligned(decoder.lag_)
    bounds = aligned.trial_bounds[test]
    thresholds, gains = plain.thresholds, plain.gains

    def score(output):
        errs = [
            np.sqrt(np.mean((output[a:b] - aligned.kinematics[a:b]) ** 2, axis=0))
            for a, b in bounds
        ]
        return np.mean(errs)

    def naive_full():
        fitted = Decoder(channels=48).fit(session, train)
        output = modify(fitted.decode(session.features, gains), thresholds, gains)
        return score(output)

    index, pairs = training_samples(aligned, decoder.train_trials_)
    z_all = decoder.observations(session.features)
    z_train = z_all[index]

    def naive_kf_only():
        kf = KalmanFilter().fit(aligned.kinematics[index], z_train, pairs)
        output = modify(kf.decode(z_all, *state_bounds(gains)), thresholds, gains)
        return score(output)

    def decode_only():
        output = modify(decoder.kf_.decode(z_all, *state_bounds(gains)), thresholds, gains)
        return score(output)

    naive = {}
    for name, fn in (
        ("retrain decoder", naive_full),
        ("retrain Kalman filter only", naive_kf_only),
        ("no retraining, full decode", decode_only),
    ):
        started = time.perf_counter()
        for _ in range(NAIVE_SAMPLES):
            fn()
        naive[name] = (time.perf_counter() - started) / NAIVE_SAMPLES  # wall, like t_plain
    print(f"naive search, timed on {NAIVE_SAMPLES} evaluations each and extrapolated:")
    for name, per_eval in naive.items():
        plain_total = per_eval * plain.n_evaluations
        joint_total = per_eval * joint.n_evaluations
        print(
            f"  {name:<28} {per_eval * 1000:7.1f} ms/evaluation -> paper's sequence "
            f"{plain_total:7.1f} s ({plain_total / t_plain:6.0f}x slower than the fast one); "
            f"joint search {joint_total:8.1f} s ({joint_total / t_joint:6.0f}x slower)"
        )
    ratio = naive["retrain decoder"] * plain.n_evaluations / t_plain
    print(
        f"targets: per-DOF <= 2 s: {'met' if t_plain <= 2 else 'MISSED'} ({t_plain:.2f} s); "
        f">= 50x naive: {'met' if ratio >= 50 else 'MISSED'} ({ratio:.0f}x, same "
        f"{plain.n_evaluations}-evaluation sequence, retraining the decoder)"
    )


if __name__ == "__main__":
    main()
