"""The report as a sequence of blocks — headings, paragraphs, facts, tables, verdicts, figures —
that :mod:`.pdf` and :mod:`.html` both draw, so the PDF and the page say the same."""

from __future__ import annotations

import dataclasses
from typing import Any

from ..evaluate.taskstats import condition_name
from . import figures
from .data import (
    GLOSSARY,
    Report,
    audit_lines,
    decoder_rows,
    export_rows,
    history_rows,
    metric_rows,
    parameter_rows,
    session_rows,
    stage_rows,
    task_rows,
    task_title,
    when,
)
from .optimisation import FALLBACK_TEXT, bound_rows, optimisation_facts


@dataclasses.dataclass(frozen=True)
class Block:
    """``kind``: title, h2, h3, p, facts, table, verdicts, figure, pagebreak."""

    kind: str
    text: str = ""
    sub: str = ""
    rows: Any = None  # facts: [(k, v)]; table: [[cells]]; verdicts: [{"verdict", "text"}]
    head: tuple[str, ...] = ()
    widths: tuple[float, ...] = ()  # table columns, fractions of the width
    png: bytes | None = None
    style: str = ""


def blocks(report: Report) -> list[Block]:
    out: list[Block] = [
        Block("title", "Decoder fitting report",
              sub=f"{report.participant} · decoder {report.decoder.get('id')} · made "
                  f"{when(report.generated)}"
                  + (f" by {report.generated_by}" if report.generated_by else "")),
        Block("h2", "Participant and session"),
        Block("facts", rows=session_rows(report)),
        Block("h2", "Decoder"),
        Block("facts", rows=decoder_rows(report)),
    ]
    d = report.decoder
    if d.get("origin") == "imported" and not report.session:
        out.append(Block("p", style="warn", text=(
            "This decoder was imported without its training session: its parameters can be "
            "tuned, it can drive the hand and be exported, but it cannot be optimised or "
            "evaluated offline here (that needs the session's test trials).")))
    out += [
        Block("h2", f"Parameters in use (version {report.params.get('version')})"),
        Block("table", head=("DOF", "enabled", "mode", "threshold +", "gain +", "threshold −",
                             "gain −"),
              rows=parameter_rows(report), widths=(0.24, 0.1, 0.12, 0.15, 0.12, 0.15, 0.12)),
        Block("figure", png=figures.parameter_bars(report.params),
              text="Thresholds and gains in use per DOF: + the first direction named (e.g. "
                   "flexion), − the other. A hatched bar: the DOF is switched off."),
    ]
    staged = stage_rows(report)
    if staged:  # the output stages in use are part of what the hand does
        out += [Block("p", text="Output stages in use (the others are off):"),
                Block("table", head=("DOF", "stages on"), rows=staged, widths=(0.24, 0.76))]
    out += [
        Block("h2", "Parameter history (newest first)"),
        Block("p", style="muted", text=(
            "Every change is a new version, recorded with the time, who made it, where "
            "(page, api, optimiser) and why.")),
        Block("table", head=("ver.", "time", "who", "source", "why", "what changed"),
              rows=history_rows(report), widths=(0.06, 0.14, 0.12, 0.1, 0.2, 0.38)),
    ]
    exported = export_rows(report)
    if exported:  # what went home: handtune export, GET /api/decoders/{id}/export?version=N
        out += [
            Block("h2", "Signed exports (taken home)"),
            Block("p", style="muted", text=(
                "Each is a signed file of one parameter version for the take-home runtime; "
                "`handtune verify` checks it against the server's public key.")),
            Block("table", head=("ver.", "time", "who", "source", "signing key", "sha256"),
                  rows=exported, widths=(0.06, 0.2, 0.16, 0.1, 0.22, 0.26)),
        ]
    if report.optimisation is not None:
        out += _optimisation_blocks(report.optimisation)
    out += [
        Block("h2", "Offline metrics on the test trials"),
    ]
    if report.evaluation is None:
        out.append(Block("p", style="warn", text=report.evaluation_note
                         or "No offline evaluation is available for this decoder."))
    else:
        n = len(report.evaluation.get("trials") or [])
        out += [
            Block("p", style="muted", text=(
                f"{n} test trials the decoder was not trained on, scored after correcting for "
                "the reaction delay. RMSE: lower is better; hold time: longer is better.")),
            Block("table", head=("filter", "intended RMSE", "cross-talk RMSE", "hold (s)"),
                  rows=metric_rows(report), widths=(0.4, 0.2, 0.2, 0.2)),
        ]
        for title, verdicts in report.offline_verdicts():
            out += [Block("h3", title), Block("verdicts", rows=verdicts)]
        out.append(Block("figure", png=figures.error_boxes(report.evaluation),
                         text="The spread of the errors over the test trials and DOFs."))
        trace = figures.trial_traces(report.evaluation, _showcase_trial(report.evaluation))
        if trace is not None:
            out.append(Block("figure", png=trace, text=(
                "Output against the cue for one test trial (yellow: the scored window). The "
                "red line should follow the cue on the moving DOF and stay flat on the others.")))
    out.append(Block("h2", "Hand-matching task"))
    if not report.tasks:
        out.append(Block("p", style="muted", text="No hand-matching task was run with this "
                                                  "decoder."))
    for task in report.tasks:
        result = task.get("result") or {}
        stats = result.get("statistics") or {}
        out += [
            Block("h3", task_title(task)),
            Block("p", style="muted", text=(
                f"Conditions in blinded, counterbalanced blocks; reaction delay "
                f"{result.get('lag_s', 0):.2f} s corrected for all alike. Cells: mean "
                "(median).")),
            Block("table", head=("condition", "trials", "intended RMSE", "cross-talk RMSE",
                                 "hold (s)"),
                  rows=task_rows(task), widths=(0.28, 0.1, 0.2, 0.2, 0.22)),
        ]
        pairs: dict[tuple[str, str], list[dict[str, Any]]] = {}
        for v in stats.get("verdicts") or []:
            pairs.setdefault((v["a"], v["b"]), []).append(v)
        for (a, b), verdicts in pairs.items():
            out += [Block("p", text=f"{condition_name(b).capitalize()} against the "
                                    f"{condition_name(a)}:"),
                    Block("verdicts", rows=verdicts)]
        if pairs:
            out.append(Block("p", style="muted", text=f"Statistics: {stats.get('method')}."))
        contradiction = offline_against_task(report, stats)
        if contradiction:
            out.append(Block("p", style="warn", text=contradiction))
        png = figures.task_boxes(result)
        if png is not None:
            out.append(Block("figure", png=png, text="Each condition's trials."))
    out += [
        Block("h2", "Audit"),
        *[Block("p", text=line) for line in audit_lines(report)],
        Block("h2", "Words used"),
        Block("facts", rows=list(GLOSSARY)),
        Block("p", style="muted", text=(
            f"handtune {report.version}. The method: J. A. George et al., \"Intuitive "
            "Neuromyoelectric Control of a Dexterous Bionic Arm Using a Modified Kalman "
            "Filter\", University of Utah.")),
    ]
    return out


