"""The ``handtune`` command: simulate, train, evaluate, optimise, study, serve, ...

Each subcommand is a small function that parses nothing itself and calls the library; the
formulas live in ``decoder/`` and ``evaluate/``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from .session import SessionError, load_session


class CommandError(Exception):
    """A user-facing failure: printed as ``handtune: error: ...``, exit status 2."""


def _cmd_simulate(args: argparse.Namespace) -> None:
    from .simulate import simulate_session

    if args.cohort:
        _simulate_cohort(args)
        return
    if args.raw:
        _simulate_raw(args)
        return
    started = time.perf_counter()
    session = simulate_session(
        preset=args.preset, seed=args.seed, trials=args.trials, hold_s=args.hold
    )
    session.save(args.out)
    counts = session.channel_counts()
    print(
        f"wrote {args.out}: {session.n_trials} trials, {session.n_samples} samples "
        f"({session.duration_s:.0f} s), {counts['neural']} neural + {counts['emg']} emg channels "
        f"in {time.perf_counter() - started:.2f} s"
    )


def _cmd_train(args: argparse.Namespace) -> None:
    from .decoder import Decoder
    from .evaluate import fit_on_split

    session = load_session(args.session)
    started = time.perf_counter()
    if args.all_trials:
        decoder = Decoder(channels=args.channels).fit(session)
    else:
        decoder = fit_on_split(session, channels=args.channels, seed=args.seed)[0]
    elapsed = time.perf_counter() - started
    Path(args.output).write_text(decoder.to_json())
    kinds = [session.channel_kinds[c] for c in decoder.channels_]
    held_out = session.n_trials - len(decoder.train_trials_)
    print(f"trials: {len(decoder.train_trials_)} train, {held_out} held out for evaluation")
    print(f"lag: {decoder.lag_} samples ({decoder.lag_ / session.rate_hz * 1000:.0f} ms)")
    print(
        f"channels: {len(kinds)} chosen — {kinds.count('neural')} neural, {kinds.count('emg')} emg"
    )
    timings = ", ".join(f"{k} {v * 1000:.0f} ms" for k, v in decoder.timings_.items())
    print(f"timings: {timings}; total {elapsed * 1000:.0f} ms")
    print(f"wrote {args.output}")


def _simulate_raw(args: argparse.Namespace) -> None:
    from .simulate import save_raw, simulate_raw

    started = time.perf_counter()
    arrays = simulate_raw(args.preset, seed=args.seed, trials=args.trials, hold_s=args.hold)
    save_raw(args.out, arrays)
    print(
        f"wrote {args.out}: raw recording of {float(arrays['duration_s']):.0f} s "
        f"in {time.perf_counter() - started:.1f} s"
    )


def _simulate_cohort(args: argparse.Namespace) -> None:
    from .simulate import simulate_cohort

    started = time.perf_counter()
    out = Path(args.out)
    if out.suffix == ".npz" or (out.exists() and not out.is_dir()):
        raise CommandError(f"{out}: with --cohort the output is a directory")
    out.mkdir(parents=True, exist_ok=True)
    paths = simulate_cohort(args.cohort, out, seed=args.seed, trials=args.trials, hold_s=args.hold)
    print(f"wrote {len(paths)} sessions to {out} in {time.perf_counter() - started:.1f} s")


def _cmd_study(args: argparse.Namespace) -> None:
    from .evaluate.report import ProgressBar, write_report
    from .evaluate.study import StudyError, run_study, summarize_study

    directory = Path(args.directory)
    if not directory.is_dir():
        raise CommandError(f"{directory}: not a directory of session files")
    paths = sorted(directory.glob("*.npz"))
    if not paths:
        raise CommandError(f"{directory}: no session files (*.npz)")
    started = time.perf_counter()
    try:
        results = run_study(
            paths,
            seed=args.seed,
            channels=args.channels,
            protocol=args.protocol,
            executor=args.executor,
            workers=args.workers,
            progress=ProgressBar(),
        )
        wall = time.perf_counter() - started
        for record in results:
            if record["error"]:
                print(f"handtune: warning: {record['session']}: {record['error']}", file=sys.stderr)
        settings = {
            "sessions": str(directory),
            "seed": args.seed,
            "channels": args.channels,
            "protocol": args.protocol,
            "executor": args.executor,
            "wall_time_s": round(wall, 2),
        }
        summary = summarize_study(results, settings=settings)
    except StudyError as exc:
        raise CommandError(str(exc)) from None
    written = write_report(results, summary, args.out)
    print(
        f"studied {summary['n_evaluated']} of {len(paths)} sessions in {wall:.1f} s "
        f"({args.protocol} protocol, {args.executor} executor)"
    )
    blocks = [*summary["groups"].items(), ("whole cohort", summary["cohort"])]
    for group, block in blocks:
        changes = []
        for target in ("mkf", "okf"):
            pct = block["changes_pct"][f"kf_to_{target}"]
            changes.append(
                f"KF -> {target.upper()} intended {_percent(pct['intended_rmse'])}, "
                f"unintended {_percent(pct['unintended_rmse'])}"
            )
        print(f"  {group} (n = {block['n_sessions']}): median RMSE " + "; ".join(changes))
    print(f"wrote {written['index.html']} (+ sessions.csv, summary.json, 4 figures)")


def _percent(value: float | None) -> str:
    return "n/a" if value is None else f"{value:+.0f} %"


def _number(value: float | None, digits: int = 4) -> str:
    return "—" if value is None else f"{value:.{digits}f}"


def _parameter_table(dof_names: list[str], thresholds: list, gains: list) -> list[str]:
    lines = [f"  {'DOF':<12} {'t+':>6} {'t-':>6} {'g+':>6} {'g-':>6}"]
    for name, (tp, tn), (gp, gn) in zip(dof_names, thresholds, gains):
        lines.append(f"  {name:<12} {tp:6.3f} {tn:6.3f} {gp:6.3f} {gn:6.3f}")
    return lines


def _score_table(rows: list[tuple[str, dict]]) -> list[str]:
    lines = [f"  {'':<14} {'intended RMSE':>14} {'unintended RMSE':>16} {'hold (s)':>9}"]
    for label, s in rows:
        lines.append(
            f"  {label:<14} {_number(s['intended_rmse']):>14} "
            f"{_number(s['unintended_rmse']):>16} {_number(s.get('hold_s'), 2):>9}"
        )
    return lines


def _cmd_evaluate(args: argparse.Namespace) -> None:
    from .evaluate import evaluate_session

    session = load_session(args.session)
    result = evaluate_session(
        session,
        seed=args.seed,
        channels=args.channels,
        protocol=args.protocol,
        intended_weight=args.intended_weight,
        uniform=args.uniform,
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
    print("OKF parameters:")
    print(
        "\n".join(
            _parameter_table(
                result["dof_names"], result["okf"]["thresholds"], result["okf"]["gains"]
            )
        )
    )
    timing = result["timing_s"]
    print(f"timing: train {timing['train']:.2f} s, optimise {timing['optimize']:.2f} s")


def _write_atomically(path: Path, text: str) -> None:
    from .files import write_atomic

    write_atomic(path, lambda f: f.write(text.encode()))


def _cmd_optimize(args: argparse.Namespace) -> None:
    import numpy as np

    from .decoder import Decoder
    from .evaluate import default_test_trials, optimize_decoder, split_trials

    session = load_session(args.session)
    path = Path(args.decoder)
    decoder = Decoder.from_json(path.read_text())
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
        mode="uniform" if args.uniform else "per_dof",
        intended_weight=args.intended_weight,
    )
    decoder.set_parameters(result.thresholds, result.gains)
    _write_atomically(path, decoder.to_json())
    print(
        f"optimised ({result.mode}, intended weight {result.intended_weight:g}) on "
        f"{len(trials)} trials in {result.timing_s:.2f} s: intended RMSE "
        f"{_number(result.intended_rmse)}, unintended RMSE {_number(result.unintended_rmse)}, "
        f"hold {result.hold_s:.2f} s"
    )
    print(
        "\n".join(
            _parameter_table(
                list(decoder.dof_names_), result.thresholds.tolist(), result.gains.tolist()
            )
        )
    )
    print(f"wrote {path}")


def _weights(text: str) -> tuple[float, ...]:
    try:
        weights = tuple(float(w) for w in text.split(",") if w.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}")
    if not weights or any(not w >= 0 for w in weights):
        raise argparse.ArgumentTypeError(f"expected non-negative weights, got {text!r}")
    return weights


def _cmd_frontier(args: argparse.Namespace) -> None:
    from .evaluate import DEFAULT_WEIGHTS, fit_on_split, frontier

    session = load_session(args.session)
    started = time.perf_counter()
    decoder, train, test = fit_on_split(session, channels=args.channels, seed=args.seed)
    train_s = time.perf_counter() - started
    result = frontier(
        decoder, session, test, weights=args.weights or DEFAULT_WEIGHTS, refine=args.refine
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
    print(f"{Path(args.session).name}: frontier on {len(test)} test trials (seed {args.seed})")
    print(
        f"  {'weight':>6} {'intended':>9} {'Δ vs KF':>8} {'unintended':>11} {'Δ vs KF':>8} "
        f"{'hold (s)':>9}  beats KF  dominated"
    )
    print(
        f"  {'KF':>6} {_number(kf['intended_rmse']):>9} {'':>8} "
        f"{_number(kf['unintended_rmse']):>11} {'':>8} {_number(kf['hold_s'], 2):>9}"
    )
    for p in result["points"]:
        changes = []
        for key in ("intended_rmse", "unintended_rmse"):
            base, value = kf[key], p[key]
            changes.append("n/a" if not base or value is None else f"{(value / base - 1):+.0%}")
        print(
            f"  {p['intended_weight']:>6g} {_number(p['intended_rmse']):>9} {changes[0]:>8} "
            f"{_number(p['unintended_rmse']):>11} {changes[1]:>8} {p['hold_s']:>9.2f}  "
            f"{'yes' if p['beats_kf'] else 'no':>8}  {'yes' if p['dominated'] else 'no':>9}"
        )
    print(f"timing: train {train_s:.2f} s, frontier {result['timing_s']:.2f} s")


def _cmd_serve(args: argparse.Namespace) -> None:
    import uvicorn

    from .api import Settings, create_app
    from .api.auth import load_or_create_token
    from .api.server import page_url, redact_access_log

    data_dir = Path(args.data_dir)
    settings = Settings(
        data_dir=data_dir, host=args.host, port=args.port, viser_port=args.viser_port,
        demo=args.demo, token=load_or_create_token(data_dir),
    )
    app = create_app(settings)
    print(f"handtune {settings.data_dir.resolve()}: open the dashboard at\n\n    "
          f"{page_url(settings)}\n\n(the token is kept in {data_dir / 'token'})", flush=True)
    if args.host not in ("127.0.0.1", "localhost", "::1"):
        print(f"warning: listening on {args.host}: anyone who can reach it needs only the token",
              file=sys.stderr)
    redact_access_log()
    uvicorn.run(app, host=args.host, port=args.port, log_level="info")


def _cmd_features(args: argparse.Namespace) -> None:
    from .evaluate.report import ProgressBar
    from .features import raw_to_session

    started = time.perf_counter()
    bar = ProgressBar(label="% of the recording")
    session = raw_to_session(args.raw, progress=lambda fraction: bar(round(fraction * 100), 100))
    session.save(args.output)
    for kind, report in session.meta.get("features", {}).items():
        if isinstance(report, dict) and report.get("nonfinite_samples"):
            print(f"warning: {kind}: {report['nonfinite_samples']} non-finite raw samples; "
                  f"{report['bad_frames']} frames affected (each channel held at its last finite "
                  "value there)", file=sys.stderr)
    counts = session.channel_counts()
    print(
        f"wrote {args.output}: {session.n_samples} frames at {session.rate_hz:g} Hz, "
        f"{counts['neural']} neural + {counts['emg']} emg features, {session.n_trials} trials "
        f"in {time.perf_counter() - started:.1f} s"
    )


def _cmd_import(args: argparse.Namespace) -> None:
    from .importers import import_file

    session = import_file(args.format, args.file)
    session.save(args.output)
    print(
        f"wrote {args.output}: {session.n_samples} samples, {session.n_channels} channels, "
        f"{session.n_trials} trials, DOFs {', '.join(session.dof_names)}"
    )


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="handtune", description=__doc__.splitlines()[0])
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = commands.add_parser("simulate", help="simulate a training session (or a cohort)")
    p.add_argument("out", metavar="OUT.npz|DIR", help="session file, or directory with --cohort")
    p.add_argument(
        "--cohort",
        metavar="SPEC",
        help="write a cohort into the directory OUT, e.g. amputee-emg:66,amputee-neural:22",
    )
    p.add_argument("--preset", default="amputee-emg")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--trials", type=int, default=4, help="trials per movement")
    p.add_argument("--hold", type=float, default=5.0, help="hold time in seconds")
    p.add_argument(
        "--raw",
        action="store_true",
        help="write a raw recording (1 kHz EMG, spike times) for `handtune features`",
    )
    p.set_defaults(func=_cmd_simulate)

    p = commands.add_parser("train", help="train a decoder on a session")
    p.add_argument("session", metavar="SESSION.npz")
    p.add_argument("-o", "--output", required=True, metavar="DECODER.json")
    p.add_argument("--channels", type=int, default=48)
    p.add_argument("--seed", type=int, default=0, help="seed of the per-movement half split")
    p.add_argument(
        "--all-trials",
        action="store_true",
        help="train on every trial (a final decoder; nothing is held out for optimisation)",
    )
    p.set_defaults(func=_cmd_train)

    p = commands.add_parser("study", help="evaluate every session in a directory, write a report")
    p.add_argument("directory", metavar="DIR", help="directory of session files (*.npz)")
    p.add_argument("--out", required=True, metavar="REPORT_DIR")
    p.add_argument(
        "--executor", default="process", help="process (default), thread or dask:ADDRESS"
    )
    p.add_argument("--workers", type=int, default=None, help="pool size (default: CPU count)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--channels", type=int, default=48)
    p.add_argument("--protocol", choices=["paper", "nested"], default="paper")
    p.set_defaults(func=_cmd_study)

    p = commands.add_parser("evaluate", help="split, train, optimise and score one session")
    p.add_argument("session", metavar="SESSION.npz")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--channels", type=int, default=48)
    p.add_argument("--protocol", choices=["paper", "nested"], default="paper")
    p.add_argument("--intended-weight", type=float, default=1.0, metavar="W")
    p.add_argument("--uniform", action="store_true", help="one threshold for all DOFs")
    p.set_defaults(func=_cmd_evaluate)

    p = commands.add_parser("optimize", help="optimise a decoder file's thresholds and gains")
    p.add_argument("session", metavar="SESSION.npz")
    p.add_argument("-d", "--decoder", required=True, metavar="DECODER.json")
    p.add_argument("--uniform", action="store_true", help="one threshold for all DOFs")
    p.add_argument(
        "--seed",
        type=int,
        default=0,
        help="split seed, used only when the decoder trained on every trial",
    )
    p.add_argument("--intended-weight", type=float, default=1.0, metavar="W")
    p.set_defaults(func=_cmd_optimize)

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
    p.set_defaults(func=_cmd_frontier)

    p = commands.add_parser("serve", help="run the dashboard server (REST API and page)")
    p.add_argument("--host", default="127.0.0.1", help="bind address (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=8000)
    p.add_argument("--viser-port", type=int, default=8080, help="the 3D hand viewer's port")
    p.add_argument("--data-dir", default="sessions", metavar="DIR",
                   help="database, token, sessions and decoders (default: sessions/)")
    p.add_argument("--demo", action="store_true",
                   help="on a first start, simulate a participant and train a decoder")
    p.set_defaults(func=_cmd_serve)

    p = commands.add_parser("features", help="raw EMG / neural recording -> format-1 session")
    p.add_argument("raw", metavar="RAW.npz")
    p.add_argument("-o", "--output", required=True, metavar="SESSION.npz")
    p.set_defaults(func=_cmd_features)

    p = commands.add_parser("import", help="import a .mat, NinaPro or raw file as a session")
    p.add_argument("format", choices=["mat", "ninapro", "raw"])
    p.add_argument("file", metavar="FILE")
    p.add_argument("-o", "--output", required=True, metavar="SESSION.npz")
    p.set_defaults(func=_cmd_import)

    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        args.func(args)
    except (SessionError, CommandError, ValueError, OSError) as exc:  # OSError: files
        print(f"handtune: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
