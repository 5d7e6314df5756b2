"""A study's summary: the paper's analyses over the per-session records of
:func:`handtune.evaluate.study.run_study` — filters (Fig. 6), signal sources (Fig. 4),
selected neural channels (Fig. 5) and optimal parameters (Fig. 7), with their statistics
(George et al., sec. 2.9, 3.1-3.4). Plain JSON-able dicts in and out."""

from __future__ import annotations

from typing import Any

import numpy as np

from . import stats
from .study import DIRECTIONS, FILTERS, METRICS, PARAMETER_REFERENCE, SOURCES, StudyError


def _filter_column(records: list[dict[str, Any]], name: str, metric: str) -> list[Any]:
    """One filter's metric over the records, e.g. every session's OKF unintended RMSE."""
    return [r["evaluation"][name][metric] for r in records]


def optimal_parameters(record: dict[str, Any], name: str) -> np.ndarray:
    """(D, 2) optimal ``"thresholds"`` or ``"gains"`` of a record, NaN where the direction is
    disabled (gain 0: no training trial cued it), since those were never optimised."""
    okf = record["evaluation"]["okf"]
    values = np.array(okf[name], dtype=np.float64)
    disabled = np.array(okf["gains"], dtype=np.float64) == 0.0
    values[disabled] = np.nan
    return values


def _filters(records: list[dict[str, Any]], alpha: float) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for metric in METRICS:
        samples = {f: _filter_column(records, f, metric) for f in FILTERS}
        out[metric] = {
            "describe": {f: stats.describe(v) for f, v in samples.items()},
            "comparison": stats.compare(samples, alpha=alpha).to_dict(),
            "friedman": stats.friedman(samples).to_dict(),
        }
    return out


def _changes(records: list[dict[str, Any]]) -> dict[str, Any]:
    """Change of the median RMSE from KF to MKF and to OKF, in percent (negative = lower)."""
    out: dict[str, Any] = {}
    for target in ("mkf", "okf"):
        out[f"kf_to_{target}"] = {
            metric: stats.median_change(
                _filter_column(records, "kf", metric),
                _filter_column(records, target, metric),
            )
            for metric in METRICS
        }
    return out


def _sources(records: list[dict[str, Any]], alpha: float) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for metric in METRICS:
        samples = {
            kind: [r["sources"][kind][metric] for r in records if r["sources"][kind] is not None]
            for kind in SOURCES
        }
        samples = {kind: v for kind, v in samples.items() if v}
        out[metric] = {
            "describe": {kind: stats.describe(v) for kind, v in samples.items()},
            "comparison": stats.compare(samples, alpha=alpha).to_dict(),
        }
    return out


def _neural_selected(records: list[dict[str, Any]]) -> dict[str, Any]:
    counts = [r["n_neural_selected"] for r in records]
    selected = [r["n_selected"] for r in records]
    fractions = [c / n if n else None for c, n in zip(counts, selected)]
    return {
        "has_neural": any(r["channel_counts"]["neural"] > 0 for r in records),
        "count": stats.describe(counts),
        "fraction": stats.describe(fractions),
    }


def _parameters(records: list[dict[str, Any]], alpha: float) -> dict[str, Any]:
    dof_names = records[0]["dof_names"]
    out: dict[str, Any] = {}
    for name, reference in PARAMETER_REFERENCE.items():
        values = [optimal_parameters(r, name) for r in records if r["dof_names"] == dof_names]
        table = np.stack(values)  # (sessions, D, 2)
        pooled = table.ravel()
        test = stats.signed_rank(pooled, reference, alternative="greater")
        out[name] = {
            "reference": reference,
            "describe": stats.describe(pooled),
            "signed_rank": test.to_dict(),
            "significant": test.significant(alpha),
            "per_direction": {
                f"{dof}{'+' if j == 0 else '-'}": stats.describe(table[:, d, j])
                for d, dof in enumerate(dof_names)
                for j in range(2)
            },
        }
    return out


def summarize_group(records: list[dict[str, Any]], *, alpha: float = stats.ALPHA) -> dict[str, Any]:
    """Statistics of one group of evaluated sessions (every record without an error)."""
    return {
        "n_sessions": len(records),
        "filters": _filters(records, alpha),  # Fig. 6
        "changes_pct": _changes(records),
        "sources": _sources(records, alpha),  # Fig. 4
        "neural_selected": _neural_selected(records),  # Fig. 5
        "parameters": _parameters(records, alpha),  # Fig. 7
    }


def group_records(results: list[dict[str, Any]]) -> dict[str, list[dict[str, Any]]]:
    """Evaluated records (errors left out) by group, groups in order of first appearance."""
    groups: dict[str, list[dict[str, Any]]] = {}
    for record in results:
        if record.get("error") is None:
            groups.setdefault(record["group"], []).append(record)
    return groups


def summarize_study(
    results: list[dict[str, Any]],
    *,
    alpha: float = stats.ALPHA,
    settings: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The study's summary (``summary.json``): per group and for the whole cohort, medians,
    quartiles, KF -> MKF / OKF median changes and the paper's tests.

    Raises:
        StudyError: when no session was evaluated.
    """
    groups = group_records(results)
    evaluated = [r for rs in groups.values() for r in rs]
    if not evaluated:
        raise StudyError(f"no session could be evaluated ({len(results)} failed)")
    return {
        "n_sessions": len(results),
        "n_evaluated": len(evaluated),
        "failed": [
            {"session": r["session"], "error": r["error"]} for r in results if r.get("error")
        ],
        "settings": dict(settings or {}),
        "alpha": alpha,
        "outlier_rule": f"values beyond {stats.OUTLIER_WHISKER} IQR of the quartiles are "
        "removed before every test",
        "groups": {g: summarize_group(rs, alpha=alpha) for g, rs in groups.items()},
        "cohort": {
            "n_sessions": len(evaluated),
            "filters": {
                metric: {
                    "describe": {
                        f: stats.describe(_filter_column(evaluated, f, metric)) for f in FILTERS
                    }
                }
                for metric in METRICS
            },
            "changes_pct": _changes(evaluated),
        },
    }


def session_rows(results: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One flat row per session for ``sessions.csv`` (None where a figure does not exist)."""
    rows = []
    for r in results:
        row: dict[str, Any] = {"session": r["session"], "error": r.get("error") or ""}
        if r.get("error") is None:
            ev = r["evaluation"]
            row.update(
                group=r["group"],
                participant=r.get("participant"),
                n_trials=r["n_trials"],
                n_channels=sum(r["channel_counts"].values()),
                n_neural_channels=r["channel_counts"]["neural"],
                lag_samples=ev["lag_samples"],
                n_selected=r["n_selected"],
                n_neural_selected=r["n_neural_selected"],
            )
            for f in FILTERS:
                for metric in METRICS:
                    row[f"{f}_{metric}"] = ev[f][metric]
            for kind in ("neural", "emg"):
                for metric in METRICS:
                    source = r["sources"][kind]
                    row[f"{kind}_mkf_{metric}"] = None if source is None else source[metric]
            for name, short in (("thresholds", "t"), ("gains", "g")):
                values = optimal_parameters(r, name)
                for d, dof in enumerate(r["dof_names"]):
                    for j, direction in enumerate(DIRECTIONS):
                        value = values[d, j]
                        row[f"okf_{short}_{dof}_{direction}"] = (
                            None if np.isnan(value) else float(value)
                        )
            row["train_s"] = ev["timing_s"]["train"]
            row["optimize_s"] = ev["timing_s"]["optimize"]
            row["total_s"] = r["timing_s"]["total"]
        rows.append(row)
    return rows
