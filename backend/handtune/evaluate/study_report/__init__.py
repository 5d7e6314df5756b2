"""A study's report on disk: ``sessions.csv``, ``summary.json``, PNG figures in the manner of
the paper's Fig. 4-7 and an ``index.html`` that shows them with the tables
(:mod:`.figures` draws the figures, :mod:`.page` renders the page).

The page is self-contained: inline CSS, figures by relative ``src``, no script and no external
resource, so a report directory can be zipped, mailed or served from anywhere. matplotlib is
imported (with the Agg backend) only when figures are drawn, so importing this module stays
cheap. Also here: :class:`ProgressBar`, the text progress bar the CLI shows on stderr.
"""

from __future__ import annotations

import csv
import json
import os
import sys
import time
from pathlib import Path
from typing import IO, Any

from .. import summary as _summary

FIGURES = {
    "fig4_sources.png": "Fig. 4 — MKF error by signal source: neural only, EMG only, combined",
    "fig5_neural_channels.png": "Fig. 5 — neural channels among the selected channels",
    "fig6_filters.png": "Fig. 6 — KF, MKF (t = 0.2, g = 1) and OKF (optimised)",
    "fig7_parameters.png": "Fig. 7 — distributions of the optimal gains and thresholds",
}
FILTER_LABELS = {"kf": "KF", "mkf": "MKF", "okf": "OKF"}
SOURCE_LABELS = {"neural": "Neural", "emg": "EMG", "combined": "Combined"}
METRIC_LABELS = {"intended_rmse": "Intended movement", "unintended_rmse": "Unintended movement"}


# -- progress ---------------------------------------------------------------------------------
class ProgressBar:
    """``[#######.......]  12/88  sessions  0:41 elapsed, ~2:03 left  amputee-emg-011.npz``,
    redrawn in place on a terminal, one line per 10 % otherwise (logs stay readable).

    Use as the ``progress`` callback of :func:`handtune.evaluate.study.run_study`.
    """

    def __init__(self, stream: IO[str] | None = None, width: int = 30, label: str = "sessions"):
        self.stream = stream
        self.width = width
        self.label = label
        self._started: float | None = None
        self._last_decile = -1

    def __call__(self, done: int, total: int, name: str = "") -> None:
        stream = self.stream if self.stream is not None else sys.stderr
        now = time.perf_counter()
        if self._started is None:
            self._started = now
        elapsed = now - self._started
        fraction = done / total if total else 1.0
        filled = round(self.width * fraction)
        bar = "#" * filled + "." * (self.width - filled)
        eta = f", ~{_clock(elapsed / done * (total - done))} left" if 0 < done < total else ""
        line = f"[{bar}] {done:>{len(str(total))}}/{total} {self.label}  {_clock(elapsed)} elapsed{eta}"
        if name:
            line += f"  {name}"
        if stream.isatty():
            stream.write("\r\x1b[2K" + line + ("\n" if done >= total else ""))
        else:
            decile = int(fraction * 10)
            if decile == self._last_decile and done < total:
                return
            self._last_decile = decile
            stream.write(line + "\n")
        stream.flush()


def _clock(seconds: float) -> str:
    seconds = round(seconds)
    return f"{seconds // 60}:{seconds % 60:02d}"


# -- files ------------------------------------------------------------------------------------
def write_report(
    results: list[dict[str, Any]], summary: dict[str, Any], out_dir: str | os.PathLike[str]
) -> dict[str, Path]:
    """Write sessions.csv, summary.json, the four figures and index.html into ``out_dir``
    (created if needed). Returns the written paths by file name."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = {"sessions.csv": write_sessions_csv(results, out / "sessions.csv")}
    written["summary.json"] = out / "summary.json"
    _write_text(written["summary.json"], json.dumps(summary, indent=2, allow_nan=False) + "\n")
    written.update(write_figures(results, summary, out))
    written["index.html"] = out / "index.html"
    _write_text(written["index.html"], render_index(results, summary))
    return written


def _write_text(path: Path, text: str) -> None:
    # Written to a temporary name and renamed: a reader never sees half a file.
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


def write_sessions_csv(results: list[dict[str, Any]], path: str | os.PathLike[str]) -> Path:
    """One row per session (:func:`handtune.evaluate.study.session_rows`); empty cells where a
    figure does not exist."""
    rows = _summary.session_rows(results)
    columns: list[str] = []
    for row in rows:
        columns.extend(k for k in row if k not in columns)
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    with tmp.open("w", newline="", encoding="utf-8") as handle:
        writer = csv.DictWriter(handle, fieldnames=columns, restval="")
        writer.writeheader()
        for row in rows:
            writer.writerow({k: _csv_value(v) for k, v in row.items()})
    os.replace(tmp, path)
    return path


def _csv_value(value: Any) -> Any:
    if value is None:
        return ""
    if isinstance(value, float):
        return f"{value:.6g}"
    return value




from .figures import write_figures
from .page import render_index

__all__ = ["FIGURES", "FILTER_LABELS", "METRIC_LABELS", "SOURCE_LABELS", "ProgressBar",
           "render_index", "write_figures", "write_report", "write_sessions_csv"]
