"""``handtune evaluate``, ``optimize`` and ``frontier``: tune and score the thresholds, gains and
output stages of one session's decoder (handtune.evaluate)."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from ..decoder import stages as registry
from ..session import load_session
from .common import CommandError, _number, _score_table

# handtune.evaluate.optimize's OBJECTIVES and DEFAULT_OBJECTIVE (a test keeps them equal),
# here so that building the parser (``handtune --help``) imports no scipy; the stages come
# from their registry (numpy only).
OBJECTIVES = ("pooled", "per-dof")
DEFAULT_OBJECTIVE = "pooled"
# handtune.evaluate's CRITERIA, DEFAULT_CRITERION and NESTED_TUNING, likewise (issue 25).
CRITERIA = ("tuning", "cv", "cv-bound")
DEFAULT_CRITERION = "cv-bound"
NESTED_TUNING = ("inner", "training")
MODES = ("per_dof", "uniform", "gate")  # handtune.evaluate.optimize's MODES, likewise


def _stage_names(text: str) -> tuple[str, ...]:
    names = tuple(s.strip() for s in text.split(",") if s.strip())
    known = registry.tunable_names()
    unknown = [n for n in names if n not in known]
    if unknown:
        raise argparse.ArgumentTypeError(f"unknown stage(s) {unknown}; expected names from "
                                         f"{','.join(known)}")
    return names


def _fraction(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (value >= 0 and value < float("inf")):
        raise argparse.ArgumentTypeError(f"expected a finite number >= 0, got {text!r}")
    return value


def _weights(text: str) -> tuple[float, ...]:
    try:
        weights = tuple(float(w) for w in text.split(",") if w.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}")
    if not weights or any(not w >= 0 for w in weights):
        raise argparse.ArgumentTypeError(f"expected non-negative weights, got {text!r}")
    return weights


def _tuning_options(p: argparse.ArgumentParser, constraint: bool = True) -> None:
    p.add_argument("--objective", choices=OBJECTIVES, default=DEFAULT_OBJECTIVE,
                   help="pooled: w_i x intended + w_u x unintended RMSE over all (trial, DOF) "
                        "pairs; per-dof: the mean over DOFs of each DOF's intended and "
                        f"unintended means (default {DEFAULT_OBJECTIVE})")
    p.add_argument("--stages", type=_stage_names, default=(), metavar="S1,S2",
                   help="output stages to tune per DOF: "
                        f"{','.join(registry.tunable_names())} (default none)")
    if constraint:
        p.add_argument("--max-intended-increase", type=_fraction, default=None, metavar="X",
                       help="search the intended weight for the largest unintended cut whose "
                            "intended RMSE stays within (1 + X) x the KF's on the tuning "
                            "trials (e.g. 0.05)")
        p.add_argument("--criterion", choices=CRITERIA, default=DEFAULT_CRITERION,
                       help="what the limit is held to: the tuning trials' own change, also "
                            "its cross-validated prediction (cv), or also the upper end of "
                            f"the prediction's 80 %% interval (default {DEFAULT_CRITERION})")


def _parameter_table(dof_names: list[str], thresholds: list, gains: list,
                     stages: dict | None = None) -> list[str]:
    shown = [(registry.get(k), v) for k, v in (stages or {}).items() if v is not None]
    head = f"  {'DOF':<12} {'t+':>6} {'t-':>6} {'g+':>6} {'g-':>6}"
    head += "".join(f" {stage.heading or stage.name:>8}" for stage, _ in shown)
    lines = [head]
    for i, (name, (tp, tn), (gp, gn)) in enumerate(zip(dof_names, thresholds, gains)):
        line = f"  {name:<12} {tp:6.3f} {tn:6.3f} {gp:6.3f} {gn:6.3f}"
        for stage, values in shown:  # a nullable stage: off or 3 digits; else 3 decimals
            v = values[i]
            line += (f" {'off' if v is None else f'{v:.3g}':>8}" if stage.nullable
                     else f" {v:8.3f}")
        lines.append(line)
    return lines


def _constraint_text(constraint: dict | None) -> str:
    if not constraint:
        return ""
    text = (f"; constraint intended <= KF x {1 + constraint['max_intended_increase']:g}: "
            f"{'met' if constraint['met'] else 'NOT met'} on the tuning trials "
            f"({constraint['intended_change']:+.1%})")
    if "met_on_scored" in constraint and constraint["intended_change_on_scored"] is not None:
        text += (f", {'met' if constraint['met_on_scored'] else 'not met'} on the scored "
                 f"trials ({constraint['intended_change_on_scored']:+.1%})")
    return text


def _cmd_evaluate(args: argparse.Namespace) -> None:
    from ..evaluate import evaluate_session

    session = load_session(args.session)
    result = evaluate_session(
        session,
        seed=args.seed,
        channels=args.channels,
        protocol=args.protocol,
        intended_weight=args.intended_weight,
        uniform=args.uniform,
        objective=args.objective,
        stages=args.stages,
        max_intended_increase=args.max_intended_increase,
        criterion=args.criterion,
        nested_tuning=args.nested_tuning,
    )
    if args.json:
        print(json.dumps(result, allow_nan=False))
        return
    kinds = result["channel_kinds_selected"]
    lag = result["lag_samples"]
    print(
        f"{Path(args.session).name}: {session.n_trials} trials "
        f"({len(result['split']['train'])} train / {len(result['split']['test'])} test, "
        f"seed {args.seed}), lag {lag} samples ({lag / session.rate_hz * 1000:.0f} ms), "
        f"{len(result['selected_channels'])} channels ({kinds['neural']} neural, "
        f"{kinds['emg']} emg); protocol {result['protocol']}, intended weight "
        f"{result['intended_weight']:g}"
    )
    print("\n".join(_score_table([(k.upper(), result[k]) for k in ("kf", "mkf", "okf")])))
    okf = result["okf"]
    print(f"objective {okf['objective_kind']}, intended weight {okf['intended_weight']:.3g}"
          + _constraint_text(okf["constraint"]))
    print("OKF parameters:")
    print("\n".join(_parameter_table(result["dof_names"], okf["thresholds"], okf["gains"],
                                     okf["stages"])))
    timing = result["timing_s"]
    print(f"timing: train {timing['train']:.2f} s, optimise {timing['optimize']:.2f} s")


def _write_atomically(path: Path, text: str) -> None:
    from ..files import write_atomic

    write_atomic(path, lambda f: f.write(text.encode()))


def _cmd_optimize(args: argparse.Namespace) -> None:
    import numpy as np

    from ..decoder import Decoder
    from ..evaluate import default_test_trials, optimize_decoder, recommended_mode, split_trials

    if args.uniform and args.mode not in (None, "uniform"):
        raise CommandError(f"--uniform and --mode {args.mode} contradict each other")
    session = load_session(args.session)
    path = Path(args.decoder)
    decoder = Decoder.from_json(path.read_text())
    mode = "uniform" if args.uniform else args.mode or recommended_mode(decoder)
    trials = default_test_trials(decoder, session)  # refuses another session
    if np.isin(trials, decoder.train_trials_).all():  # trained on every trial
        trials = split_trials(session, args.seed)[1]
        print(
            f"handtune: warning: the decoder trained on every trial; optimising on the seed-"
            f"{args.seed} test half ({len(trials)} trials), which it has also seen",
            file=sys.stderr,
        )
    result = optimize_decoder(
        decoder,
        session,
        trials,
        mode=mode,
        intended_weight=args.intended_weight,
        objective=args.objective,
        stages=args.stages,
        max_intended_increase=args.max_intended_increase,
        criterion=args.criterion,
    )
    decoder.set_parameters(result.thresholds, result.gains)
    if result.stages is not None:
        decoder.set_stages(result.stages)
    _write_atomically(path, decoder.to_json())
    print(
        f"optimised ({result.mode}, {result.objective_kind} objective, intended weight "
        f"{result.intended_weight:.3g}) on {len(trials)} trials in {result.timing_s:.2f} s: "
        f"intended RMSE {_number(result.intended_rmse)}, unintended RMSE "
        f"{_number(result.unintended_rmse)}, hold {result.hold_s:.2f} s"
        + _constraint_text(result.constraint)
    )
    print(
        "\n".join(
            _parameter_table(
                list(decoder.dof_names_), result.thresholds.tolist(), result.gains.tolist(),
                result.stages,
            )
        )
    )
    print(f"wrote {path}")


def _cmd_frontier(args: argparse.Namespace) -> None:
    from ..evaluate import DEFAULT_WEIGHTS, fit_on_split, frontier

    session = load_session(args.session)
    started = time.perf_counter()
    decoder, train, test = fit_on_split(session, channels=args.channels, seed=args.seed)
    train_s = time.perf_counter() - started
    result = frontier(
        decoder, session, test, weights=args.weights or DEFAULT_WEIGHTS, refine=args.refine,
        objective=args.objective, stages=args.stages, compare_stages=args.compare_stages,
    )
    result = {
        **result,
        "train_s": train_s,
        "lag_samples": int(decoder.lag_),
        "split": {"train": train.tolist(), "test": test.tolist()},
        "dof_names": list(session.dof_names),
    }
    if args.json:
        print(json.dumps(result, allow_nan=False))
        return
    kf = result["kf"]
    print(f"{Path(args.session).name}: frontier on {len(test)} test trials (seed {args.seed}, "
          f"{result['objective_kind']} objective"
          + (f", stages {'+'.join(result['stages'])}" if result["stages"] else "") + ")")
    _frontier_table(kf, result["points"])
    if "stages_points" in result:
        print(f"with {'+'.join(result['compare_stages'])} tuned too "
              "(last column: unintended RMSE against today's point of the same weight):")
        _frontier_table(kf, result["stages_points"], result["points"])
    print(f"timing: train {train_s:.2f} s, frontier {result['timing_s']:.2f} s")


def _frontier_table(kf: dict, points: list[dict], today: list[dict] | None = None) -> None:
    """One curve's points against the KF (and, with ``today``, each point's unintended RMSE
    against today's point of the same weight)."""
    print(
        f"  {'weight':>6} {'intended':>9} {'Δ vs KF':>8} {'unintended':>11} {'Δ vs KF':>8} "
        f"{'hold (s)':>9}  beats KF  dominated" + ("  Δ unintended" if today else "")
    )
    print(
        f"  {'KF':>6} {_number(kf['intended_rmse']):>9} {'':>8} "
        f"{_number(kf['unintended_rmse']):>11} {'':>8} {_number(kf['hold_s'], 2):>9}"
    )
    before = {p["intended_weight"]: p for p in today or ()}
    for p in points:
        changes = []
        for key in ("intended_rmse", "unintended_rmse"):
            base, value = kf[key], p[key]
            changes.append("n/a" if not base or value is None else f"{(value / base - 1):+.0%}")
        line = (
            f"  {p['intended_weight']:>6g} {_number(p['intended_rmse']):>9} {changes[0]:>8} "
            f"{_number(p['unintended_rmse']):>11} {changes[1]:>8} {p['hold_s']:>9.2f}  "
            f"{'yes' if p['beats_kf'] else 'no':>8}  {'yes' if p['dominated'] else 'no':>9}"
        )
        if today:
            old = before.get(p["intended_weight"], {}).get("unintended_rmse")
            new = p["unintended_rmse"]
            line += f"  {'n/a' if not old or new is None else f'{(new / old - 1):+.1%}':>13}"
        print(line)


