"""Speed of the virtual clock (issue 24 §5): the hand-matching task and a cued recording of a
simulated participant, as fast as one core allows.

    .venv/bin/python bench/virtual_speed.py [--trials 4] [--repeats 2]
    .venv/bin/python bench/under_load.py bench/virtual_speed.py     # idle and both cores busy

This process is pinned to CPU 0 with one BLAS thread. Measured, wall time:

1. **Task**: ``LiveService().start_task(..., clock="virtual")`` (what ``POST /api/live/task``
   with ``clock: virtual`` runs in the live process): 16 movements x ``--trials`` x 2
   conditions (plain KF against the uniform optimal threshold, ``task``, and against the
   optimiser's default, the gate mode with its movement gate and latch, ``task-gate``), 7 s
   targets, 1 s rest, the closed-loop participant (:class:`handtune.live.SimulatorSource`)
   of amputee-emg seed 1000 and a decoder of its standard session.
2. **Recording**: ``SignalService().record(..., clock="virtual")`` (what ``POST
   /api/recordings`` with ``clock: virtual`` runs): the standard training session (13
   movements x 4, the phases of ``handtune.movements.TRAINING``), the participant mimicking
   the cue; until the session file is saved.

Prints simulated seconds, wall seconds and the real-time factor (the goal: >= 100 on one
core); asserts nothing.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")


def _pin() -> None:
    try:
        os.sched_setaffinity(0, {0})
    except (AttributeError, OSError):
        pass


def task_speed(trials: int, mode: str = "uniform") -> tuple[float, float, int]:
    """(simulated s, wall s, n trials) of one virtual task: the plain KF against the
    optimiser's result in ``mode``."""
    from handtune.evaluate import fit_on_split, optimize_decoder
    from handtune.live import LiveParams, LiveService, SimulatorSource, TaskConfig
    from handtune.simulate import MOVEMENTS_16, Participant, simulate_session

    session = simulate_session("amputee-emg", 1000)
    decoder, _, test = fit_on_split(session, seed=1000)
    tuned = optimize_decoder(decoder, session, test, mode=mode)
    n = len(decoder.dof_names_)
    params = {"kf": LiveParams.kalman(n),
              mode: LiveParams.build(tuned.thresholds, tuned.gains, stages=tuned.stage_arrays)}
    config = TaskConfig(
        movements=tuple((label, tuple(float(v) for v in d)) for label, d in MOVEMENTS_16),
        trials=trials, conditions=("kf", mode), seed=1)
    participant = Participant.from_preset("amputee-emg", 1000)
    service = LiveService()
    begun = time.perf_counter()
    task = service.start_task("bench", decoder, config, params, clock="virtual",
                              source_factory=lambda: SimulatorSource(
                                  participant, decoder.dof_names_, seed=1))
    while (state := service.task(task["id"]))["state"] == "running":
        time.sleep(0.01)
    wall = time.perf_counter() - begun
    if state["state"] != "done":
        raise SystemExit(f"task {state['state']}: {state['error']}")
    return float(state["duration_s"]), wall, len(state["result"]["trials"])


def recording_speed() -> tuple[float, float, int]:
    """(simulated s, wall s, n trials) of one virtual recording of the standard session."""
    from handtune.session import load_session
    from handtune.signals.acquisition import SignalService, wait_for
    from handtune.signals.recording import RecordingConfig

    with tempfile.TemporaryDirectory() as tmp:
        out = {"session": os.path.join(tmp, "s.npz"), "raw": os.path.join(tmp, "r.npz")}
        spec = {"kind": "simulator", "preset": "amputee-emg", "seed": 1000, "stream_seed": 0,
                "reaction_ticks": None, "correction": 0.3, "integral": 0.0}
        service = SignalService()
        begun = time.perf_counter()
        state = service.record(spec, RecordingConfig(), clock="virtual", out=out,
                               meta={"participant": "bench"}, exclude=None, tmp_dir=tmp)
        if not wait_for(lambda: service.recording(state["id"])["state"] in
                        ("saved", "failed", "cancelled"), 600, 0.01):
            raise SystemExit("recording did not finish")
        wall = time.perf_counter() - begun
        session = load_session(out["session"])
        service.shutdown()
    return session.n_samples / session.rate_hz, wall, session.n_trials


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--trials", type=int, default=4, help="trials per movement and condition")
    parser.add_argument("--repeats", type=int, default=2, help="best of this many runs")
    args = parser.parse_args()
    _pin()
    for name, measure in (("task", lambda: task_speed(args.trials)),
                          ("task-gate", lambda: task_speed(args.trials, "gate")),
                          ("recording", recording_speed)):
        runs = [measure() for _ in range(args.repeats)]
        simulated, wall, n = min(runs, key=lambda r: r[1])
        print(f"{name:9s} {n:4d} trials  {simulated:7.1f} s simulated in {wall:6.2f} s: "
              f"{simulated / wall:6.1f} x real time")


if __name__ == "__main__":
    main()
