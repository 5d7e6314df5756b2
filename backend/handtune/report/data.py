"""What the fitting report says, gathered once from the store (and an offline evaluation the
caller computed): the participant and session, the decoder, the parameters in use and their
history (who, when, why), the offline metrics, the hand-matching tasks and the audit chain's
head. Both renderers (:mod:`.pdf` and :mod:`.html`) draw the same :class:`Report`."""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping, Sequence
from datetime import UTC, datetime
from typing import Any

from .. import __version__
from ..decoder import stages as registry
from ..evaluate.taskstats import condition_name, offline_verdict
from .tasks import tasks_of, with_statistics
from .titles import DOF_TITLES, dof_title  # noqa: F401 - the report's names, from here too

FILTERS = (("kf", "plain KF"), ("mkf", "default MKF"), ("current", "parameters in use"))
@dataclasses.dataclass
class Report:
    """Plain values; ``evaluation`` is ``evaluate_decoder``'s answer (None when the decoder has
    no session here: ``evaluation_note`` says why)."""

    generated: str
    generated_by: str
    version: str
    decoder: dict[str, Any]
    session: dict[str, Any] | None
    params: dict[str, Any]
    history: list[dict[str, Any]]
    evaluation: dict[str, Any] | None
    evaluation_note: str | None
    tasks: list[dict[str, Any]]
    audit_head: dict[str, Any] | None
    audit_check: dict[str, Any]
    events: list[dict[str, Any]]
    optimisation: dict[str, Any] | None = None  # the latest optimisation job's result

    @property
    def participant(self) -> str:
        if self.session and self.session.get("participant"):
            return str(self.session["participant"])
        return "participant not recorded"

    def offline_verdicts(self) -> list[tuple[str, list[dict[str, Any]]]]:
        """The parameters in use against the plain KF and against the default MKF."""
        if not self.evaluation:
            return []
        current = self.evaluation.get("current")
        out = []
        for key, name in FILTERS[:2]:
            out.append((f"Parameters in use against the {name}",
                        offline_verdict(self.evaluation.get(key), current, ref_name=name,
                                        cand_name="the parameters in use")))
        return out


def utc_now() -> str:
    return datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ")


def audit_head(store: Any) -> dict[str, Any] | None:
    """The chain's last row as the store records it: ``{"id", "hash", "time"}``."""
    with store.db.read() as c:
        row = c.execute("SELECT value FROM meta WHERE key = 'audit_head'").fetchone()
        if row is None:
            return None
        head = json.loads(row[0])
        last = c.execute("SELECT time FROM audit WHERE id = ?", (head.get("id"),)).fetchone()
    return {**head, "time": last[0] if last else None}


def collect(store: Any, decoder_id: str, *, evaluation: Mapping[str, Any] | None,
            evaluation_note: str | None = None, generated_by: str = "") -> Report:
    """Everything the report shows about ``decoder_id`` (NotFound when there is no such
    decoder)."""
    decoder = store.get_decoder(decoder_id)
    session = None
    if decoder.get("session"):
        try:
            session = store.get_session(decoder["session"])
        except LookupError:
            session = None
    params = store.params(decoder_id).to_dict()
    from .optimisation import latest_optimisation  # (it formats with this module's names)

    try:
        events = [r for r in store.audit(decoder=decoder_id, kind="event")]
    except TypeError:  # a store without event rows
        events = []
    return Report(
        generated=utc_now(), generated_by=generated_by, version=__version__,
        decoder=decoder, session=session, params=params, history=store.history(decoder_id),
        evaluation=dict(evaluation) if evaluation is not None else None,
        evaluation_note=evaluation_note,
        tasks=[with_statistics(t) for t in tasks_of(store, decoder_id)],
        audit_head=audit_head(store), audit_check=store.verify_audit(), events=events,
        optimisation=latest_optimisation(store, decoder_id),
    )


# -- small formatting shared by both renderers ------------------------------------------------
def num(value: Any, digits: int = 3) -> str:
    if value is None:
        return "—"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, (int, float)):
        return f"{value:.{digits}f}"
    return str(value)


