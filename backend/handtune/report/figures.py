"""The report's figures (matplotlib, Agg, PNG bytes): the test trials' errors of the plain KF,
the default MKF and the parameters in use; the output against the cue for one test trial; the
thresholds and gains in use; the errors and hold times of each task condition."""

from __future__ import annotations

import io
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from ..evaluate.taskstats import condition_name, samples
from .data import FILTERS, dof_title

COLOURS = {"kf": "#9ca3af", "mkf": "#2563eb", "current": "#dc2626", "cue": "#111827"}
DPI = 150


def _figure(width: float, height: float):
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=DPI)
    fig.set_layout_engine("constrained")
    return fig


def _png(fig) -> bytes:
    out = io.BytesIO()
    fig.savefig(out, format="png", dpi=DPI)
    return out.getvalue()


def _split(evaluation: Mapping[str, Any], key: str) -> tuple[list[float], list[float]]:
    rmse = (evaluation.get(key) or {}).get("trial_rmse") or []
    intended = evaluation.get("intended") or []
    a: list[float] = []
    b: list[float] = []
    for i, row in enumerate(rmse):
        for d, v in enumerate(row):
            if v is None:
                continue
            (a if intended[i][d] else b).append(float(v))
    return a, b


def error_boxes(evaluation: Mapping[str, Any]) -> bytes:
    """Box plots of the per (trial, DOF) RMSE, intended and cross-talk, per filter."""
    fig = _figure(7.0, 2.8)
    axes = fig.subplots(1, 2, sharey=True)
    for ax, side, title in ((axes[0], 0, "intended movement"), (axes[1], 1, "cross-talk")):
        data, labels, colours = [], [], []
        for key, name in FILTERS:
            if evaluation.get(key):
                data.append(_split(evaluation, key)[side] or [np.nan])
                labels.append(name.replace("parameters in use", "in use"))
                colours.append(COLOURS[key])
        box = ax.boxplot(data, patch_artist=True, widths=0.6, flierprops={"markersize": 3})
        ax.set_xticks(range(1, len(labels) + 1), labels)
        for patch, colour in zip(box["boxes"], colours):
            patch.set_facecolor(colour)
            patch.set_alpha(0.55)
        ax.set_title(f"{title} (lower is better)", fontsize=9)
        ax.tick_params(labelsize=8)
        ax.grid(axis="y", color="#e5e7eb")
    axes[0].set_ylabel("RMSE per trial and DOF", fontsize=8)
    return _png(fig)


def trial_traces(evaluation: Mapping[str, Any], trial: int = 0) -> bytes | None:
    """Per DOF, the cue and the three outputs around one test trial's window."""
    traces = evaluation.get("traces")
    if not traces or not traces.get("trial_windows_s"):
        return None
    windows = traces["trial_windows_s"]
    trial = min(max(trial, 0), len(windows) - 1)
    a, b = windows[trial]
    pad = max(0.5, 0.25 * (b - a))
    t = np.asarray(traces["t_s"])
    keep = (t >= a - pad) & (t <= b + pad)
    names = evaluation.get("dof_names") or []
    fig = _figure(7.0, 0.75 + 0.72 * len(names))
    axes = np.atleast_1d(fig.subplots(len(names), 1, sharex=True))
    for d, (ax, name) in enumerate(zip(axes, names)):
        ax.axvspan(a, b, color="#fde68a", alpha=0.35, lw=0)
        ax.plot(t[keep], np.asarray(traces["cue"][d])[keep], color=COLOURS["cue"], lw=1.4,
                ls=":", label="cue")
        for key, label in FILTERS:
            if traces.get(key):
                ax.plot(t[keep], np.asarray(traces[key][d])[keep], color=COLOURS[key],
                        lw=1.6 if key == "current" else 1.0, label=label)
        ax.set_ylim(-1.05, 1.05)
        ax.set_yticks([-1, 0, 1])
        ax.grid(color="#e5e7eb")
        ax.tick_params(labelsize=7)
        ax.set_ylabel(dof_title(name)[0].replace(" ", "\n", 1), fontsize=7, rotation=0,
                      ha="right", va="center")
    axes[0].legend(fontsize=7, ncols=4, loc="lower left", bbox_to_anchor=(0, 1.02), frameon=False)
    axes[-1].set_xlabel("time (s)", fontsize=8)
    movements = evaluation.get("movements") or []
    trials = evaluation.get("trials") or []
    label = movements[trial] if trial < len(movements) else ""
    fig.suptitle(f"Test trial {trials[trial] if trial < len(trials) else trial}: {label}",
                 fontsize=9)
    return _png(fig)


