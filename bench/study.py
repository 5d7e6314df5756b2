"""Study benchmark: the wall time of ``handtune study`` on 88 standard sessions (66 amputee-emg
+ 22 amputee-neural, as the paper's S6 and S7 datasets; 13 movements x 4 trials, 5 s holds),
target <= 5 minutes on 2 cores; the cohort's median KF -> OKF changes; and, when
/usr/bin/chromium exists, a check that the report's index.html shows every figure.

Run: .venv/bin/python bench/study.py [--cohort SPEC] [--sessions DIR] [--workers N]
     [--executor process|thread|dask:ADDRESS] [--keep REPORT_DIR]

The cohort is simulated first (in parallel; not counted) into a temporary directory, or
into --sessions DIR to be reused (6.4 GB for the standard cohort). The study's time covers everything ``handtune study`` does: load,
evaluate (train, optimise) and the Fig. 4 source decoders for every session, the summary
statistics and the report.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from handtune.evaluate.study import run_study
from handtune.evaluate.study_report import FIGURES, ProgressBar, write_report
from handtune.evaluate.summary import summarize_study
from handtune.simulate import parse_cohort, simulate_session

# The chromium helper is test-only and lives in tests/chromium.py: put tests/ on the path.
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from chromium import CHROMIUM, launch_chromium

STANDARD_COHORT = "amputee-emg:66,amputee-neural:22"
TARGET_S = 300.0


def _simulate_one(preset: str, seed: int, path: str) -> str:
    simulate_session(preset, seed).save(path)  # the standard session: 4 trials, 5 s holds
    return path


def simulate(spec: str, out: Path, workers: int) -> list[Path]:
    """The cohort simulate_cohort writes (same names and seeds), made in parallel."""
    jobs = [
        (name, i, str(out / f"{name}-{i:03d}.npz"))
        for name, count in parse_cohort(spec).items()
        for i in range(count)
    ]
    with cf.ProcessPoolExecutor(workers) as pool:
        return [Path(p) for p in pool.map(_simulate_one, *zip(*jobs))]


def check_in_browser(index: Path) -> str:
    if not CHROMIUM.exists():
        return f"skipped ({CHROMIUM} not installed)"
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = launch_chromium(p)
        try:
            page = browser.new_page()
            page.goto(index.as_uri())
            page.wait_for_load_state("load")
            images = page.evaluate(
                "Array.from(document.images).map(i => [i.getAttribute('src'), i.naturalWidth])"
            )
        finally:
            browser.close()
    loaded = sorted(src for src, width in images if width > 0)
    ok = loaded == sorted(FIGURES)
    return f"{len(loaded)}/{len(FIGURES)} figures load (naturalWidth > 0): {'OK' if ok else 'FAIL'}"


def _pct(value: float | None) -> str:
    return "n/a" if value is None else f"{value:+.1f} %"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cohort", default=STANDARD_COHORT)
    parser.add_argument(
        "--sessions",
        type=Path,
        help="study the sessions in this directory; if it has none, simulate the cohort into it",
    )
    parser.add_argument("--keep", type=Path, help="write the report here (default: temporary)")
    parser.add_argument("--workers", type=int, default=os.cpu_count())
    parser.add_argument("--executor", default="process")
    args = parser.parse_args()

    with tempfile.TemporaryDirectory(prefix="handtune-study-") as scratch:
        scratch = Path(scratch)
        paths = sorted(args.sessions.glob("*.npz")) if args.sessions else []
        if paths:
            print(f"cohort: {len(paths)} sessions from {args.sessions}")
        else:
            started = time.perf_counter()
            sessions = args.sessions or scratch / "sessions"
            sessions.mkdir(parents=True, exist_ok=True)
            paths = simulate(args.cohort, sessions, args.workers)
            print(
                f"cohort: {len(paths)} sessions ({args.cohort}) simulated in "
                f"{time.perf_counter() - started:.0f} s (not counted)"
            )
        report = args.keep or scratch / "report"

        started = time.perf_counter()
        results = run_study(
            paths, executor=args.executor, workers=args.workers, progress=ProgressBar()
        )
        evaluated = time.perf_counter()
        summary = summarize_study(
            results, settings={"executor": args.executor, "workers": args.workers}
        )
        summarized = time.perf_counter()
        written = write_report(results, summary, report)
        finished = time.perf_counter()

        wall = finished - started
        verdict = "PASS" if wall <= TARGET_S else "FAIL"
        print(
            f"study: {summary['n_evaluated']}/{len(paths)} sessions on {args.executor} x "
            f"{args.workers} in {wall:.1f} s (evaluate {evaluated - started:.1f} s, "
            f"statistics {summarized - evaluated:.1f} s, report {finished - summarized:.1f} s); "
            f"target <= {TARGET_S:.0f} s: {verdict}"
        )
        timing = {
            key: np.median([r["timing_s"][key] for r in results if r["error"] is None])
            for key in ("load", "evaluate", "sources", "total", "cpu")
        }
        cpu = sum(r["timing_s"]["cpu"] for r in results if r["error"] is None)
        print(
            "per session (median): "
            + ", ".join(f"{key} {value:.2f} s" for key, value in timing.items())
        )
        # On a shared machine the wall time includes other people's work; the CPU time the
        # sessions took, spread over the workers, is what an idle machine would need.
        idle = cpu / args.workers + (finished - evaluated)
        print(
            f"CPU time of the sessions: {cpu:.1f} s -> on {args.workers} idle cores about "
            f"{idle:.0f} s with statistics and report "
            f"({'PASS' if idle <= TARGET_S else 'FAIL'} against {TARGET_S:.0f} s)"
        )
        blocks = [("whole cohort", summary["cohort"]), *summary["groups"].items()]
        for group, block in blocks:
            okf = block["changes_pct"]["kf_to_okf"]
            mkf = block["changes_pct"]["kf_to_mkf"]
            print(
                f"median KF -> OKF, {group} (n = {block['n_sessions']}): "
                f"intended {_pct(okf['intended_rmse'])}, unintended {_pct(okf['unintended_rmse'])}"
                f"   [KF -> MKF: intended {_pct(mkf['intended_rmse'])}, "
                f"unintended {_pct(mkf['unintended_rmse'])}]"
            )
        print(f"browser: {check_in_browser(written['index.html'])}")
        if args.keep:
            print(f"report: {written['index.html']}")


if __name__ == "__main__":
    main()
