"""A study's report on disk: ``sessions.csv``, ``summary.json``, PNG figures in the manner of
the paper's Fig. 4-7 and an ``index.html`` that shows them with the tables.

The page is self-contained: inline CSS, figures by relative ``src``, no script and no external
resource, so a report directory can be zipped, mailed or served from anywhere. matplotlib is
imported (with the Agg backend) only when figures are drawn, so importing this module stays
cheap. Also here: :class:`ProgressBar`, the text progress bar the CLI shows on stderr.
"""

from __future__ import annotations

import csv
import html
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import IO, Any

import numpy as np

from . import study as _study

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
    rows = _study.session_rows(results)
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


# -- figures ----------------------------------------------------------------------------------
def write_figures(
    results: list[dict[str, Any]], summary: dict[str, Any], out_dir: str | os.PathLike[str]
) -> dict[str, Path]:
    """The four PNG figures (box plots: median red, IQR blue, whiskers to the most extreme
    non-outlier values, as in the paper). Returns their paths by file name."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    groups = _study.group_records(results)
    stats_by_group = summary["groups"]
    drawers = {
        "fig4_sources.png": _fig_sources,
        "fig5_neural_channels.png": _fig_neural,
        "fig6_filters.png": _fig_filters,
        "fig7_parameters.png": _fig_parameters,
    }
    written = {}
    for name, draw in drawers.items():
        fig = draw(plt, groups, stats_by_group)
        fig.suptitle(FIGURES[name], fontsize=11)
        fig.savefig(out / name, dpi=100)
        plt.close(fig)
        written[name] = out / name
    return written


def _boxplot(ax: Any, samples: list[list[float]], labels: list[str]) -> None:
    data = [[v for v in s if v is not None and not math.isnan(v)] for s in samples]
    ax.boxplot(
        data,
        whis=1.5,
        widths=0.5,
        medianprops={"color": "red"},
        boxprops={"color": "tab:blue"},
        whiskerprops={"color": "black", "linestyle": "--"},
        capprops={"color": "black"},
        flierprops={"marker": "+", "markeredgecolor": "red", "markersize": 5},
    )
    ax.set_xticks(range(1, len(labels) + 1), labels)
    ax.grid(axis="y", alpha=0.3)


def _stars(p: float | None) -> str:
    if p is None:
        return ""
    return "***" if p < 0.001 else "**" if p < 0.01 else "*" if p < 0.05 else ""


def _brackets(ax: Any, comparison: dict[str, Any], keys: list[str]) -> None:
    """Significance brackets between box pairs: Kruskal-Wallis significant and the pair's
    Dunn-Šidák adjusted rank-sum p below 0.05 / 0.01 / 0.001 (* / ** / ***)."""
    low, high = ax.get_ylim()
    step = 0.11 * (high - low)  # room for a bracket and its stars
    level = high
    for pair in comparison["pairs"]:
        if not pair["significant"] or pair["a"] not in keys or pair["b"] not in keys:
            continue
        x1, x2 = keys.index(pair["a"]) + 1, keys.index(pair["b"]) + 1
        y = level + 0.3 * step
        ax.plot([x1, x1, x2, x2], [y - 0.2 * step, y, y, y - 0.2 * step], color="black", lw=0.8)
        ax.text((x1 + x2) / 2, y, _stars(pair["p_adjusted"]), ha="center", va="bottom")
        level += step
    ax.set_ylim(low, max(high, level + step))


def _grid(plt: Any, n_rows: int, n_cols: int, width: float = 5.0, height: float = 3.4):
    fig, axes = plt.subplots(
        n_rows, n_cols, figsize=(width * n_cols, height * n_rows + 0.6), squeeze=False
    )
    return fig, axes


def _fig_sources(plt: Any, groups: dict[str, list], stats_by_group: dict[str, Any]):
    fig, axes = _grid(plt, len(groups), 2)
    for row, (group, records) in enumerate(groups.items()):
        for col, metric in enumerate(_study.METRICS):
            ax = axes[row, col]
            keys = [k for k in _study.SOURCES if any(r["sources"][k] is not None for r in records)]
            samples = [
                [r["sources"][k][metric] for r in records if r["sources"][k] is not None]
                for k in keys
            ]
            _boxplot(ax, samples, [SOURCE_LABELS[k] for k in keys])
            _brackets(ax, stats_by_group[group]["sources"][metric]["comparison"], keys)
            ax.set_title(f"{group} — {METRIC_LABELS[metric]} (n = {len(records)})", fontsize=9)
            ax.set_ylabel("RMSE")
    fig.tight_layout(rect=(0, 0, 1, 0.95))
    return fig


def _fig_neural(plt: Any, groups: dict[str, list], stats_by_group: dict[str, Any]):
    fig, axes = _grid(plt, 1, 1, width=max(4.0, 1.6 * len(groups) + 2.0), height=3.6)
    ax = axes[0, 0]
    names = list(groups)
    # A group without neural recordings gets a note, not a misleading box at 0.
    samples = [
        [r["n_neural_selected"] for r in groups[g]]
        if stats_by_group[g]["neural_selected"]["has_neural"]
        else []
        for g in names
    ]
    _boxplot(ax, samples, names)
    n_selected = max((r["n_selected"] for rs in groups.values() for r in rs), default=48)
    ax.set_ylabel(f"neural channels among the {n_selected} selected")
    ax.set_ylim(-0.5, n_selected + 0.5)
    # The same axis as a percentage of the selection, as the paper quotes it.
    pct = ax.secondary_yaxis(
        "right", functions=(lambda c: 100 * c / n_selected, lambda p: p * n_selected / 100)
    )
    pct.set_ylabel("% of selected")
    for g in names:
        if not stats_by_group[g]["neural_selected"]["has_neural"]:
            ax.text(
                names.index(g) + 1,
                n_selected * 0.5,
                "no neural\nchannels",
                ha="center",
                fontsize=8,
                color="gray",
            )
    fig.tight_layout(rect=(0, 0, 1, 0.92))
    return fig


def _fig_filters(plt: Any, groups: dict[str, list], stats_by_group: dict[str, Any]):
    fig, axes = _grid(plt, len(groups), 2)
    keys = list(_study.FILTERS)
    for row, (group, records) in enumerate(groups.items()):
        for col, metric in enumerate(_study.METRICS):
            ax = axes[row, col]
            samples = [[r["evaluation"][f][metric] for r in records] for f in keys]
            _boxplot(ax, samples, [FILTER_LABELS[f] for f in keys])
            _brackets(ax, stats_by_group[group]["filters"][metric]["comparison"], keys)
            ax.set_title(f"{group} — {METRIC_LABELS[metric]} (n = {len(records)})", fontsize=9)
            ax.set_ylabel("RMSE")
    fig.tight_layout(rect=(0, 0, 1, 0.95))
    return fig


def _fig_parameters(plt: Any, groups: dict[str, list], stats_by_group: dict[str, Any]):
    fig, axes = _grid(plt, len(groups), 2, width=6.5, height=3.6)
    for row, (group, records) in enumerate(groups.items()):
        for col, name in enumerate(("gains", "thresholds")):
            ax = axes[row, col]
            dof_names = records[0]["dof_names"]
            table = np.stack(
                [_study.optimal_parameters(r, name) for r in records if r["dof_names"] == dof_names]
            )
            labels = [f"{_short(d)}{s}" for d in dof_names for s in ("+", "-")] + ["all"]
            samples = [list(table[:, d, j]) for d in range(len(dof_names)) for j in range(2)]
            samples.append(list(table.ravel()))
            _boxplot(ax, samples, labels)
            ax.tick_params(axis="x", labelrotation=60, labelsize=7)
            reference = _study.PARAMETER_REFERENCE[name]
            ax.axhline(reference, color="gray", lw=0.8, ls=":")
            default = 0.2 if name == "thresholds" else 1.0
            if default != reference:
                ax.axhline(default, color="tab:orange", lw=0.8, ls="--", label="MKF default")
                ax.legend(loc="best", fontsize=7)
            info = stats_by_group[group]["parameters"][name]
            p = info["signed_rank"]["p_value"]
            test = "" if p is None else f", signed rank vs {reference:g}: p = {p:.2g}"
            ax.set_title(f"{group} — optimal {name} (n = {len(records)}){test}", fontsize=9)
    fig.tight_layout(rect=(0, 0, 1, 0.95))
    return fig


def _short(dof: str) -> str:
    return {
        "thumb_flex": "D1 flex",
        "thumb_abd": "D1 abd",
        "index_flex": "D2 flex",
        "middle_flex": "D3 flex",
        "wrist_flex": "wrist flex",
        "wrist_pron": "wrist pron",
    }.get(dof, dof)


# -- index.html -------------------------------------------------------------------------------
_CSS = """
body { font-family: system-ui, sans-serif; margin: 2rem auto; max-width: 1100px; color: #222;
       padding: 0 1rem; }
