"""The study report's figures, in the manner of the paper's Fig. 4-7 (George et al.): box
plots with the median in red, the IQR in blue and whiskers to the most extreme non-outlier
values. matplotlib is imported (Agg backend) only when a figure is drawn."""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from .. import study as _study
from .. import summary as _summary
from . import FIGURES, FILTER_LABELS, METRIC_LABELS, SOURCE_LABELS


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
    groups = _summary.group_records(results)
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
                [_summary.optimal_parameters(r, name) for r in records if r["dof_names"] == dof_names]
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


