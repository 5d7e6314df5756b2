"""The viser 3D hand: started in the lifespan on its own port, its address for the page."""

from __future__ import annotations

import logging
from typing import Any

from fastapi import APIRouter, FastAPI, Request
from pydantic import BaseModel

from ..settings import Settings

log = logging.getLogger(__name__)

router = APIRouter(tags=["live"])


class ViewerOut(BaseModel):
    url: str | None  # None: the server runs without a viewer (settings.viser_port = None)


class ViewerService:
    """Starts the viser server on exactly ``settings.host:settings.viser_port``: startup fails
    (the server does not come up) when that port cannot be bound."""

    def __init__(self, app: FastAPI, settings: Settings):
        self.app, self.settings = app, settings
        app.state.viewer = None

    def start(self) -> None:
        from ...viewer import Viewer

        port = self.settings.viser_port
        if port is None:
            return
        self.app.state.viewer = Viewer.start(self.settings.host, port)
        log.info("viser hand at %s", self.app.state.viewer.url)

    def stop(self) -> None:
        viewer, self.app.state.viewer = self.app.state.viewer, None
        if viewer is not None:
            viewer.stop()


def services(app: FastAPI, settings: Settings) -> list[Any]:
    return [ViewerService(app, settings)]


@router.get("/api/viewer", response_model=ViewerOut)
def get_viewer(request: Request) -> dict[str, Any]:
    """The 3D hand viewer's address, for the page's iframe: the host this request came to
    (so a browser on another machine, or through Docker's port mapping, reaches it) at the
    viewer's port."""
    viewer = getattr(request.app.state, "viewer", None)
    if viewer is None:
        return {"url": None}
    return {"url": str(request.url.replace(port=viewer.port, path="/", query="", fragment=""))}