h1 { font-size: 1.5rem; } h2 { font-size: 1.2rem; margin-top: 2rem; border-bottom: 1px solid #ddd; }
table { border-collapse: collapse; margin: 0.8rem 0; font-size: 0.85rem; }
th, td { border: 1px solid #ccc; padding: 0.25rem 0.5rem; text-align: right; }
th { background: #f3f3f3; } .t { text-align: left; }
figure { margin: 1rem 0; } figure img { max-width: 100%; border: 1px solid #eee; }
figcaption { font-size: 0.85rem; color: #555; }
.better { color: #176117; } .worse { color: #9b1c1c; } .note { color: #666; font-size: 0.85rem; }
details { margin: 1rem 0; } .scroll { overflow-x: auto; }
"""


def _num(value: Any, digits: int = 3) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "—"
    if isinstance(value, float):
        return f"{value:.{digits}g}" if abs(value) < 1e-3 and value != 0 else f"{value:.{digits}f}"
    return html.escape(str(value))


def _pct(value: float | None) -> str:
    if value is None:
        return "—"
    css = "better" if value < 0 else "worse" if value > 0 else ""
    return f'<span class="{css}">{value:+.0f} %</span>'


def _p(value: float | None) -> str:
    return "—" if value is None else f"{value:.2g}"


def _table(header: list[str], rows: list[list[str]], text: int = 1) -> str:
    """An HTML table; the first ``text`` columns are labels (left-aligned), the rest numbers."""

    def cell(tag: str, i: int, value: str) -> str:
        return f"<{tag} class='t'>{value}</{tag}>" if i < text else f"<{tag}>{value}</{tag}>"

    head = "".join(cell("th", i, h) for i, h in enumerate(header))
    body = "".join(
        "<tr>" + "".join(cell("td", i, c) for i, c in enumerate(row)) + "</tr>" for row in rows
    )
    return f'<div class="scroll"><table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table></div>'


def _median_iqr(d: dict[str, Any]) -> str:
    if d["median"] is None:
        return "—"
    return f"{d['median']:.3f} ({d['q1']:.3f}–{d['q3']:.3f})"


def render_index(results: list[dict[str, Any]], summary: dict[str, Any]) -> str:
    """The report page: cohort table, statistics per figure, the figures, per-session rows."""
    esc = html.escape
    parts = [
        "<!doctype html><html lang='en'><head><meta charset='utf-8'>",
        "<meta name='viewport' content='width=device-width, initial-scale=1'>",
        f"<title>handtune study — {summary['n_evaluated']} sessions</title>",
        f"<style>{_CSS}</style></head><body>",
        f"<h1>handtune study — {summary['n_evaluated']} of {summary['n_sessions']} sessions</h1>",
    ]
    settings = ", ".join(f"{esc(str(k))} = {esc(str(v))}" for k, v in summary["settings"].items())
    parts.append(
        f"<p class='note'>{settings}. RMSE on the test trials; median (quartiles). "
        f"Tests: Kruskal–Wallis, then Wilcoxon rank sum with the Dunn–Šidák correction; "
        f"Wilcoxon signed rank for parameters; {esc(summary['outlier_rule'])}; "
        f"α = {summary['alpha']}.</p>"
    )
    parts.append("<h2>KF → MKF → OKF (Fig. 6)</h2>")
    rows = []
    blocks = [*summary["groups"].items(), ("whole cohort", summary["cohort"])]
    for group, g in blocks:
        filters = g["filters"]
        for metric in _study.METRICS:
            describe = filters[metric]["describe"]
            changes = g["changes_pct"]
            rows.append(
                [
                    esc(group),
                    str(g["n_sessions"]),
                    METRIC_LABELS[metric],
                    *(_median_iqr(describe[f]) for f in _study.FILTERS),
                    _pct(changes["kf_to_mkf"][metric]),
                    _pct(changes["kf_to_okf"][metric]),
                ]
            )
    parts.append(
        _table(["group", "n", "RMSE", "KF", "MKF", "OKF", "KF → MKF", "KF → OKF"], rows, text=3)
    )
    parts.append(_stats_table(summary, "filters", _study.FILTERS, FILTER_LABELS))
    parts.append(_figure("fig6_filters.png"))

    parts.append("<h2>Signal sources (Fig. 4)</h2>")
    rows = []
    for group, g in summary["groups"].items():
        for metric in _study.METRICS:
            d = g["sources"][metric]["describe"]
            rows.append(
                [
                    esc(group),
                    METRIC_LABELS[metric],
                    *(_median_iqr(d[k]) if k in d else "absent" for k in _study.SOURCES),
                ]
            )
    parts.append(_table(["group", "RMSE (MKF)", "neural", "EMG", "combined"], rows, text=2))
    parts.append(_stats_table(summary, "sources", _study.SOURCES, SOURCE_LABELS))
    parts.append(_figure("fig4_sources.png"))

    parts.append("<h2>Neural channels among the selected (Fig. 5)</h2>")
    rows = []
    for group, g in summary["groups"].items():
        ns = g["neural_selected"]
        c, f = ns["count"], ns["fraction"]
        rows.append(
            [
                esc(group),
                _num(c["median"], 1),
                _num(c["max"], 0),
                "—" if f["median"] is None else f"{100 * f['median']:.0f} %",
                "—" if f["max"] is None else f"{100 * f['max']:.0f} %",
                "yes" if ns["has_neural"] else "no",
            ]
        )
    parts.append(_table(["group", "median", "max", "median %", "max %", "neural recorded"], rows))
    parts.append(_figure("fig5_neural_channels.png"))

    parts.append("<h2>Optimal thresholds and gains (Fig. 7)</h2>")
    rows = []
    for group, g in summary["groups"].items():
        for name in ("thresholds", "gains"):
            info = g["parameters"][name]
            d = info["describe"]
            rows.append(
                [
                    esc(group),
                    name,
                    _num(d["median"]),
                    _num(d["iqr"]),
                    str(d["n"]),
                    f"&gt; {info['reference']:g}",
                    _p(info["signed_rank"]["p_value"]),
                ]
            )
    parts.append(
        _table(
            [
                "group",
                "parameter",
                "median",
                "IQR",
                "n (DOF × direction × session)",
                "H₁",
                "p (signed rank)",
            ],
            rows,
            text=2,
        )
    )
    parts.append(_figure("fig7_parameters.png"))

    if summary["failed"]:
        parts.append("<h2>Sessions that could not be evaluated</h2>")
        parts.append(
            _table(
                ["session", "error"],
                [[esc(f["session"]), esc(f["error"])] for f in summary["failed"]],
                text=2,
            )
        )
    parts.append(
        "<h2>Sessions</h2><details><summary>per-session figures "
        "(<a href='sessions.csv'>sessions.csv</a>, "
        "<a href='summary.json'>summary.json</a>)</summary>"
    )
    keys = [
        "session",
        "group",
        "lag_samples",
        "n_neural_selected",
        *(f"{f}_{m}" for f in _study.FILTERS for m in _study.METRICS),
        "total_s",
    ]
    session_rows = [[_num(row.get(k)) for k in keys] for row in _study.session_rows(results)]
    parts.append(_table(keys, session_rows, text=2))
    parts.append("</details></body></html>\n")
    return "\n".join(parts)


def _stats_table(
    summary: dict[str, Any], section: str, keys: tuple[str, ...], labels: dict[str, str]
) -> str:
    rows = []
    for group, g in summary["groups"].items():
        for metric in _study.METRICS:
            block = g[section][metric]
            kw = block["comparison"]["kruskal"]
            pairs = {frozenset((p["a"], p["b"])): p for p in block["comparison"]["pairs"]}
            cells = []
            for i, a in enumerate(keys):
                for b in keys[i + 1 :]:
                    pair = pairs.get(frozenset((a, b)))
                    cells.append(
                        "—"
                        if pair is None
                        else _p(pair["p_adjusted"]) + (" ✱" if pair["significant"] else "")
                    )
            extra = [_p(block["friedman"]["p_value"])] if "friedman" in block else []
            rows.append(
                [html.escape(group), METRIC_LABELS[metric], _p(kw["p_value"]), *cells, *extra]
            )
    pair_names = [f"{labels[a]} vs {labels[b]}" for i, a in enumerate(keys) for b in keys[i + 1 :]]
    extra_head = ["Friedman p"] if section == "filters" else []
    return (
        _table(
            [
                "group",
                "RMSE",
                "Kruskal–Wallis p",
                *(f"{n} (p adj.)" for n in pair_names),
                *extra_head,
            ],
            rows,
            text=2,
        )
        + "<p class='note'>✱ significant: Kruskal–Wallis p &lt; α "
        "and the pair's Dunn–Šidák adjusted p &lt; α.</p>"
    )


def _figure(name: str) -> str:
    caption = html.escape(FIGURES[name])
    return f"<figure><img src='{name}' alt='{caption}'><figcaption>{caption}</figcaption></figure>"