def _optimisation_blocks(result: dict[str, Any]) -> list[Block]:
    """The latest optimisation: its promise, prediction and measurement, and its flags."""
    out = [Block("h2", f"Latest optimisation ({when(result.get('finished'))})"),
           Block("p", style="muted", text=(
               "Changes against the plain KF. The prediction cross-validates the search over "
               "the trials it tuned on (folds by trial): what to expect on new trials. The "
               "measurement is honest only when the search never saw the test trials (the "
               "nested protocol).")),
           Block("facts", rows=optimisation_facts(result))]
    c = result.get("constraint") or {}
    if c.get("fallback"):
        out.append(Block("p", style="warn", text=f"Fallback: {FALLBACK_TEXT[c['fallback']]}."))
    rows = bound_rows(result)
    if rows:
        out += [Block("h3", "Parameters on a search bound, and movements out of reach"),
                Block("table", head=("DOF", "direction", "parameter", "value", "bound",
                                     "what it does"),
                      rows=rows, widths=(0.16, 0.1, 0.1, 0.08, 0.08, 0.48))]
    return out


def offline_against_task(report: Report, stats: dict[str, Any]) -> str | None:
    """When the task (participant in the loop) contradicts the offline score of the
    parameters in use against the plain KF, say so and which to trust."""
    if not report.evaluation:
        return None
    offline = {v["metric"]: v["verdict"] for v in report.offline_verdicts()[0][1]}
    names = {"intended_rmse": "intended movement", "unintended_rmse": "cross-talk",
             "hold_s": "hold time"}
    clash = []
    for v in stats.get("verdicts") or []:
        if {v["a"], v["b"]} != {"kf", "current"} or v.get("verdict") not in ("better", "worse"):
            continue  # the task's own verdict, as the page and the API say it
        task_says = v["verdict"] if v["b"] == "current" else _other(v["verdict"])
        if offline.get(v["metric"]) in ("better", "worse") and offline[v["metric"]] != task_says:
            clash.append(f"{names[v['metric']]} (offline {offline[v['metric']]}, in the task "
                         f"{task_says})")
    if not clash:
        return None
    return ("The task disagrees with the offline score of the parameters in use against the "
            "plain KF on " + "; ".join(clash) + ". The offline score replays recorded trials, "
            "in which the participant could not react to the hand; in the task the "
            "participant sees the hand and corrects. For what the participant will live with, "
            "trust the task, and consider a smaller threshold or a larger gain where intended "
            "movement suffers.")


def _other(verdict: str) -> str:
    return {"better": "worse", "worse": "better"}[verdict]


def _showcase_trial(evaluation: dict[str, Any]) -> int:
    """A test trial that moves something (the first whose cue is not rest)."""
    movements = evaluation.get("movements") or []
    for i, label in enumerate(movements):
        if label and label != "rest":
            return i
    return 0
