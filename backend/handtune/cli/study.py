"""``handtune study``: evaluate every session of a directory and write the report."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

from .common import CommandError


def _cmd_study(args: argparse.Namespace) -> None:
    from ..evaluate.study import StudyError, run_study
    from ..evaluate.study_report import ProgressBar, write_report
    from ..evaluate.summary import summarize_study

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


def add_study_parser(commands: Any) -> None:
    """Register ``handtune study``."""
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
