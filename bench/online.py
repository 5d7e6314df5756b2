"""Online benchmark: the simulated participants of docs/simulator.md in the hand-matching task
(George et al., sec. 2.10), beside the paper's values.

    .venv/bin/python bench/online.py [--seeds fresh|calibration|both] [--participants 6]
                                     [--trials 4] [--workers 2] [--behaviour JSON]
                                     [--signals JSON] [--online-signals JSON] [--json OUT]

For each preset (amputee-emg ~ S6, amputee-neural ~ S7) and each of ``--participants``
participants (seeds CALIBRATION_SEEDS, which the behaviour was tuned on, and FRESH_SEEDS,
which nobody tuned on): simulate the standard training session (13 movements x 4, 5 s holds),
train on a random half (handtune.evaluate.fit_on_split), optimise one uniform threshold and
per-DOF thresholds and gains on the decoder's test trials (optimize_decoder), score them
offline, then run the virtual-clock hand-matching task through
``LiveService().start_task(..., clock="virtual")``: 16 movements x ``--trials`` trials per
condition, 7 s at 50 % targets, conditions ``kf`` (plain filter), ``uniform`` (the paper's
online condition), ``mkf`` (threshold 0.2, gain 1), ``per_dof`` and ``gate`` (the optimiser's
default, the gate mode: no dead zone, the movement gate and a latch), blinded and
counterbalanced, the participant a :class:`handtune.live.SimulatorSource`.

Prints, per seed set: the offline figures (Figs. 4-7), Fig. 8 (uniform threshold against the
plain filter, offline and online) and the four conditions online (the open question), each
number the median over participants (changes: the median of each participant's own change).
Takes ~10-20 CPU-s per participant (61 k ticks): ~2 min for one seed set of 2 x 6
participants on 2 cores, twice that for ``--seeds both``. docs/simulator.md has the results;
bench/product_loop.py is the product's own loop (per-DOF parameters, through the API).

Sensitivity checks (docs/simulator.md, "Issue 24: the causes, switched one at a time"):
``--behaviour`` overrides fields of the online :class:`~handtune.simulate.Behaviour`,
``--signals`` fields of the :class:`~handtune.simulate.Preset` for the training session and
the task alike (the same electrodes), ``--online-signals`` for the task only (a what-if: the
decoder is trained on the preset's signals).
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import json
import time
from typing import Any

import numpy as np

CALIBRATION_SEEDS = (0, 1, 2, 3, 4, 5)
FRESH_SEEDS = (1000, 1001, 1002, 1003, 1004, 1005)
PRESETS = ("amputee-emg", "amputee-neural")
CONDITIONS = ("kf", "uniform", "mkf", "per_dof", "gate")
COMPARED = {"amputee-emg": "intact", "amputee-neural": "S7"}  # Fig. 8's groups

# George et al.: Figs. 4-8, secs. 3.1-3.6, Table 2 (changes in %, against the plain KF).
PAPER = {
    "amputee-emg": {  # S6 offline; online the paper has the six intact participants
        "neural_selected": "low (S6's arrays lost their signals)",
        "mkf_intended": 15, "mkf_unintended": -90, "okf_intended": "n.s. (p = 0.43)",
        "okf_unintended": -63, "threshold": "0.15 ± 0.11", "gain": "1.11 ± 0.18",
        "uniform_threshold": "0.12-0.17 (intact)",
        "offline_intended": "n.s.", "offline_unintended": -67,
        "online_intended": "n.s. (no or slightly negative impact)", "online_unintended": -47,
        "hold": "+301 %", "hold_s": "0 -> 3.6 s (example trial, Fig. 2)",
    },
    "amputee-neural": {  # S7
        "neural_selected": "median 8 (17 %), max 17 (35 %)",
        "mkf_intended": 20, "mkf_unintended": -84, "okf_intended": "n.s. (p = 0.30)",
        "okf_unintended": -47, "threshold": "0.09 ± 0.12", "gain": "1.23 ± 0.29",
        "uniform_threshold": "0.12",
        "offline_intended": "n.s.", "offline_unintended": -60,
        "online_intended": "n.s. (no or slightly negative impact)", "online_unintended": -49,
        "hold": "significant increase, floor effect", "hold_s": "near 0 (floor)",
    },
}
# The issue's table (amputee-emg, the old participant), for the open question.
ISSUE_20 = {"kf": (0.159, 0.050, 0.14), "uniform": (0.180, 0.001, 0.45),
            "mkf": (0.191, 0.000, 0.47), "per_dof": (0.259, 0.005, 0.22)}
METRICS = ("intended_rmse", "unintended_rmse", "hold_s")


def run_participant(preset: str, seed: int, trials: int,
                    behaviour: dict[str, Any] | None = None,
                    signals: dict[str, Any] | None = None,
                    online_signals: dict[str, Any] | None = None) -> dict[str, Any]:
    """One participant: offline evaluation and the online task (runs in a worker process).
    ``signals`` replace fields of the preset in the training session and the task,
    ``online_signals`` in the task only."""
    import dataclasses

    from handtune.decoder import default_parameters
    from handtune.evaluate import TrialScorer, fit_on_split, optimize_decoder
    from handtune.evaluate.study import source_comparison
    from handtune.live import LiveParams, LiveService, SimulatorSource, TaskConfig
    from handtune.simulate import MOVEMENTS_16, Participant, simulate_session
    from handtune.simulate import PRESETS as SIMULATED

    started = time.perf_counter()
    trained_on = dataclasses.replace(SIMULATED[preset], **(signals or {}))
    session = simulate_session(trained_on, seed)
    decoder, train, test = fit_on_split(session, seed=seed)
    scorer = TrialScorer(decoder, session, test)
    uniform = optimize_decoder(decoder, session, test, mode="uniform")
    per_dof = optimize_decoder(decoder, session, test, mode="per_dof")
    gated = optimize_decoder(decoder, session, test, mode="gate")
    t0, g0 = default_parameters(decoder.cued_)
    offline = {
        "kf": scorer.scores(scorer.kf_output()),
        "uniform": scorer.scores(scorer.output(uniform.thresholds, uniform.gains)),
        "mkf": scorer.scores(scorer.output(t0, g0)),
        "per_dof": scorer.scores(scorer.output(per_dof.thresholds, per_dof.gains)),
        "gate": scorer.scores(scorer.output(gated.thresholds, gated.gains,
                                            stages=gated.stage_arrays)),
    }
    offline = {c: {m: getattr(s, m) for m in METRICS} for c, s in offline.items()}
    evaluation = {"split": {"train": train.tolist(), "test": test.tolist()},
                  "mkf": offline["mkf"]}
    sources = source_comparison(session, evaluation)
    kinds = np.asarray(session.channel_kinds)[decoder.channels_]
    cued = np.asarray(decoder.cued_, dtype=bool)
    prepared = time.perf_counter()

    n = len(decoder.dof_names_)
    params = {
        "kf": LiveParams.kalman(n),
        "uniform": LiveParams.build(uniform.thresholds, uniform.gains),
        "mkf": LiveParams.build(t0, g0),
        "per_dof": LiveParams.build(per_dof.thresholds, per_dof.gains),
        "gate": LiveParams.build(gated.thresholds, gated.gains, stages=gated.stage_arrays),
    }
    config = TaskConfig(
        movements=tuple((label, tuple(float(v) for v in d)) for label, d in MOVEMENTS_16),
        trials=trials, conditions=CONDITIONS, seed=seed)
    participant = Participant.from_preset(
        dataclasses.replace(trained_on, **(online_signals or {})), seed)
    changes = {k: tuple(v) if isinstance(v, list) else v for k, v in (behaviour or {}).items()}
    acting = participant.online_behaviour().replace(**changes)
    service = LiveService()
    task = service.start_task(
        f"{preset}-{seed}", decoder, config, params, clock="virtual",
        source_factory=lambda: SimulatorSource(participant, decoder.dof_names_, seed=seed,
                                               behaviour=acting))
    while (state := service.task(task["id"]))["state"] == "running":
        time.sleep(0.05)
    if state["state"] != "done":
        raise RuntimeError(f"{preset}/{seed}: task {state['state']}: {state['error']}")
    result = state["result"]
    holds = {c: [t["hold_s"] for t in result["trials"] if t["condition"] == c]
             for c in CONDITIONS}
    return {
        "preset": preset, "seed": seed,
        "offline": offline, "sources": sources,
        "n_neural_selected": int(np.sum(kinds == "neural")),
        "okf_thresholds": per_dof.thresholds[cued].tolist(),
        "okf_gains": per_dof.gains[cued].tolist(),
        "uniform_threshold": float(uniform.thresholds[0, 0]),
        "online": {c: {m: result["conditions"][c][m] for m in METRICS} for c in CONDITIONS},
        "online_holds": holds,
        "lag_s": result["lag_s"],
        "timing_s": {"offline": prepared - started, "task": time.perf_counter() - prepared,
                     "ticks": state["duration_s"] * decoder.rate_hz_},
    }


# -- summaries -----------------------------------------------------------------------------------
def _median(values: list[float]) -> float:
    return float(np.median(values)) if values else float("nan")


def _change(runs: list[dict], part: str, a: str, b: str, metric: str) -> float:
    """Median over participants of b's change against a, in %."""
    return _median([100.0 * (r[part][b][metric] / r[part][a][metric] - 1.0) for r in runs
                    if r[part][a][metric]])