def parameter_bars(params: Mapping[str, Any]) -> bytes:
    """Thresholds and gains in use, per DOF and direction (disabled DOFs hatched)."""
    return _png(parameter_figure(params))


def parameter_figure(params: Mapping[str, Any]) -> Any:
    """The figure of :func:`parameter_bars`; its legend sits below both panels, clear of
    every bar (inside the gains panel it covered the last DOF's, wrist pronation's)."""
    dofs = params.get("dofs") or []
    names = [dof_title(d["name"])[0] for d in dofs]
    y = np.arange(len(dofs))
    fig = _figure(7.0, 0.85 + 0.38 * len(dofs))
    axes = fig.subplots(1, 2, sharey=True)
    for ax, field in ((axes[0], "threshold"), (axes[1], "gain")):
        pos = [d[field]["pos"] for d in dofs]
        neg = [d[field]["neg"] for d in dofs]
        hatch = ["//" if not d.get("enabled", True) else "" for d in dofs]
        bars_p = ax.barh(y - 0.18, pos, 0.34, color="#2563eb", label="+ direction")
        bars_n = ax.barh(y + 0.18, neg, 0.34, color="#f59e0b", label="− direction")
        for bar, h in zip([*bars_p, *bars_n], hatch * 2):
            bar.set_hatch(h)
        if field == "gain":
            ax.axvline(1.0, color="#6b7280", lw=0.8, ls="--")
        else:
            ax.axvline(0.2, color="#6b7280", lw=0.8, ls="--")
        ax.set_title(f"{field}s (dashed: the default)", fontsize=9)
        ax.tick_params(labelsize=8)
        ax.grid(axis="x", color="#e5e7eb")
    axes[0].set_yticks(y, names)
    axes[0].invert_yaxis()
    handles, labels = axes[1].get_legend_handles_labels()
    fig.legend(handles, labels, fontsize=7, loc="outside lower center", ncols=2, frameon=False)
    return fig


def task_boxes(result: Mapping[str, Any]) -> bytes | None:
    """Per task condition: intended error, cross-talk and hold time over its trials."""
    metrics = (("intended_rmse", "intended movement\n(error, lower is better)"),
               ("unintended_rmse", "cross-talk\n(error, lower is better)"),
               ("hold_s", "hold time\n(s, longer is better)"))
    groups = [samples(result, key) for key, _ in metrics]
    if not groups or not any(any(v) for v in groups[0].values()):
        return None
    fig = _figure(7.0, 2.6)
    axes = fig.subplots(1, 3)
    palette: Sequence[str] = ("#9ca3af", "#dc2626", "#2563eb", "#16a34a", "#7c3aed", "#f59e0b")
    for ax, (key, title), group in zip(axes, metrics, groups):
        names = list(group)
        box = ax.boxplot([group[n] or [np.nan] for n in names], patch_artist=True, widths=0.6,
                         flierprops={"markersize": 3})
        ax.set_xticks(range(1, len(names) + 1),
                      [condition_name(n).replace(" parameters", "") for n in names],
                      fontsize=7)
        for patch, colour in zip(box["boxes"], palette):
            patch.set_facecolor(colour)
            patch.set_alpha(0.55)
        ax.set_title(title, fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(axis="y", color="#e5e7eb")
    return _png(fig)
