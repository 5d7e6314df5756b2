"""Jobs: state, progress and result; server-sent events until the job ends."""

from __future__ import annotations

import asyncio
import json
from collections.abc import AsyncIterator
from typing import Annotated, Literal

import anyio
from fastapi import APIRouter, Query
from fastapi.responses import StreamingResponse

from ..deps import StoreDep
from ..schemas import Job

router = APIRouter(tags=["jobs"])

POLL_S = 0.1
KEEPALIVE_S = 15.0


@router.get("/api/jobs", response_model=list[Job])
def list_jobs(
    store: StoreDep,
    subject: Annotated[str | None, Query(max_length=64,
                                         description="a session or decoder id")] = None,
    kind: Annotated[Literal["train", "optimize", "frontier", "demo"] | None, Query()] = None,
    state: Annotated[Literal["queued", "running", "done", "failed"] | None, Query()] = None,
    limit: Annotated[int, Query(ge=1, le=1000)] = 100,
) -> list[dict]:
    """Newest first."""
    return store.list_jobs(subject=subject, kind=kind, state=state, limit=limit)


@router.get("/api/jobs/{job_id}", response_model=Job)
async def get_job(job_id: str, store: StoreDep) -> dict:
    return store.get_job(job_id)


@router.get("/api/jobs/{job_id}/events", response_class=StreamingResponse,
            responses={200: {"content": {"text/event-stream": {}},
                             "description": "progress events until the job ends"}})
async def job_events(job_id: str, store: StoreDep) -> StreamingResponse:
    """Server-sent events: ``event: progress`` with the job object whenever it changes, then
    one ``event: done`` or ``event: failed`` and the stream ends."""
    first = await anyio.to_thread.run_sync(store.get_job, job_id)  # 404 before streaming

    async def stream() -> AsyncIterator[str]:
        job, last, quiet = first, None, 0.0
        while True:
            snapshot = (job["state"], job["progress"], job["message"])
            ended = job["state"] in ("done", "failed")
            if snapshot != last or ended:
                event = job["state"] if ended else "progress"
                yield f"event: {event}\ndata: {json.dumps(job)}\n\n"
                last, quiet = snapshot, 0.0
            if ended:
                return
            await asyncio.sleep(POLL_S)
            quiet += POLL_S
            if quiet >= KEEPALIVE_S:
                yield ": keep-alive\n\n"
                quiet = 0.0
            job = await anyio.to_thread.run_sync(store.get_job, job_id)

    return StreamingResponse(stream(), media_type="text/event-stream",
                             headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"})
