"""``GET /api/health``: liveness and counts; needs no token."""

from __future__ import annotations

from fastapi import APIRouter

from ... import __version__
from ..deps import StoreDep
from ..schemas import Health

router = APIRouter(tags=["health"])


@router.get("/api/health", response_model=Health)
async def health(store: StoreDep) -> dict:
    return {"status": "ok", "version": __version__, **store.counts()}
