"""Frontier benchmark (issue 9): the per-DOF optimisation at 6 intended weights
(0.5, 1, 1.5, 2, 3, 4) on a standard session, the filter trained once and its decoding
cached. Also the NinaPro DB1 subjects when ../shared/data is present (30k samples each), each
also with the output stages tuned (latching filter and DOF competition, issue 17).

Run: .venv/bin/python bench/frontier.py          Targets: 6 weights <= 6 s; with the stages
<= 6 s per NinaPro subject.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

from handtune.decoder import Decoder
from handtune.evaluate import DEFAULT_WEIGHTS, frontier, split_trials
from handtune.simulate import simulate_session

NINAPRO = Path(__file__).resolve().parents[2] / "shared" / "data" / "ninapro-db1"


def run(name, session, repeat, stages=()):
    train, test = split_trials(session, seed=0)
    started = time.perf_counter()
    decoder = Decoder(channels=48).fit(session, train)
    train_s = time.perf_counter() - started
    times = []
    for _ in range(repeat):
        started, cpu = time.perf_counter(), time.process_time()
        result = frontier(decoder, session, test, stages=stages)
        times.append((time.perf_counter() - started, time.process_time() - cpu))
    wall, cpu = min(times)
    kf = result["kf"]
    label = f" with stages {'+'.join(stages)}" if stages else ""
    print(
        f"{name}: {session.n_samples} samples; train {train_s:.2f} s (once); frontier of "
        f"{len(DEFAULT_WEIGHTS)} weights{label} {wall:.2f} s, CPU {cpu:.2f} s (best of {repeat})"
    )
    for p in result["points"]:
        d_i = p["intended_rmse"] / kf["intended_rmse"] - 1
        d_u = p["unintended_rmse"] / kf["unintended_rmse"] - 1
        print(
            f"  w {p['intended_weight']:>4g}: intended {d_i:+6.1%}, unintended {d_u:+6.1%} "
            f"vs KF{'  beats KF' if p['beats_kf'] else ''}{'  (dominated)' * p['dominated']}"
        )
    return wall


def main() -> None:
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    session = simulate_session(preset="amputee-emg", seed=0, trials=4, hold_s=5.0)
    best = run("standard session", session, repeat=3)
    print(f"target: 6 weights <= 6 s: {'met' if best <= 6 else 'MISSED'} ({best:.2f} s)")
    if NINAPRO.is_dir():
        from handtune.importers import import_ninapro

        worst = 0.0
        for subject in ("S1", "S2", "S3"):
            session = import_ninapro(NINAPRO / f"{subject}_A1_E1.mat")
            run(f"NinaPro DB1 {subject}", session, 1)
            worst = max(worst, run(f"NinaPro DB1 {subject}", session, 2,
                                   stages=("latch", "competition")))
        print(f"target: with stages <= 6 s per subject: {'met' if worst <= 6 else 'MISSED'} "
              f"(slowest {worst:.2f} s)")


if __name__ == "__main__":
    main()
