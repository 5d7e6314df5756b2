"""The viser 3D hand's address for the page (the app factory starts the viewer)."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Request
from pydantic import BaseModel

router = APIRouter(tags=["live"])


class ViewerOut(BaseModel):
    url: str | None  # None: the server runs without a viewer (settings.viser_port = None)


@router.get("/api/viewer", response_model=ViewerOut)
def get_viewer(request: Request) -> dict[str, Any]:
    """The 3D hand viewer's address, for the page's iframe: the host this request came to
    (so a browser on another machine, or through Docker's port mapping, reaches it) at the
    viewer's port."""
    viewer = getattr(request.app.state, "viewer", None)
    if viewer is None:
        return {"url": None}
    return {"url": str(request.url.replace(port=viewer.port, path="/", query="", fragment=""))}
