"""``handtune simulate``, ``features`` and ``import`` write a session file; ``handtune train``
trains a decoder file on one."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

from ..movements import TRAINING  # the training session's phases (imports nothing)
from ..session import load_session
from .common import CommandError


def _cmd_simulate(args: argparse.Namespace) -> None:
    from ..simulate import simulate_session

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


def _simulate_raw(args: argparse.Namespace) -> None:
    from ..simulate import save_raw, simulate_raw

    started = time.perf_counter()
    arrays = simulate_raw(args.preset, seed=args.seed, trials=args.trials, hold_s=args.hold)
    save_raw(args.out, arrays)
    print(
        f"wrote {args.out}: raw recording of {float(arrays['duration_s']):.0f} s "
        f"in {time.perf_counter() - started:.1f} s"
    )


def _simulate_cohort(args: argparse.Namespace) -> None:
    from ..simulate import simulate_cohort

    started = time.perf_counter()
    out = Path(args.out)
    if out.suffix == ".npz" or (out.exists() and not out.is_dir()):
        raise CommandError(f"{out}: with --cohort the output is a directory")
    out.mkdir(parents=True, exist_ok=True)
    paths = simulate_cohort(args.cohort, out, seed=args.seed, trials=args.trials, hold_s=args.hold)
    print(f"wrote {len(paths)} sessions to {out} in {time.perf_counter() - started:.1f} s")


def _cmd_features(args: argparse.Namespace) -> None:
    from ..evaluate.study_report import ProgressBar
    from ..features import raw_to_session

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
    from ..importers import import_file

    session = import_file(args.format, args.file)
    session.save(args.output)
    print(
        f"wrote {args.output}: {session.n_samples} samples, {session.n_channels} channels, "
        f"{session.n_trials} trials, DOFs {', '.join(session.dof_names)}"
    )


def _cmd_train(args: argparse.Namespace) -> None:
    from ..decoder import Decoder
    from ..evaluate import fit_on_split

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


def add_simulate_parser(commands: Any) -> None:
    """Register ``handtune simulate``."""
    p = commands.add_parser("simulate", help="simulate a training session (or a cohort)")
    p.add_argument("out", metavar="OUT.npz|DIR", help="session file, or directory with --cohort")
    p.add_argument(
        "--cohort",
        metavar="SPEC",
        help="write a cohort into the directory OUT, e.g. amputee-emg:66,amputee-neural:22",
    )
    p.add_argument("--preset", default="amputee-emg")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--trials", type=int, default=TRAINING.trials, help="trials per movement")
    p.add_argument("--hold", type=float, default=TRAINING.hold_s, help="hold time in seconds")
    p.add_argument(
        "--raw",
        action="store_true",
        help="write a raw recording (1 kHz EMG, spike times) for `handtune features`",
    )
    p.set_defaults(func=_cmd_simulate)


def add_train_parser(commands: Any) -> None:
    """Register ``handtune train``."""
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


def add_features_parser(commands: Any) -> None:
    """Register ``handtune features``."""
    p = commands.add_parser("features", help="raw EMG / neural recording -> format-1 session")
    p.add_argument("raw", metavar="RAW.npz")
    p.add_argument("-o", "--output", required=True, metavar="SESSION.npz")
    p.set_defaults(func=_cmd_features)


def add_import_parser(commands: Any) -> None:
    """Register ``handtune import``."""
    p = commands.add_parser("import", help="import a .mat, NinaPro or raw file as a session")
    p.add_argument("format", choices=["mat", "ninapro", "raw"])
    p.add_argument("file", metavar="FILE")
    p.add_argument("-o", "--output", required=True, metavar="SESSION.npz")
    p.set_defaults(func=_cmd_import)
