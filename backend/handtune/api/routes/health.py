"""``GET /api/health``: liveness for probes without a token; the counts only with it."""

from __future__ import annotations

from fastapi import APIRouter, Request

from ... import __version__
from ..access import principal_of
from ..deps import StoreDep
from ..schemas import Health

router = APIRouter(tags=["health"])


@router.get("/api/health", response_model=Health, response_model_exclude_none=True)
async def health(request: Request, store: StoreDep) -> dict:
    """``{status, version}`` for anyone (a probe needs no token); signed in (a token in the
    header, ``?token=`` or cookie, or a session) also the ``sessions``, ``decoders`` and
    ``jobs_running`` counts, which say what the store holds and are nobody else's business."""
    out = {"status": "ok", "version": __version__}
    state = store.seals.state  # the audit trail, verified at start: for probes too
    if state is not None and not state["ok"]:
        out["audit"] = state["state"]  # "locked"; absent while the trail verifies
    if principal_of(request.scope) is not None:
        out.update(store.counts())
    return out
