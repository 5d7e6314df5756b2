"""The hand-matching task's statistics, as the paper tests them (George et al., sec. 2.10.3),
and a verdict in words for each pair of conditions.

Per metric (intended RMSE, unintended RMSE, hold time) the trials of each condition are one
independent sample: outliers (1.5 IQR) are removed, the conditions compared by Kruskal–Wallis,
then every pair by the Wilcoxon rank-sum test with the Dunn–Šidák adjustment; a pair counts as
significant only when the Kruskal–Wallis test is (:func:`handtune.evaluate.stats.compare`).
With two conditions the Kruskal–Wallis test and the rank-sum test ask the same question.

The verdict says, for each pair and metric, which condition is better (lower RMSE, longer hold),
by how much (the medians and their relative change) and whether the difference is significant:
``better`` and ``worse`` only then; otherwise ``no clear difference``. Pure numpy / scipy: the
routes persist and serve it.
"""

from __future__ import annotations

import csv
import io
import itertools
import math
import re
from collections.abc import Mapping, Sequence
from typing import Any

from .stats import ALPHA, compare, describe

# (key, name in words, True when higher is better)
METRICS: tuple[tuple[str, str, bool], ...] = (
    ("intended_rmse", "intended movement", False),
    ("unintended_rmse", "cross-talk", False),
    ("hold_s", "hold time", True),
)
SAME_HOLD_S = 0.05  # offline: hold times this close are "about the same"
CONDITION_NAMES = {"kf": "plain KF", "mkf": "default MKF", "current": "current parameters"}


def condition_name(key: str) -> str:
    """``kf`` -> "plain KF", ``v3`` -> "parameter version 3"."""
    if key in CONDITION_NAMES:
        return CONDITION_NAMES[key]
    if key.startswith("v") and key[1:].isdigit():
        return f"parameter version {int(key[1:])}"
    return key


def samples(result: Mapping[str, Any], metric: str) -> dict[str, list[float]]:
    """Per condition, the trials' values of ``metric`` (None left out), in the conditions'
    order of the result."""
    names = list(result.get("conditions") or {})
    for trial in result.get("trials") or []:
        if trial.get("condition") not in names:
            names.append(trial.get("condition"))
    out: dict[str, list[float]] = {name: [] for name in names}
    for trial in result.get("trials") or []:
        value = trial.get(metric)
        if value is not None and math.isfinite(float(value)):
            out[trial["condition"]].append(float(value))
    return out


def _verdict(metric: str, higher_better: bool, a: str, b: str, da: dict, db: dict,
             significant: bool, p: float | None, *, b_ahead: float | None = None,
             held: tuple[tuple[int, int], tuple[int, int]] | None = None) -> dict[str, Any]:
    """Which of a and b is better on one metric, in words: the one verdict the API, the page
    and the report all show.

    ``b_ahead``: the rank test's share of pairs of trials (one of each) in which b's value is
    the higher (U of b / (n_a n_b), ties counted half); a significant test points the way it
    says, also when the medians are equal (hold times of 0 in most trials of both). ``held``:
    per condition (trials with any hold, trials) for the words of such a hold time."""
    ma, mb = da["median"], db["median"]
    if ma is None or mb is None:
        return {"metric": metric, "a": a, "b": b, "better": None, "leaning": None,
                "verdict": "not computed", "median_a": ma, "median_b": mb, "difference": None,
                "change_pct": None, "significant": False, "p_adjusted": p,
                "text": "not enough trials to compare"}
    diff = mb - ma
    change = None if ma == 0 else 100.0 * diff / abs(ma)
    if significant and b_ahead is not None and b_ahead != 0.5:
        leaning = b if (b_ahead > 0.5) == higher_better else a  # where the test points
    elif diff != 0:
        leaning = b if (diff > 0) == higher_better else a
    else:
        leaning = None
    significant = bool(significant and leaning is not None)
    verdict = ("no clear difference" if not significant
               else "better" if leaning == b else "worse")
    name = {k: n for k, n, _ in METRICS}[metric]
    how = f"median {_change_text(metric, ma, mb)}" + (f", p = {p:.2g}" if p is not None else "")
    medians_agree = diff != 0 and (leaning == b) == ((diff > 0) == higher_better)
    if significant and not medians_agree:  # the medians cannot show it: say what the data do
        how = f"{_shown_by(metric, higher_better, leaning, a, b, b_ahead, held)}; {how}"
    if verdict == "no clear difference":
        text = (f"{name}: no clear difference between {condition_name(a)} and "
                f"{condition_name(b)} ({how})")
    else:
        text = f"{name}: {condition_name(leaning)} is better ({how})"
    return {"metric": metric, "a": a, "b": b, "better": leaning if significant else None,
            "leaning": leaning, "verdict": verdict, "median_a": ma, "median_b": mb,
            "difference": diff, "change_pct": change, "significant": significant,
            "p_adjusted": p, "b_ahead": b_ahead, "text": text}


