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

    session = load_session(args.session)
    started = time.perf_counter()
    decoder = Decoder(channels=args.channels).fit(session)
    elapsed = time.perf_counter() - started
    Path(args.output).write_text(decoder.to_json())
    kinds = [session.channel_kinds[c] for c in decoder.channels_]
    print(f"lag: {decoder.lag_} samples ({decoder.lag_ / session.rate_hz * 1000:.0f} ms)")
    print(
        f"channels: {len(kinds)} chosen — {kinds.count('neural')} neural, {kinds.count('emg')} emg"
    )
    timings = ", ".join(f"{k} {v * 1000:.0f} ms" for k, v in decoder.timings_.items())
    print(f"timings: {timings}; total {elapsed * 1000:.0f} ms")
    print(f"wrote {args.output}")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="handtune", description=__doc__.splitlines()[0])
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = commands.add_parser("simulate", help="simulate a training session")
    p.add_argument("out", metavar="OUT.npz")
    p.add_argument("--preset", default="amputee-emg")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--trials", type=int, default=4, help="trials per movement")
    p.add_argument("--hold", type=float, default=5.0, help="hold time in seconds")
    p.set_defaults(func=_cmd_simulate)

    p = commands.add_parser("train", help="train a decoder on a session")
    p.add_argument("session", metavar="SESSION.npz")
    p.add_argument("-o", "--output", required=True, metavar="DECODER.json")
    p.add_argument("--channels", type=int, default=48)
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=_cmd_train)

    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        args.func(args)
    except (SessionError, CommandError, ValueError, FileNotFoundError) as exc:
        print(f"handtune: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