def _pct(value: Any) -> str:
    return f"{value:+.0f} %" if isinstance(value, (int, float)) else str(value)


def _quartiles(values: list[float]) -> str:
    q1, q2, q3 = np.percentile(values, [25, 50, 75])
    return f"{q2:.2f} ± {q3 - q1:.2f}"


def summarize(runs: list[dict]) -> dict[str, Any]:
    """Per preset: the figures as printed (JSON-able)."""
    out: dict[str, Any] = {}
    for preset in PRESETS:
        rs = [r for r in runs if r["preset"] == preset]
        if not rs:
            continue
        holds = {c: np.concatenate([r["online_holds"][c] for r in rs]) for c in CONDITIONS}
        out[preset] = {
            "participants": [r["seed"] for r in rs],
            "fig4": {k: {m: _median([r["sources"][k][m] for r in rs if r["sources"][k]])
                         for m in METRICS[:2]} for k in ("neural", "emg", "combined")},
            "fig5_neural_selected": {"median": _median([r["n_neural_selected"] for r in rs]),
                                     "max": max(r["n_neural_selected"] for r in rs)},
            "fig6": {f"{c}_{m}": _change(rs, "offline", "kf", c, m)
                     for c in ("mkf", "per_dof", "gate") for m in METRICS[:2]},
            "fig7": {"thresholds": _quartiles([v for r in rs for v in r["okf_thresholds"]]),
                     "gains": _quartiles([v for r in rs for v in r["okf_gains"]])},
            "uniform_threshold": _median([r["uniform_threshold"] for r in rs]),
            "fig8": {
                "offline_intended": _change(rs, "offline", "kf", "uniform", "intended_rmse"),
                "offline_unintended": _change(rs, "offline", "kf", "uniform",
                                              "unintended_rmse"),
                "online_intended": _change(rs, "online", "kf", "uniform", "intended_rmse"),
                "online_unintended": _change(rs, "online", "kf", "uniform",
                                             "unintended_rmse"),
                "hold_change": _change(rs, "online", "kf", "uniform", "hold_s"),
            },
            "online": {c: {m: _median([r["online"][c][m] for r in rs]) for m in METRICS}
                       for c in CONDITIONS},
            "online_change": {c: {m: _change(rs, "online", "kf", c, m) for m in METRICS}
                              for c in CONDITIONS[1:]},
            "holds": {c: {"p90": float(np.percentile(v, 90)), "max": float(np.max(v)),
                          "share_over_1s": float(np.mean(v > 1.0))}
                      for c, v in holds.items()},
            "per_dof_vs_uniform": {
                m: _change(rs, "online", "uniform", "per_dof", m) for m in METRICS},
            "per_dof_better_hold": int(sum(r["online"]["per_dof"]["hold_s"]
                                           > r["online"]["uniform"]["hold_s"] for r in rs)),
            "lag_s": _median([r["lag_s"] for r in rs]),
        }
    return out