def when(iso: str | None) -> str:
    """``2026-12-16T18:55:17.123Z`` -> ``2026-12-16 18:55 UTC``."""
    if not iso:
        return "—"
    return iso.replace("T", " ")[:16] + " UTC"


def change_text(change: Mapping[str, Any]) -> str:
    def show(v: Any) -> str:
        if isinstance(v, float):
            return f"{v:.3f}"
        return "—" if v is None else str(v)

    return f"{change.get('path')}: {show(change.get('old'))} → {show(change.get('new'))}"


def who(entry: Mapping[str, Any]) -> str:
    actor = entry.get("actor") or "—"
    user = entry.get("user")
    return actor if not user or user == actor else f"{user} ({actor})"


def session_rows(report: Report) -> list[tuple[str, str]]:
    s = report.session
    if s is None:
        return [("Session", "not in this store (the decoder was imported without it)")]
    channels = s.get("channels") or {}
    return [
        ("Participant", report.participant),
        ("Session", str(s.get("id"))),
        ("Recorded", str(s.get("date") or "—")),
        ("Stored", when(s.get("created"))),
        ("Source", f"{s.get('source')}" + (f" ({s['file']})" if s.get("file") else "")),
        ("Notes", s.get("notes") or "—"),
        ("Channels", f"{channels.get('neural', 0)} neural, {channels.get('emg', 0)} EMG"),
        ("Trials", (f"{s.get('n_trials')} ({len(s.get('movements') or [])} movements), "
                   f"{num(s.get('duration_s'), 0)} s at {num(s.get('rate_hz'), 0)} Hz")),
    ]


def decoder_rows(report: Report) -> list[tuple[str, str]]:
    d = report.decoder
    split = d.get("split") or {}
    test = split.get("test")
    selected = d.get("selected") or {}
    return [
        ("Decoder", str(d.get("id"))),
        ("Made", f"{when(d.get('created'))}, {d.get('origin')}"),
        ("Reaction delay (lag)", f"{d.get('lag_samples')} samples ({num(d.get('lag_ms'), 0)} ms)"),
        ("Channels kept", (f"{d.get('channels')} asked; chosen {selected.get('neural', 0)} neural,"
                          f" {selected.get('emg', 0)} EMG")),
        ("Trials", f"{len(split.get('train') or [])} to train, "
                   + (f"{len(test)} held out to test" if test is not None else "none held out")),
        ("Protocol, split seed", f"{d.get('protocol')}, {d.get('seed')}"),
        ("Parameter version in use", str(report.params.get("version"))),
    ]


def parameter_rows(report: Report) -> list[list[str]]:
    rows = []
    for dof in report.params.get("dofs") or []:
        title, _pos, _neg = dof_title(dof["name"])
        rows.append([title, "on" if dof.get("enabled", True) else "off", dof.get("mode", ""),
                     f"{dof['threshold']['pos']:.2f}", f"{dof['gain']['pos']:.2f}",
                     f"{dof['threshold']['neg']:.2f}", f"{dof['gain']['neg']:.2f}"])
    return rows


def stage_rows(report: Report) -> list[list[str]]:
    """Per DOF with an output stage (or a mode's parameter) away from its default: the DOF
    and what is on, e.g. ``movement gate 0.3; latching filter 40`` (none: no row)."""
    rows = []
    for dof in report.params.get("dofs") or []:
        on = [f"{stage.label} {value:g}" if isinstance(value, float) else f"{stage.label} {value}"
              for stage in registry.stages()
              if (value := dof.get(stage.name, stage.default)) is not None
              and value != stage.default]
        if on:
            rows.append([dof_title(dof["name"])[0], "; ".join(on)])
    return rows


def history_rows(report: Report, shown: int = 6) -> list[list[str]]:
    rows = []
    for v in reversed(report.history):  # newest first
        changes = v.get("changes") or []
        text = "; ".join(change_text(c) for c in changes[:shown])
        if len(changes) > shown:
            text += f"; and {len(changes) - shown} more"
        if not changes:
            text = "trained defaults" if v["version"] == 1 else "no change"
        rows.append([str(v["version"]), when(v.get("created")), who(v), v.get("source") or "—",
                     v.get("reason") or "—", text])
    return rows


