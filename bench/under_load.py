"""Any benchmark idle and with busy cores, side by side (issue 18 §4: every bench figure also
with both cores busy).

Runs ``bench/NAME.py`` twice — on the idle machine, then while ``--busy`` processes spin
(bench/load.py's ``busy_cores``) — and prints its output once, each number as
``idle→busy``, where the two runs printed lines of the same shape; other lines are printed
from both runs, marked ``idle |`` and ``busy |``.

Run: .venv/bin/python bench/under_load.py [--busy N] bench/decoder.py [its arguments]
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from load import busy_cores

NUMBER = re.compile(r"-?\d+(?:\.\d+)?(?:e[-+]?\d+)?")


def side_by_side(idle: str, busy: str) -> str:
    """One line per printed line: numbers as ``idle→busy`` where the lines have one shape."""
    out = []
    idle_lines, busy_lines = idle.splitlines(), busy.splitlines()
    if len(idle_lines) != len(busy_lines):
        return "\n".join([f"idle | {line}" for line in idle_lines]
                         + [f"busy | {line}" for line in busy_lines])
    for a, b in zip(idle_lines, busy_lines):
        if NUMBER.sub("#", a) != NUMBER.sub("#", b):
            out += [f"idle | {a}", f"busy | {b}"]
            continue
        pairs = [x if x == y else f"{x}→{y}"
                 for x, y in zip(NUMBER.findall(a), NUMBER.findall(b))]
        pieces = NUMBER.split(a)  # text between the numbers
        out.append("".join(p + n for p, n in zip(pieces, [*pairs, ""])))
    return "\n".join(out)


def run(script: list[str]) -> str:
    done = subprocess.run([sys.executable, *script], capture_output=True, text=True,
                          check=False)
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(script)} failed ({done.returncode}):\n{done.stderr[-3000:]}")
    return done.stdout


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--busy", type=int, default=os.cpu_count() or 1,
                        help="cores kept busy in the second run (default: every core)")
    parser.add_argument("script", nargs=argparse.REMAINDER, help="bench/NAME.py [arguments]")
    args = parser.parse_args()
    if not args.script:
        parser.error("give the benchmark to run, e.g. bench/decoder.py")
    idle = run(args.script)
    with busy_cores(args.busy):
        busy = run(args.script)
    print(f"== {' '.join(args.script)}: idle→{args.busy} busy core(s)")
    print(side_by_side(idle, busy))


if __name__ == "__main__":
    main()
