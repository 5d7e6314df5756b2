"""The ``handtune`` command: simulate, train, evaluate, optimise, study, serve, ...

Each subcommand is a small function that parses nothing itself and calls the library; the
formulas live in ``decoder/`` and ``evaluate/``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

from .cli_users import UsersError
from .errors import Refused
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
    from .evaluate.study import StudyError, run_study
    from .evaluate.summary import summarize_study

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


def _parameter_table(dof_names: list[str], thresholds: list, gains: list,
                     stages: dict | None = None) -> list[str]:
    stages = stages or {}
    latch, competition = stages.get("latch"), stages.get("competition")
    head = f"  {'DOF':<12} {'t+':>6} {'t-':>6} {'g+':>6} {'g-':>6}"
    head += f" {'latch C':>8}" * (latch is not None) + f" {'compete':>8}" * (competition is not None)
    lines = [head]
    for i, (name, (tp, tn), (gp, gn)) in enumerate(zip(dof_names, thresholds, gains)):
        line = f"  {name:<12} {tp:6.3f} {tn:6.3f} {gp:6.3f} {gn:6.3f}"
        if latch is not None:
            line += f" {'off' if latch[i] is None else f'{latch[i]:.3g}':>8}"
        if competition is not None:
            line += f" {competition[i]:8.3f}"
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


# handtune.evaluate.optimize's OBJECTIVES, DEFAULT_OBJECTIVE and STAGES (a test keeps them
# equal), here so that building the parser (``handtune --help``) imports no numeric module.
OBJECTIVES = ("pooled", "per-dof")
DEFAULT_OBJECTIVE = "pooled"
STAGES = ("latch", "competition")


def _stage_names(text: str) -> tuple[str, ...]:
    names = tuple(s.strip() for s in text.split(",") if s.strip())
    unknown = [n for n in names if n not in STAGES]
    if unknown:
        raise argparse.ArgumentTypeError(f"unknown stage(s) {unknown}; expected names from "
                                         f"{','.join(STAGES)}")
    return names


def _fraction(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (value >= 0 and value < float("inf")):
        raise argparse.ArgumentTypeError(f"expected a finite number >= 0, got {text!r}")
    return value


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
        objective=args.objective,
        stages=args.stages,
        max_intended_increase=args.max_intended_increase,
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
        objective=args.objective,
        stages=args.stages,
        max_intended_increase=args.max_intended_increase,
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
        decoder, session, test, weights=args.weights or DEFAULT_WEIGHTS, refine=args.refine,
        objective=args.objective, stages=args.stages,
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
    # A taken port is said before anything is printed or written, in one line with the option.
    from .api.server import port_problem

    problem = port_problem(args.host, args.port, "--port") or (
        port_problem(args.host, args.viser_port, "--viser-port") if args.viser_port else None)
    if problem:
        raise CommandError(problem)
    if args.audit_key:  # every store this process opens (the first start's too) uses it
        from .store.seals import KEY_ENV

        os.environ[KEY_ENV] = str(Path(args.audit_key).resolve())
    token = _first_start(data_dir, load_or_create_token(data_dir))
    settings = Settings(
        data_dir=data_dir, host=args.host, port=args.port, viser_port=args.viser_port,
        demo=args.demo, token=token,
        audit_key_file=Path(args.audit_key) if args.audit_key else None,
    )
    app = create_app(settings)
    print(f"handtune {settings.data_dir.resolve()}: open the dashboard at\n\n    "
          f"{page_url(settings)}\n\n(it signs you in as admin; the token is kept in "
          f"{data_dir / 'token'}; accounts: `handtune users --help`)", flush=True)
    if args.host not in ("127.0.0.1", "localhost", "::1"):
        print(f"warning: listening on {args.host}: put TLS in front of it (docs/security.md); "
              "the printed address signs anyone in as admin", file=sys.stderr)
    redact_access_log()
    uvicorn.run(app, host=args.host, port=args.port, log_level="info")


def _first_start(data_dir: Path, token: str) -> str:
    """The first admin and its printed token (handtune.api.firststart), before printing."""
    from .api.firststart import ensure_admin
    from .store.audit import AuditLog
    from .store.db import Database
    from .store.users import UserRepository

    db = Database(data_dir)
    try:
        return ensure_admin(UserRepository(db, AuditLog(db)), token, data_dir)
    finally:
        db.close()


def _audit_store(args: argparse.Namespace):
    """The audit trail of ``--data-dir`` (with ``--audit-key``), without the rest of a store:
    nothing is swept or marked, a running server is not disturbed."""
    from .store.audit import AuditLog
    from .store.db import Database
    from .store.seals import Seals

    data_dir = Path(args.data_dir)
    if not (data_dir / "handtune.db").is_file():
        raise CommandError(f"{data_dir}: no handtune store here (no handtune.db)")
    db = Database(data_dir)
    try:
        return db, AuditLog(db, Seals(db, args.audit_key))
    except RuntimeError as exc:  # an unreadable key file
        db.close()
        raise CommandError(str(exc)) from None


def _cmd_audit_verify(args: argparse.Namespace) -> int:
    db, audit = _audit_store(args)
    try:
        state = audit.check()
        kept = None
        if args.head:
            text = Path(args.head).read_text() if Path(args.head).is_file() else args.head
            try:
                kept = json.loads(text)
            except json.JSONDecodeError as exc:
                raise CommandError(f"--head: not the JSON of `handtune audit head`: {exc}") from None
            if not isinstance(kept, dict) or "seq" not in kept or "mac" not in kept:
                raise CommandError("--head: expected the JSON of `handtune audit head`")
        if args.json:
            out = dict(state)
            if kept is not None:
                out["head_kept"] = audit.seals.contains(kept)
            print(json.dumps(out, indent=2))
        else:
            print(f"{db.data_dir}: {state['seals']} seals, {state['audit_rows']} audit rows, "
                  f"{state['versions']} parameter versions, {state['decoders']} decoders; "
                  f"key {state['key']['file']} (id {state['key']['id']})")
            for problem in state["problems"]:
                print(f"  problem: {problem['what']}  [{problem['key']}]")
            if state["acknowledged"]:
                print(f"  {state['acknowledged']} problem(s) acknowledged earlier")
            if kept is not None:
                print(f"  exported head seal {kept.get('seq')}: "
                      + ("still in the chain" if audit.seals.contains(kept) else
                         "NOT in the chain (it was cut off or rewritten)"))
            print("verified" if state["ok"] else "FAILED: parameter changes are locked until "
                  "an admin acknowledges (POST /api/audit/acknowledge)")
        ok = state["ok"] and (kept is None or audit.seals.contains(kept))
        return 0 if ok else 1
    finally:
        db.close()


def _cmd_audit_head(args: argparse.Namespace) -> int:
    db, audit = _audit_store(args)
    try:
        text = json.dumps(audit.seals.head(), indent=2)
    finally:
        db.close()
    if args.output:
        from .files import write_atomic

        write_atomic(Path(args.output), lambda f: f.write((text + "\n").encode()))
        print(f"wrote {args.output}")
    else:
        print(text)
    return 0


def _cmd_demo(args: argparse.Namespace) -> None:
    """Simulate a participant into the store and train a decoder there (the server's own
    services), so both appear in the dashboard of ``handtune serve --data-dir`` the same."""
    from . import services
    from .evaluate import evaluate_decoder
    from .simulate import simulate_session
    from .store import Store, session_summary

    started = time.perf_counter()
    session = simulate_session(preset=args.preset, seed=args.seed, trials=args.trials,
                               hold_s=args.hold)
    if args.participant:
        session.meta["participant"] = args.participant
    # Trained before anything is stored: a session that cannot train leaves the store alone.
    trained = services.train(session, channels=args.channels, seed=0, protocol="paper")
    store = Store(args.data_dir)
    try:
        tmp = store.tmp_path(".npz")
        session.save(tmp)
        row = store.add_session(tmp, session_summary(session), original_name=None,
                                source="demo", session=session)
        decoder = services.store_trained(store, trained, session_id=row["id"], actor="demo",
                                         source="cli")
        model = store.decoder_model(decoder["id"])
    finally:
        store.close()
    scores = evaluate_decoder(model, session, traces=False)
    print(f"stored session {row['id']} ({row.get('participant') or args.preset}, "
          f"{row['n_trials']} trials) and decoder {decoder['id']} (lag {decoder['lag_samples']} "
          f"samples, {decoder['channels']} channels) in {Path(args.data_dir)} "
          f"in {time.perf_counter() - started:.1f} s")
    print(f"test trials ({len(scores['trials'])}):")
    print("\n".join(_score_table([("plain KF", scores["kf"]), ("default MKF", scores["mkf"])])))
    print(f"open it: handtune serve --data-dir {args.data_dir} (Sessions and Tune show both)")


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


def _tuning_options(p: argparse.ArgumentParser, constraint: bool = True) -> None:
    p.add_argument("--objective", choices=OBJECTIVES, default=DEFAULT_OBJECTIVE,
                   help="pooled: w_i x intended + w_u x unintended RMSE over all (trial, DOF) "
                        "pairs; per-dof: the mean over DOFs of each DOF's intended and "
                        f"unintended means (default {DEFAULT_OBJECTIVE})")
    p.add_argument("--stages", type=_stage_names, default=(), metavar="S1,S2",
                   help=f"output stages to tune per DOF: {','.join(STAGES)} (default none)")
    if constraint:
        p.add_argument("--max-intended-increase", type=_fraction, default=None, metavar="X",
                       help="search the intended weight for the largest unintended cut whose "
                            "intended RMSE stays within (1 + X) x the KF's on the tuning "
                            "trials (e.g. 0.05)")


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
    _tuning_options(p)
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
    _tuning_options(p)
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
    _tuning_options(p, constraint=False)
    p.set_defaults(func=_cmd_frontier)

    p = commands.add_parser("serve", help="run the dashboard server (REST API and page)")
    p.add_argument("--host", default="127.0.0.1", help="bind address (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=8000)
    p.add_argument("--viser-port", type=int, default=8080, help="the 3D hand viewer's port")
    p.add_argument("--data-dir", default="sessions", metavar="DIR",
                   help="database, token, sessions and decoders (default: sessions/)")
    p.add_argument("--demo", action="store_true",
                   help="on a first start, simulate a participant and train a decoder")
    p.add_argument("--audit-key", default=None, metavar="FILE",
                   help="the audit trail's key file (default: $HANDTUNE_AUDIT_KEY_FILE or "
                        "DIR/audit.key, made on first start)")
    p.set_defaults(func=_cmd_serve)

    p = commands.add_parser("audit", help="verify the audit trail, export its head")
    audit = p.add_subparsers(dest="audit_command", required=True, metavar="ACTION")
    for name, func, text in (
            ("verify", _cmd_audit_verify, "verify the trail (exit status 1 when it fails)"),
            ("head", _cmd_audit_head, "print the chain's head, to keep outside the server")):
        q = audit.add_parser(name, help=text)
        q.add_argument("--data-dir", default="sessions", metavar="DIR",
                       help="the server's data directory (default: sessions/)")
        q.add_argument("--audit-key", default=None, metavar="FILE",
                       help="the key file (default: $HANDTUNE_AUDIT_KEY_FILE or DIR/audit.key)")
        if name == "verify":
            q.add_argument("--head", default=None, metavar="FILE|JSON",
                           help="an exported head: check that it is still in the chain")
            q.add_argument("--json", action="store_true", help="print the full report")
        else:
            q.add_argument("-o", "--output", default=None, metavar="FILE")
        q.set_defaults(func=func)

    p = commands.add_parser("demo", help="simulate a participant and train a decoder into "
                                         "the dashboard's store")
    p.add_argument("--data-dir", default="sessions", metavar="DIR",
                   help="the store `handtune serve` uses (default: sessions/)")
    p.add_argument("--preset", default="amputee-emg",
                   choices=["amputee-emg", "amputee-neural", "intact-semg"])
    p.add_argument("--seed", type=int, default=0, help="which simulated participant")
    p.add_argument("--trials", type=int, default=4, help="trials per movement")
    p.add_argument("--hold", type=float, default=5.0, help="hold time of each cue (s)")
    p.add_argument("--channels", type=int, default=48)
    p.add_argument("--participant", default=None, help="a name for the session")
    p.set_defaults(func=_cmd_demo)

    p = commands.add_parser("features", help="raw EMG / neural recording -> format-1 session")
    p.add_argument("raw", metavar="RAW.npz")
    p.add_argument("-o", "--output", required=True, metavar="SESSION.npz")
    p.set_defaults(func=_cmd_features)

    p = commands.add_parser("import", help="import a .mat, NinaPro or raw file as a session")
    p.add_argument("format", choices=["mat", "ninapro", "raw"])
    p.add_argument("file", metavar="FILE")
    p.add_argument("-o", "--output", required=True, metavar="SESSION.npz")
    p.set_defaults(func=_cmd_import)

    from .cli_users import add_parser as add_users

    add_users(commands)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        status = args.func(args)
    except (SessionError, CommandError, UsersError, Refused, ValueError,
            OSError) as exc:  # OSError: files
        print(f"handtune: error: {exc}", file=sys.stderr)
        return 2
    return status if isinstance(status, int) else 0


if __name__ == "__main__":
    sys.exit(main())
