"""The viser 3D hand's address for the page (the app factory starts the viewer; it is served
through :mod:`.viewer_proxy` under ``/viewer/``, behind the sign-in)."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Request
from pydantic import BaseModel

from .viewer_proxy import viewer_path, viewer_upstream

router = APIRouter(tags=["live"])


class ViewerOut(BaseModel):
    url: str | None  # None: the server runs without a viewer (settings.viser_port = None)


@router.get("/api/viewer", response_model=ViewerOut)
def get_viewer(request: Request) -> dict[str, Any]:
    """The 3D hand viewer's address, for the page's iframe: ``/viewer/`` of the address this
    request came to (the same origin, port and sign-in as the page; viser itself listens on
    loopback only)."""
    if viewer_upstream(request.app) is None:
        return {"url": None}
    return {"url": viewer_path(request)}
