"""The study report's ``index.html``: self-contained (inline CSS, figures by relative
``src``, no script, no external resource) so a report directory can be zipped, mailed or
served from anywhere."""

from __future__ import annotations

import html
import math
from typing import Any

from .. import study as _study
from .. import summary as _summary
from . import FIGURES, FILTER_LABELS, METRIC_LABELS, SOURCE_LABELS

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
    session_rows = [[_num(row.get(k)) for k in keys] for row in _summary.session_rows(results)]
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