def _shown_by(metric: str, higher_better: bool, better: str, a: str, b: str,
              b_ahead: float | None, held: Any) -> str:
    """What shows a significant difference that the medians do not: for a hold time, the
    trials with any hold; otherwise the share of pairs of trials the better one wins."""
    if metric == "hold_s" and held is not None:
        (ha, na), (hb, nb) = held
        if (hb / max(nb, 1) > ha / max(na, 1)) == (better == b) and ha * nb != hb * na:
            return (f"a hold in {hb} of {nb} trials with the {condition_name(b)}, "
                    f"in {ha} of {na} with the {condition_name(a)}")
    ahead = b_ahead if better == b else 1.0 - float(b_ahead or 0.5)
    lower = "longer" if higher_better else "lower"
    return (f"{lower} with the {condition_name(better)} in {100 * ahead:.0f} % of pairs of "
            f"trials")


def _b_ahead(pair: Any, a: str) -> float | None:
    """U of b over n_a n_b from a rank-sum :class:`~.stats.PairResult` (U of its ``a``)."""
    if pair is None or math.isnan(pair.test.statistic) or min(pair.test.n) == 0:
        return None
    share = pair.test.statistic / (pair.test.n[0] * pair.test.n[1])  # the pair's a ahead
    return 1.0 - share if pair.a == a else share


def task_statistics(result: Mapping[str, Any], *, alpha: float = ALPHA) -> dict[str, Any]:
    """The statistics of a finished task's ``result`` (``handtune.live.task.score_task``):

    ``{"alpha", "method", "metrics": {metric: {"describe": {condition: describe()},
    "kruskal": ..., "pairs": [...]}}, "verdicts": [{"a", "b", "metric", "verdict",
    "better", "text", ...}], "summary": [sentence, ...]}``. ``verdict`` is from the point of
    view of ``b`` against ``a`` (pairs in the conditions' order: ``a`` the first, e.g. the
    plain KF)."""
    metrics: dict[str, Any] = {}
    verdicts: list[dict[str, Any]] = []
    names: list[str] = []
    for metric, _, higher in METRICS:
        groups = samples(result, metric)
        names = list(groups)
        comparison = compare(groups, alpha=alpha)
        described = {name: describe(values) for name, values in groups.items()}
        metrics[metric] = {"describe": described, **comparison.to_dict()}
        for a, b in itertools.combinations(names, 2):
            pair = next((p for p in comparison.pairs if {p.a, p.b} == {a, b}), None)
            significant = pair is not None and comparison.pair_significant(a, b)
            p = None if pair is None or math.isnan(pair.p_adjusted) else pair.p_adjusted
            held = None
            if metric == "hold_s":
                held = tuple((sum(v > 0 for v in groups[c]), len(groups[c])) for c in (a, b))
            verdicts.append(_verdict(metric, higher, a, b, described[a], described[b],
                                     significant, p, b_ahead=_b_ahead(pair, a), held=held))
    summary = []
    for a, b in itertools.combinations(names, 2):
        parts = [v for v in verdicts if v["a"] == a and v["b"] == b]
        summary.append(f"{condition_name(b)} against {condition_name(a)}: "
                       + "; ".join(v["text"] for v in parts) + ".")
    if len(result.get("trials") or []) and any(len(v) < 5 for m in METRICS
                                                for v in samples(result, m[0]).values()):
        summary.append("Few trials per condition: a real difference may not reach "
                       "significance; run more trials per movement for a firmer answer.")
    return {
        "alpha": alpha,
        "method": ("per metric: outliers (1.5 IQR) removed, Kruskal–Wallis over the conditions, "
                   "then Wilcoxon rank-sum per pair with the Dunn–Šidák adjustment; a pair is "
                   "significant only when Kruskal–Wallis is (George et al., sec. 2.10.3)"),
        "conditions": names,
        "metrics": metrics,
        "verdicts": verdicts,
        "summary": summary,
    }


