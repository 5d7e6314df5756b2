"""The product's own loop (issue 24 §4): does tuning make a simulated participant's hand better?
Tried as a new user would, through the REST API only (what the page calls), on fresh
simulated participants nobody tuned on.

    .venv/bin/python bench/product_loop.py [--participants 6] [--presets amputee-emg,...]
                                           [--trials 4] [--first-seed 2000] [--json OUT]
                                           [--stages gate,...] [--mode per_dof]

Per participant (``preset``, seed): on a server of its own data directory (live process
included, as ``handtune serve`` runs it),

1. **record** the training session: ``POST /api/recordings`` with the simulator of that
   participant, the virtual clock and every other field at its default (the paper's phases,
   ``GET /api/limits`` "record", which the page's Record view shows);
2. **train**: ``POST /api/sessions/{id}/decoders`` with the defaults;
3. **optimise**: ``POST /api/decoders/{id}/optimize`` with the defaults and ``apply: true``
   (the default mode: the gate mode, no dead zone with the movement gate and a latch; with
   ``--mode`` that mode, e.g. ``per_dof`` for the paper's thresholds and gains; with
   ``--stages``, those output stages tuned too);
4. **task**: ``POST /api/live/task`` with ``clock: virtual`` and the defaults otherwise: the
   blinded hand-matching task, plain KF (``kf``) against the parameters in use (``current``),
   16 movements x ``--trials`` per condition, 7 s at 50 % targets; the simulator of the
   decoder's training session (the same participant) drives it.

Prints, per preset, the medians over participants of each participant's median trial
(intended RMSE, unintended RMSE, hold duration) for both conditions and the median of the
participants' own changes, beside the paper's online figures (Fig. 8; the paper's condition
was one uniform threshold, the product's default optimisation is the gate mode) and the issue's
acceptance. Asserts nothing. ~20 s per participant on one core.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

PRESETS = ("amputee-emg", "amputee-neural")
METRICS = ("intended_rmse", "unintended_rmse", "hold_s")
PAPER = {"intended_rmse": "n.s.", "unintended_rmse": "-47 % / -49 %",
         "hold_s": "+301 % (example 0 -> 3.6 s of 7)"}
ACCEPT = {"intended_rmse": "<= +10 %", "unintended_rmse": "<= -30 %",
          "hold_s": ">= x2 and >= 1 s"}


def _wait(client: Any, path: str, done: Any, timeout: float = 900.0) -> dict[str, Any]:
    deadline = time.monotonic() + timeout
    while True:
        state = client.get(path).json()
        if done(state):
            return state
        if time.monotonic() > deadline:
            raise RuntimeError(f"{path}: not done within {timeout:g} s: {state}")
        time.sleep(0.05)


def _job(client: Any, response: Any) -> dict[str, Any]:
    if response.status_code != 202:
        raise RuntimeError(f"{response.request.url}: {response.status_code} {response.text}")
    state = _wait(client, f"/api/jobs/{response.json()['id']}",
                  lambda s: s["state"] in ("done", "failed"))
    if state["state"] != "done":
        raise RuntimeError(f"job {state['id']} failed: {state.get('error')}")
    return state["result"]


def run_participant(client: Any, preset: str, seed: int, *, trials: int = 4,
                    task_seed: int = 0, stages: tuple[str, ...] = (),
                    mode: str | None = None) -> dict[str, Any]:
    """Record, train, optimise (applied) and run the task for one participant through the
    API of ``client`` (an ``httpx.Client`` on a running server)."""
    started = time.perf_counter()
    answer = client.post("/api/recordings", json={
        "source": {"kind": "simulator", "preset": preset, "seed": seed}, "clock": "virtual",
        "participant": f"sim-{preset}-{seed}"})
    if answer.status_code != 202:
        raise RuntimeError(f"recording: {answer.status_code} {answer.text}")
    rec = _wait(client, f"/api/recordings/{answer.json()['id']}",
                lambda s: s["state"] != "running" or s.get("session") is not None)
    rec = _wait(client, f"/api/recordings/{rec['id']}",
                lambda s: s["state"] in ("done", "failed", "cancelled"))
    if rec["state"] != "done" or not rec.get("session"):
        raise RuntimeError(f"recording {rec['id']}: {rec['state']}: {rec.get('error')}")
    recorded = time.perf_counter()
    decoder = _job(client, client.post(f"/api/sessions/{rec['session']}/decoders",
                                       json={}))["decoder"]
    body: dict[str, Any] = {"apply": True}
    if stages:
        body["stages"] = list(stages)
    if mode:
        body["mode"] = mode
    optimised = _job(client, client.post(f"/api/decoders/{decoder}/optimize", json=body))
    tuned = time.perf_counter()
    answer = client.post("/api/live/task", json={"decoder": decoder, "clock": "virtual",
                                                 "trials": trials, "seed": task_seed})
    if answer.status_code != 202:
        raise RuntimeError(f"task: {answer.status_code} {answer.text}")
    task = _wait(client, f"/api/live/task/{answer.json()['id']}",
                 lambda s: s["state"] != "running")
    if task["state"] != "done":
        raise RuntimeError(f"task {task['id']}: {task['state']}: {task.get('error')}")
    trials_out = task["result"]["trials"]
    median = {c: {m: float(np.median([t[m] for t in trials_out if t["condition"] == c]))
                  for m in METRICS} for c in ("kf", "current")}
    return {
        "preset": preset, "seed": seed, "session": rec["session"], "decoder": decoder,
        "median_trial": median,
        "mode": optimised["mode"],
        "thresholds": optimised["thresholds"], "gains": optimised["gains"],
        "stages": optimised.get("stages"),
        "lag_s": task["result"]["lag_s"],
        "timing_s": {"record": recorded - started, "train_optimise": tuned - recorded,
                     "task": time.perf_counter() - tuned},
    }


def _change(runs: list[dict[str, Any]], metric: str) -> float:
    """Median over participants of the change of ``current`` against ``kf``, in %."""
    values = [100.0 * (r["median_trial"]["current"][metric] / r["median_trial"]["kf"][metric]
                       - 1.0) for r in runs if r["median_trial"]["kf"][metric] > 0]
    return float(np.median(values)) if values else float("nan")


def summarize(runs: list[dict[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for preset in sorted({r["preset"] for r in runs}):
        rs = [r for r in runs if r["preset"] == preset]
        out[preset] = {
            "participants": [r["seed"] for r in rs],
            "modes": sorted({r["mode"] for r in rs}),
            "kf": {m: float(np.median([r["median_trial"]["kf"][m] for r in rs]))
                   for m in METRICS},
            "current": {m: float(np.median([r["median_trial"]["current"][m] for r in rs]))
                        for m in METRICS},
            "change": {m: _change(rs, m) for m in METRICS},
            "holds_doubled": int(sum(r["median_trial"]["current"]["hold_s"] > 0 and
                                     r["median_trial"]["current"]["hold_s"]
                                     >= 2 * r["median_trial"]["kf"]["hold_s"] for r in rs)),
        }
    return out


def print_table(summary: dict[str, Any]) -> None:
    for preset, s in summary.items():
        print(f"\n{preset}: participants {s['participants']}, optimiser mode "
              f"{', '.join(s['modes'])} (median of each one's median trial; change: median of "
              "the participants' own changes)")
        print(f"  {'':17s} {'plain KF':>9s} {'in use':>9s} {'change':>8s}   {'paper (Fig. 8)':32s}"
              f" acceptance")
        for m in METRICS:
            unit = " s" if m == "hold_s" else ""
            change = s["change"][m]
            text = f"{change:+7.0f}%" if np.isfinite(change) else "  (KF 0)"
            print(f"  {m:17s} {s['kf'][m]:7.3f}{unit:2s} {s['current'][m]:7.3f}{unit:2s} "
                  f"{text}   {PAPER[m]:32s} {ACCEPT[m]}")
        print(f"  hold at least doubled for {s['holds_doubled']} of {len(s['participants'])}")


def main() -> None:
    from handtune.cli.tuning import MODES  # the optimiser's (numpy only: no scipy yet)

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--participants", type=int, default=6)
    parser.add_argument("--presets", default=",".join(PRESETS))
    parser.add_argument("--trials", type=int, default=4, help="task trials per movement")
    parser.add_argument("--first-seed", type=int, default=2000,
                        help="participants first-seed, first-seed + 1, ... (fresh: not the "
                        "calibration seeds 0-5 nor bench/online.py's 1000-1005)")
    parser.add_argument("--json", type=Path, default=None)
    parser.add_argument("--stages", default="", help="output stages the optimiser tunes too "
                        "(comma-separated, e.g. gate)")
    parser.add_argument("--mode", default=None, choices=MODES,
                        help="the optimiser's mode (default: the API's, the gate mode)")
    args = parser.parse_args()
    stages = tuple(s for s in args.stages.split(",") if s)

    import httpx

    from handtune.api import Settings
    from handtune.api.server import serve_in_thread

    runs = []
    for preset in args.presets.split(","):
        for seed in range(args.first_seed, args.first_seed + args.participants):
            with tempfile.TemporaryDirectory() as tmp:
                settings = Settings(data_dir=Path(tmp) / "data", port=0, job_executor="thread",
                                    live=True, viser_port=None)
                with serve_in_thread(settings) as running, httpx.Client(
                        base_url=running.url, headers=running.headers, timeout=120) as client:
                    run = run_participant(client, preset, seed, trials=args.trials,
                                          task_seed=seed, stages=stages, mode=args.mode)
            m = run["median_trial"]
            print(f"{preset} {seed}: " + "  ".join(
                f"{k} {m['kf'][k]:.3f} -> {m['current'][k]:.3f}" for k in METRICS)
                + "  ({record:.1f} s record, {train_optimise:.1f} s train+optimise, "
                  "{task:.1f} s task)".format(**run["timing_s"]), file=sys.stderr, flush=True)
            runs.append(run)
    summary = summarize(runs)
    print_table(summary)
    if args.json is not None:
        args.json.write_text(json.dumps({"runs": runs, "summary": summary}, indent=1))


if __name__ == "__main__":
    main()