def add_evaluate_parser(commands: Any) -> None:
    """Register ``handtune evaluate``."""
    p = commands.add_parser("evaluate", help="split, train, optimise and score one session")
    p.add_argument("session", metavar="SESSION.npz")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--channels", type=int, default=48)
    p.add_argument("--protocol", choices=["paper", "nested"], default="paper")
    p.add_argument("--intended-weight", type=float, default=1.0, metavar="W")
    p.add_argument("--uniform", action="store_true", help="one threshold for all DOFs")
    p.add_argument("--nested-tuning", choices=NESTED_TUNING, default="inner",
                   help="nested protocol: tune an inner decoder on half of the training "
                        "trials (inner, default) or the decoder on its own training trials")
    _tuning_options(p)
    p.set_defaults(func=_cmd_evaluate)


def add_optimize_parser(commands: Any) -> None:
    """Register ``handtune optimize``."""
    p = commands.add_parser("optimize", help="optimise a decoder file's parameters (thresholds, gains, stages)")
    p.add_argument("session", metavar="SESSION.npz")
    p.add_argument("-d", "--decoder", required=True, metavar="DECODER.json")
    p.add_argument("--mode", choices=MODES, default=None,
                   help="per_dof (thresholds and gains), uniform (one threshold) or gate (no "
                        "dead zone: the movement gate and a latch); default: gate for a "
                        "decoder with its movement classifier, else per_dof")
    p.add_argument("--uniform", action="store_true", help="one threshold for all DOFs "
                   "(--mode uniform)")
    p.add_argument(
        "--seed",
        type=int,
        default=0,
        help="split seed, used only when the decoder trained on every trial",
    )
    p.add_argument("--intended-weight", type=float, default=1.0, metavar="W")
    _tuning_options(p)
    p.set_defaults(func=_cmd_optimize)


def add_frontier_parser(commands: Any) -> None:
    """Register ``handtune frontier``."""
    p = commands.add_parser("frontier", help="the intended / unintended trade-off of a session")
    p.add_argument("session", metavar="SESSION.npz")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--channels", type=int, default=48)
    p.add_argument(
        "--weights",
        type=_weights,
        default=None,
        metavar="W1,W2,...",
        help="intended weights (default 0.5,1,1.5,2,3,4)",
    )
    p.add_argument(
        "--refine",
        type=int,
        default=0,
        metavar="N",
        help="up to N extra weights bisecting towards a point that beats the KF",
    )
    _tuning_options(p, constraint=False)
    p.add_argument("--compare-stages", type=_stage_names, default=(), metavar="S1,S2",
                   help="also a second curve, the same weights with these output stages "
                        f"tuned too ({','.join(registry.tunable_names())}): what they buy")
    p.set_defaults(func=_cmd_frontier)