def print_tables(name: str, summary: dict[str, Any]) -> None:
    for preset, s in summary.items():
        p = PAPER[preset]
        print(f"\n## {name} seeds, {preset} (participants {s['participants']})\n")
        print("| figure | paper | simulator |\n|---|---|---|")
        f4 = s["fig4"]
        print("| Fig. 4 MKF intended / unintended RMSE, neural · EMG · combined | combined best "
              "(S7); neural adds nothing (S6) | " + " · ".join(
                  f"{f4[k]['intended_rmse']:.3f} / {f4[k]['unintended_rmse']:.3f}"
                  for k in ("neural", "emg", "combined")) + " |")
        f5 = s["fig5_neural_selected"]
        print(f"| Fig. 5 neural channels among 48 | {p['neural_selected']} | median "
              f"{f5['median']:.0f}, max {f5['max']} |")
        f6 = s["fig6"]
        print(f"| Fig. 6 MKF vs KF, intended | {_pct(p['mkf_intended'])} | "
              f"{_pct(f6['mkf_intended_rmse'])} |")
        print(f"| Fig. 6 MKF vs KF, unintended | {_pct(p['mkf_unintended'])} | "
              f"{_pct(f6['mkf_unintended_rmse'])} |")
        print(f"| Fig. 6 OKF vs KF, intended | {p['okf_intended']} | "
              f"{_pct(f6['per_dof_intended_rmse'])} |")
        print(f"| Fig. 6 OKF vs KF, unintended | {_pct(p['okf_unintended'])} | "
              f"{_pct(f6['per_dof_unintended_rmse'])} |")
        print(f"| gate mode vs KF offline, intended / unintended | (not in the paper) | "
              f"{_pct(f6['gate_intended_rmse'])} / {_pct(f6['gate_unintended_rmse'])} |")
        print(f"| Fig. 7 thresholds, median ± IQR | {p['threshold']} | "
              f"{s['fig7']['thresholds']} |")
        print(f"| Fig. 7 gains, median ± IQR | {p['gain']} | {s['fig7']['gains']} |")
        print(f"| Table 2 uniform optimal threshold | {p['uniform_threshold']} | "
              f"{s['uniform_threshold']:.2f} |")
        f8 = s["fig8"]
        who = COMPARED[preset]
        print(f"| Fig. 8 offline, uniform vs KF, intended ({who}) | {p['offline_intended']} | "
              f"{_pct(f8['offline_intended'])} |")
        print(f"| Fig. 8 offline, uniform vs KF, unintended ({who}) | "
              f"{_pct(p['offline_unintended'])} | {_pct(f8['offline_unintended'])} |")
        print(f"| Fig. 8 online, uniform vs KF, intended ({who}) | {p['online_intended']} | "
              f"{_pct(f8['online_intended'])} |")
        print(f"| Fig. 8 online, uniform vs KF, unintended ({who}) | "
              f"{_pct(p['online_unintended'])} | {_pct(f8['online_unintended'])} |")
        on = s["online"]
        print(f"| Fig. 8 online hold duration, uniform vs KF ({who}) | {p['hold']} | "
              f"{_pct(f8['hold_change'])} ({on['kf']['hold_s']:.2f} -> "
              f"{on['uniform']['hold_s']:.2f} s) |")
        h = s["holds"]["uniform"]
        print(f"| hold durations with the uniform threshold | {p['hold_s']} | 90th percentile "
              f"{h['p90']:.1f} s, longest {h['max']:.1f} s, {100 * h['share_over_1s']:.0f} % "
              "of trials over 1 s |")

        print(f"\nOnline, 16 movements x 4 trials, virtual clock ({preset}; median over "
              "participants; change against the plain KF):\n")
        print("| condition | intended RMSE | unintended RMSE | mean hold |"
              + (" issue 20 (old participant) |" if preset == "amputee-emg" else "")
              + "\n|---|---|---|---|" + ("---|" if preset == "amputee-emg" else ""))
        labels = {"kf": "plain KF", "uniform": "uniform optimal threshold",
                  "mkf": "default MKF (0.2, 1)", "per_dof": "per-DOF optimum",
                  "gate": "gate mode (the optimiser's default)"}
        for c in CONDITIONS:
            v = on[c]
            ch = s["online_change"].get(c)
            cells = [f"{v['intended_rmse']:.3f}", f"{v['unintended_rmse']:.3f}",
                     f"{v['hold_s']:.2f} s"]
            if ch:
                cells = [f"{cells[0]} ({_pct(ch['intended_rmse'])})",
                         f"{cells[1]} ({_pct(ch['unintended_rmse'])})",
                         f"{cells[2]} ({_pct(ch['hold_s'])})"]
            extra = ""
            if preset == "amputee-emg":
                i, u, hold = ISSUE_20.get(c, (np.nan,) * 3)
                extra = (f" {i:.3f} / {u:.3f} / {hold:.2f} s |" if np.isfinite(i)
                         else " — |")
            print(f"| {labels[c]} | " + " | ".join(cells) + " |" + extra)
        pv = s["per_dof_vs_uniform"]
        print(f"\nper-DOF against uniform: intended {_pct(pv['intended_rmse'])}, unintended "
              f"{_pct(pv['unintended_rmse'])}, hold {_pct(pv['hold_s'])}; per-DOF held longer "
              f"for {s['per_dof_better_hold']} of {len(s['participants'])} participants. "
              f"Task lag {s['lag_s']:.2f} s.")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", choices=("both", "calibration", "fresh"), default="fresh")
    parser.add_argument("--participants", type=int, default=6)
    parser.add_argument("--trials", type=int, default=4)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--behaviour", type=json.loads, default=None, metavar="JSON",
                        help='override Behaviour fields, e.g. \'{"spill_sd": 0.2}\' '
                             "(a sensitivity check; the tables then describe that participant)")
    parser.add_argument("--signals", type=json.loads, default=None, metavar="JSON",
                        help='override Preset fields in training and task, e.g. '
                             '\'{"muscle_noise": 0.1}\'')
    parser.add_argument("--online-signals", type=json.loads, default=None, metavar="JSON",
                        help="override Preset fields in the task only (a what-if)")
    parser.add_argument("--json", help="write every participant's numbers and the summaries")
    args = parser.parse_args()
    from handtune.evaluate.study import limit_blas_threads

    sets = {"calibration": CALIBRATION_SEEDS, "fresh": FRESH_SEEDS}
    if args.seeds != "both":
        sets = {args.seeds: sets[args.seeds]}
    jobs = [(name, preset, seed) for name, seeds in sets.items() for preset in PRESETS
            for seed in seeds[: args.participants]]
    started = time.perf_counter()
    runs: dict[str, list[dict]] = {name: [] for name in sets}
    with cf.ProcessPoolExecutor(args.workers, initializer=limit_blas_threads) as pool:
        futures = {pool.submit(run_participant, preset, seed, args.trials, args.behaviour,
                               args.signals, args.online_signals): name
                   for name, preset, seed in jobs}
        for done, future in enumerate(cf.as_completed(futures), 1):
            r = future.result()
            runs[futures[future]].append(r)
            print(f"[{done}/{len(jobs)}] {r['preset']} seed {r['seed']}: offline "
                  f"{r['timing_s']['offline']:.1f} s, task {r['timing_s']['task']:.1f} s "
                  f"({1e3 * r['timing_s']['task'] / r['timing_s']['ticks']:.2f} ms/tick)",
                  flush=True)
    summaries = {}
    for name, rs in runs.items():
        rs.sort(key=lambda r: (r["preset"], r["seed"]))
        summaries[name] = summarize(rs)
        print_tables(name, summaries[name])
    print(f"\n{len(jobs)} participants in {time.perf_counter() - started:.0f} s "
          f"({args.workers} workers)")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"runs": runs, "summaries": summaries}, f, indent=1)


if __name__ == "__main__":
    main()