CSV_COLUMNS = ("index", "block", "repetition", "condition", "movement", "window_start_s",
               "window_stop_s", "intended_rmse", "unintended_rmse", "hold_s")


def task_csv(task: Mapping[str, Any]) -> str:
    """A finished task as CSV: one row per trial (:data:`CSV_COLUMNS`), then a blank line and
    one summary row per condition (n, means, medians), for a spreadsheet or the record."""
    result = task.get("result") or {}
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(["# handtune hand-matching task", task.get("id", ""),
                     f"decoder {task.get('decoder', '')}", f"finished {task.get('finished', '')}",
                     f"lag {result.get('lag_s', '')} s"])
    writer.writerow(CSV_COLUMNS)
    for trial in result.get("trials") or []:
        window = trial.get("window_s") or [None, None]
        writer.writerow([_cell(trial.get("index")), _cell(trial.get("block")),
                         _cell(trial.get("repetition")), trial.get("condition", ""),
                         trial.get("movement", ""), _cell(window[0]), _cell(window[1]),
                         _cell(trial.get("intended_rmse")), _cell(trial.get("unintended_rmse")),
                         _cell(trial.get("hold_s"))])
    writer.writerow([])
    writer.writerow(["condition", "n_trials", "intended_rmse_mean", "unintended_rmse_mean",
                     "hold_s_mean", "intended_rmse_median", "unintended_rmse_median",
                     "hold_s_median"])
    for name, row in (result.get("conditions") or {}).items():
        medians = [describe(samples(result, m)[name])["median"] if name in samples(result, m)
                   else None for m, _, _ in METRICS]
        writer.writerow([name, _cell(row.get("n_trials")), _cell(row.get("intended_rmse")),
                         _cell(row.get("unintended_rmse")), _cell(row.get("hold_s")),
                         *(_cell(m) for m in medians)])
    return out.getvalue()


def _change_text(metric: str, a: float, b: float) -> str:
    """"0.28 → 0.185, −34 %" for an error; a hold time changes by seconds ("0.03 → 0.45 s,
    +0.42 s": a percentage of a hold near 0 says nothing)."""
    if metric == "hold_s":
        return _minus(f"{a:.2f} → {b:.2f} s, {b - a:+.2f} s")
    pct = None if a == 0 else 100.0 * (b - a) / abs(a)
    return _minus(f"{a:.3g} → {b:.3g}" + (f", {pct:+.0f} %" if pct is not None else ""))


def _minus(text: str) -> str:
    """A minus sign (−) where a hyphen stands for one, before a digit."""
    return re.sub(r"(^|[\s(])-(?=\d)", "\\1−", text)


def _cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return f"{value:.6g}"
    return str(value)


def offline_verdict(reference: Mapping[str, Any] | None, candidate: Mapping[str, Any] | None,
                    *, ref_name: str, cand_name: str, same_pct: float = 5.0
                    ) -> list[dict[str, Any]]:
    """Offline (no test: one score each) comparison of two metric sets ``{intended_rmse,
    unintended_rmse, hold_s}``: per metric which is better and by how much; a relative change
    under ``same_pct`` (a hold time within :data:`SAME_HOLD_S`) is "about the same". The
    page's verdict.js says the same in the browser; the report uses this."""
    out = []
    for metric, name, higher in METRICS:
        ra = None if reference is None else reference.get(metric)
        rb = None if candidate is None else candidate.get(metric)
        if ra is None or rb is None:
            out.append({"metric": metric, "verdict": "not computed", "text": f"{name}: —"})
            continue
        diff = rb - ra
        pct = None if ra == 0 else 100.0 * diff / abs(ra)
        if metric == "hold_s":  # a hold near 0 makes any percentage large: seconds instead
            same = abs(diff) < SAME_HOLD_S
        else:
            same = (pct is not None and abs(pct) < same_pct) or diff == 0
        b_better = (diff > 0) == higher
        verdict = "about the same" if same else ("better" if b_better else "worse")
        how = _change_text(metric, ra, rb)
        if verdict == "about the same":
            text = f"{name}: about the same ({how})"
        else:
            text = f"{name}: {cand_name if b_better else ref_name} is better ({how})"
        out.append({"metric": metric, "verdict": verdict, "reference": ra, "candidate": rb,
                    "difference": diff, "change_pct": pct, "text": text})
    return out


__all__: Sequence[str] = ("METRICS", "condition_name", "offline_verdict", "samples",
                          "task_csv", "task_statistics")
