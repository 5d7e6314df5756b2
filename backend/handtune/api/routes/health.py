"""``GET /api/health``: liveness for probes without a token; the counts only with it."""

from __future__ import annotations

from fastapi import APIRouter, Request

from ... import __version__
from ..auth import presented_token, token_ok
from ..deps import StoreDep
from ..schemas import Health

router = APIRouter(tags=["health"])


@router.get("/api/health", response_model=Health, response_model_exclude_none=True)
async def health(request: Request, store: StoreDep) -> dict:
    """``{status, version}`` for anyone (a probe needs no token); with the token (header,
    ``?token=`` or cookie) also the ``sessions``, ``decoders`` and ``jobs_running`` counts,
    which say what the store holds and are nobody else's business."""
    out = {"status": "ok", "version": __version__}
    presented = presented_token(request.headers, request.query_params, request.cookies)
    if token_ok(request.app.state.settings.token, presented):
        out.update(store.counts())
    return out