def export_rows(report: Report) -> list[list[str]]:
    """The signed exports of the decoder (audit events ``decoder.export``), oldest first:
    which version went home, when, by whom, with which signing key and file digest."""
    rows = []
    for e in report.events:
        if e.get("path") != "decoder.export":
            continue
        new = e.get("new") if isinstance(e.get("new"), dict) else {}
        rows.append([str(e.get("version")), when(e.get("time")), who(e),
                     e.get("source") or "—", str(new.get("key_id") or "—"),
                     str(new.get("sha256") or "—")[:16]])
    return rows


def metric_rows(report: Report) -> list[list[str]]:
    ev = report.evaluation or {}
    rows = []
    for key, name in FILTERS:
        m = ev.get(key)
        if m:
            rows.append([name, num(m.get("intended_rmse")), num(m.get("unintended_rmse")),
                         num(m.get("hold_s"), 2)])
    return rows


def task_rows(task: Mapping[str, Any]) -> list[list[str]]:
    result = task.get("result") or {}
    rows = []
    stats = (result.get("statistics") or {}).get("metrics") or {}
    for name, m in (result.get("conditions") or {}).items():
        med = {k: ((stats.get(k) or {}).get("describe") or {}).get(name, {}).get("median")
               for k in ("intended_rmse", "unintended_rmse", "hold_s")}
        rows.append([condition_name(name), str(m.get("n_trials")),
                     f"{num(m.get('intended_rmse'))} ({num(med['intended_rmse'])})",
                     f"{num(m.get('unintended_rmse'))} ({num(med['unintended_rmse'])})",
                     f"{num(m.get('hold_s'), 2)} ({num(med['hold_s'], 2)})"])
    return rows


def task_title(task: Mapping[str, Any]) -> str:
    config = task.get("config") or {}
    clock = "live, real time" if task.get("clock") == "real" else "simulated participant"
    return (f"Task {task.get('id')} — {when(task.get('finished') or task.get('created'))}, "
            f"{clock}; {task.get('n_trials')} trials, target {config.get('target')}, window "
            f"±{config.get('window')}")


def audit_lines(report: Report) -> list[str]:
    head, check = report.audit_head, report.audit_check
    lines = []
    if head is None:
        lines.append("The audit log is empty.")
    else:
        lines.append(f"Head of the audit chain: row {head.get('id')}, written "
                     f"{when(head.get('time'))}, sha256 {head.get('hash')}.")
    state = "intact" if check.get("ok") else f"BROKEN at row {check.get('first_bad')}"
    lines.append(f"Checked when this report was made: {check.get('rows')} rows, chain {state}.")
    lines.append("Any later change to a recorded row changes the hash: compare this head with "
                 "GET /api/audit/verify and the audit log to show the record is unaltered.")
    return lines


GLOSSARY: Sequence[tuple[str, str]] = (
    ("KF", "the plain Kalman filter: the decoder's estimate without thresholds or gains."),
    ("MKF", ("modified Kalman filter: the estimate shaped per DOF and direction by a threshold "
            "(a dead zone against small, involuntary activity) and a gain (less effort for "
            "full range). Default MKF: threshold 0.2, gain 1.")),
    ("DOF", "degree of freedom: one movement axis of the hand, e.g. thumb flexion."),
    ("RMSE", ("root-mean-square error between what the hand did and the cue, on trials the "
             "decoder was not trained on. Lower is better.")),
    ("Intended movement", "the error on the DOFs the cue asked to move."),
    ("Cross-talk", "the error on the DOFs that should have stayed still (unintended movement)."),
    ("Hold time", ("the longest time every DOF stayed within ±5 % of its target. Longer is "
                  "better.")),
    ("p", ("the chance of a difference at least this large if the conditions were really "
          "alike; below 0.05 (after the Dunn–Šidák adjustment) counts as significant.")),
)
