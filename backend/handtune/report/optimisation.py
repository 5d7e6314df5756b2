"""The report's optimisation part (issue 25): the decoder's latest finished optimisation job —
what its intended-movement limit promised, the cross-validated prediction with its interval,
the change measured on the test trials (honest only in the nested protocol), why a proposal
is a fallback, every cued movement it leaves out of reach and every parameter on a search
bound with what it does to that DOF. Rows for :mod:`.document`; both renderers draw them."""

from __future__ import annotations

from typing import Any

from .titles import dof_title

FALLBACK_TEXT = {
    "no-unintended-cut": "no proposal within the limit is predicted to cut unintended "
                         "movement; this is the least bad one, not a better one",
    "limit-not-met": "no proposal is predicted to stay within the limit; this is the "
                     "closest to it",
}


def latest_optimisation(store: Any, decoder_id: str) -> dict[str, Any] | None:
    """The result of the decoder's newest finished optimisation job (None: none, or a store
    without jobs)."""
    try:
        jobs = store.list_jobs(subject=decoder_id, kind="optimize", state="done", limit=1)
    except (AttributeError, TypeError):
        return None
    for job in jobs:
        if isinstance(job.get("result"), dict):
            return {**job["result"], "finished": job.get("updated")}
    return None


def _percent(value: Any) -> str:
    return "—" if value is None else f"{100 * float(value):+.1f} %"


def _interval(values: Any, level: Any) -> str:
    if not values:
        return ""
    return f" ({round(100 * float(level))} % interval {_percent(values[0])} to " \
           f"{_percent(values[1])})"


def optimisation_facts(result: dict[str, Any]) -> list[tuple[str, str]]:
    """(label, value) rows: protocol, limit, predicted, measured, fallback."""
    rows = [("protocol", f"{result.get('protocol')}"
             + (f", tuned on {result['nested_tuning']} trials"
                if result.get("nested_tuning") else "")),
            ("intended weight", f"{float(result.get('intended_weight', 1.0)):.3g}")]
    c = result.get("constraint")
    if c:
        rows.append(("intended-movement limit",
                     f"within +{100 * c['max_intended_increase']:.1f} % of the plain KF, held "
                     f"to {c.get('criterion', 'tuning')}: "
                     + ("met" if c.get("met") else "not met")
                     + f" on the tuning trials ({_percent(c.get('intended_change'))})"))
        if c.get("fallback"):
            rows.append(("fallback", FALLBACK_TEXT.get(c["fallback"], c["fallback"])))
    p = result.get("predicted") or (c or {}).get("predicted")
    if p:
        level = p.get("level", 0.8)
        rows.append(("predicted on new trials",
                     (f"intended {_percent(p.get('intended_change'))}"
                     f"{_interval(p.get('interval'), level)}; unintended "
                     f"{_percent(p.get('unintended_change'))}"
                     f"{_interval(p.get('unintended_interval'), level)}; "
                     f"{p.get('folds')}-fold cross-validation over the tuning trials")))
    m = result.get("measured")
    if m:
        rows.append(("measured on the test trials",
                     f"intended {_percent(m.get('intended_change'))}, unintended "
                     f"{_percent(m.get('unintended_change'))}"
                     + (" (never seen by the search)" if m.get("honest")
                        else " (the search tuned on them: optimistic)")))
    rows.append(("every cued movement reachable", "yes" if result.get("reachable", True)
                 else "no"))
    return rows


def bound_rows(result: dict[str, Any]) -> list[list[str]]:
    """One row per parameter on a search bound, and per cued movement out of reach."""
    rows = []
    for b in result.get("on_bounds") or []:
        title, pos, neg = dof_title(b["dof"])
        rows.append([title, pos if b["direction"] == "pos" else neg, b["parameter"],
                     f"{float(b['value']):.3f}", b["bound"], b["effect"]])
    for r in result.get("reach") or []:
        if not r.get("reachable", True):
            title, pos, neg = dof_title(r["dof"])
            rows.append([title, pos if r["direction"] == "pos" else neg, "reach",
                         f"{float(r['peak_output']):.2f}", "—",
                         (f"cannot reach its cue: peak output {r['peak_output']:.2f} of the "
                         f"{r['required']:.2f} needed")])
    return rows
