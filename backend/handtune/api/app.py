"""The app factory: store, job pool and live services in the lifespan; routers per resource;
JSON errors; token access; the static dashboard at ``/``."""

from __future__ import annotations

import contextlib
import dataclasses
import gc
import logging
from collections.abc import AsyncIterator
from typing import TYPE_CHECKING, Any

from fastapi import Depends, FastAPI
from pydantic import BaseModel

from .. import __version__, services
from ..live import LiveBridge, LiveService
from ..store import Store
from . import vendor, work
from .auth import TokenMiddleware, load_or_create_token
from .deps import bearer
from .errors import install_handlers
from .jobs import JobRunner
from .routes import (
    audit,
    decoders,
    evaluation,
    health,
    jobs,
    limits,
    live,
    params,
    sessions,
    viewer,
)
from .settings import Settings

if TYPE_CHECKING:
    from ..viewer import Viewer

log = logging.getLogger(__name__)

DESCRIPTION = """
REST API of the handtune tuning dashboard: training sessions, decoders, versioned per-DOF
parameters with an audit trail, background jobs. Every request except `/api/health` needs the
token: `Authorization: Bearer <token>` (or the cookie set by opening the page with `?token=`).
Errors are `{"error": "<code>", "detail": "<what and where>"}`.
"""


class ErrorOut(BaseModel):
    error: str
    detail: str


ERROR_RESPONSES: dict[int | str, dict[str, Any]] = {
    "4XX": {"model": ErrorOut, "description": "the request is wrong; `detail` says how"},
    "5XX": {"model": ErrorOut, "description": "server error"},
}


def _start_demo(store: Store, runner: JobRunner) -> None:
    """First start with ``demo``: simulate a participant and train a decoder (one job)."""
    if store.counts()["sessions"] or store.list_jobs(kind="demo", state="running", limit=1):
        return
    job = store.create_job("demo", None, {"preset": "amputee-emg", "seed": 0})
    out = store.tmp_path(".npz")

    def on_done(value: dict[str, Any]) -> None:
        try:
            session = store.add_session(out, value["summary"], original_name=None, source="demo")
        finally:
            out.unlink(missing_ok=True)
        row = services.store_trained(store, value, session_id=session["id"], actor="demo")
        store.finish_job(job["id"], {"session": session["id"], "decoder": row["id"]})

    runner.submit(job["id"], work.demo, str(out), on_done=on_done)


def create_app(settings: Settings | None = None) -> FastAPI:
    """The handtune server. The store opens and the job pool starts in the lifespan (run the
    app with uvicorn, or ``with TestClient(app):`` in tests)."""
    settings = settings or Settings()
    if settings.token is None:
        settings = dataclasses.replace(settings, token=load_or_create_token(settings.data_dir))
    assert settings.token is not None

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        # Wired here, explicitly: the store, the job pool, then (with ``live``) the viser hand
        # and the live loop's bridge to the store; stopped in reverse (the hand rests first).
        store = Store(settings.data_dir)
        runner = JobRunner(store, workers=settings.job_workers, executor=settings.job_executor,
                           quick_workers=settings.quick_workers)
        viewer: Viewer | None = None
        bridge: LiveBridge | None = None
        app.state.store, app.state.jobs = store, runner
        app.state.viewer, app.state.live = None, None
        try:
            runner.start()
            if settings.live:
                if settings.viser_port is not None:
                    from ..viewer import Viewer  # viser is loaded only when it is shown

                    viewer = Viewer.start(settings.host, settings.viser_port)
                    log.info("viser hand at %s", viewer.url)
                bridge = LiveBridge(LiveService(viewer), store)
                bridge.start()
            app.state.viewer, app.state.live = viewer, bridge
            if settings.demo:
                _start_demo(store, runner)
            # Everything imported and built so far lives as long as the server: keep it out of
            # the cyclic collector's full passes, which otherwise pause requests for ~10 ms.
            gc.freeze()
            yield
        finally:
            app.state.viewer, app.state.live = None, None
            for part in (bridge, viewer):
                if part is not None:
                    try:
                        part.stop()
                    except Exception:
                        log.exception("%r did not stop cleanly", part)
            runner.stop()
            store.close()

    app = FastAPI(title="handtune", version=__version__, description=DESCRIPTION,
                  lifespan=lifespan, responses=ERROR_RESPONSES)
    app.state.settings = settings
    install_handlers(app)
    app.include_router(health.router)
    secured = [Depends(bearer)]
    # params first: the router is scanned in order, and a slider's PATCH is the hot path.
    for module in (params, jobs, sessions, decoders, evaluation, audit, limits, live, viewer):
        app.include_router(module.router, dependencies=secured)
    frontend = settings.frontend_dir
    if frontend is not None and (frontend / "index.html").is_file():
        vendor.mount_dashboard(app, frontend)  # last: the static mount matches every path
    app.add_middleware(TokenMiddleware, token=settings.token)
    return app
