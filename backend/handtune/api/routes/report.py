"""The fitting report of a decoder (PDF, or the same as HTML for the page), its finished
hand-matching tasks, and a task's trials as CSV."""

from __future__ import annotations

import re
from typing import Annotated, Any, Literal

import anyio
from fastapi import APIRouter, Query, Request
from fastapi.responses import HTMLResponse, Response

from ... import report
from ...errors import Refused
from ...evaluate.taskstats import task_csv
from .. import work
from ..deps import JobsDep, StoreDep
from ..errors import ApiError

router = APIRouter(tags=["report"])

REPORT_POINTS = 4000  # samples per trace in the report's output-against-cue figure


def _who(request: Request) -> str:
    """The signed-in account, for the report's "made by" (empty when unknown)."""
    try:
        from ..access import principal_of

        principal = principal_of(request.scope)
    except Exception:  # noqa: BLE001 - accounts are optional for the report
        return ""
    return str(getattr(principal, "username", "") or "")


def _evaluation_inputs(store: Any, decoder_id: str) -> tuple[list, str | None]:
    """The arguments of ``work.evaluate`` for the parameters in use (with their output
    stages, when the parameter model has them), or ``[]`` and why not."""
    info = store.get_decoder(decoder_id)
    if info["session"] is None:
        return [], ("No offline evaluation: the decoder's training session is not in this "
                    "store (it was imported without it). Upload that session and import the "
                    "decoder again to evaluate it.")
    current = store.params(decoder_id)
    thresholds, gains = current.arrays()[:2]
    args = [str(store.session_path(info["session"])), str(store.decoder_path(decoder_id)),
            thresholds.tolist(), gains.tolist(), REPORT_POINTS]
    stages = current.tuned_stages() if hasattr(current, "tuned_stages") else None
    if stages is not None:
        args.append(stages)
    return args, None


async def _evaluation(store: Any, jobs: Any, decoder_id: str) -> tuple[dict | None, str | None]:
    """The offline evaluation of the parameters in use, or None and why not."""
    args, note = await anyio.to_thread.run_sync(_evaluation_inputs, store, decoder_id)
    if not args:
        return None, note
    try:
        return await jobs.call(work.evaluate, *args), None
    except ValueError as exc:
        return None, f"No offline evaluation: {exc}"


def _filename(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "-", text).strip("-")[:80] or "report"


@router.get("/api/decoders/{decoder_id}/report",
            responses={200: {"content": {"application/pdf": {}, "text/html": {}},
                             "description": "the report"}})
async def decoder_report(
    decoder_id: str, request: Request, store: StoreDep, jobs: JobsDep,
    format: Annotated[Literal["pdf", "html"], Query(description=(
        "pdf (default, to file in the patient's record) or html (the same, for the page)"))]
    = "pdf",
    download: Annotated[bool, Query(description="PDF as an attachment (else inline)")] = False,
) -> Response:
    """The fitting report: participant and session, decoder, the parameters in use with their
    history (who, when, why), the offline metrics and figures on the test trials, every
    finished hand-matching task with the paper's statistics, and the audit chain's head."""
    store.get_decoder(decoder_id)  # 404 before any work
    evaluation, note = await _evaluation(store, jobs, decoder_id)
    who = _who(request)
    data = await anyio.to_thread.run_sync(
        lambda: report.collect(store, decoder_id, evaluation=evaluation, evaluation_note=note,
                               generated_by=who))
    if format == "html":
        page = await anyio.to_thread.run_sync(report.render_html, data)
        return HTMLResponse(page, headers={"Cache-Control": "no-store"})
    pdf = await anyio.to_thread.run_sync(report.render_pdf, data)
    name = _filename(f"handtune-report-{data.participant}-{decoder_id}") + ".pdf"
    disposition = "attachment" if download else "inline"
    return Response(pdf, media_type="application/pdf", headers={
        "Content-Disposition": f'{disposition}; filename="{name}"', "Cache-Control": "no-store"})


@router.get("/api/decoders/{decoder_id}/tasks")
def decoder_tasks(decoder_id: str, store: StoreDep) -> list[dict[str, Any]]:
    """The decoder's finished hand-matching tasks (oldest first), each as
    ``GET /api/live/task/{id}`` answered when it was done, with ``result.statistics``."""
    store.get_decoder(decoder_id)
    return [report.with_statistics(t) for t in report.tasks_of(store, decoder_id)]


@router.get("/api/live/task/{task_id}/csv", responses={200: {"content": {"text/csv": {}}}})
def task_export(task_id: str, request: Request, store: StoreDep) -> Response:
    """A finished task's trials as CSV (one row per trial, then one per condition), from the
    running server or, after a restart, from the store."""
    task = report.stored_task(store, task_id)
    if task is None:
        bridge = getattr(request.app.state, "live", None)
        if bridge is None:
            raise ApiError(404, f"task {task_id!r}: no such task")
        try:
            task = report.record_task(store, bridge.task(task_id))
        except Refused as exc:
            raise ApiError(exc.status, str(exc)) from None
    if task.get("state") != "done":
        raise ApiError(409, f"task {task_id!r} is {task.get('state')}: its scores come when it "
                            "is done")
    return Response(task_csv(task), media_type="text/csv", headers={
        "Content-Disposition": f'attachment; filename="{_filename("task-" + task_id)}.csv"'})
