"""The app factory: store, job pool and live services in the lifespan; routers per resource;
JSON errors; token access; the static dashboard at ``/``."""

from __future__ import annotations

import contextlib
import dataclasses
import gc
import importlib
import inspect
import logging
from collections.abc import AsyncIterator
from typing import Any, Protocol

from fastapi import Depends, FastAPI
from pydantic import BaseModel

from .. import __version__
from ..store import Store, params_from_dicts
from . import vendor, work
from .auth import TokenMiddleware, load_or_create_token
from .deps import bearer
from .errors import install_handlers
from .jobs import JobRunner
from .routes import audit, decoders, evaluation, health, jobs, params, sessions
from .settings import Settings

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


class Service(Protocol):
    """A long-running part of the server (the viser viewer, the live loop): started after
    the store and the job pool, stopped before them. ``start``/``stop`` may be coroutines."""

    def start(self) -> Any: ...

    def stop(self) -> Any: ...


def _optional_router(name: str) -> Any:
    """``handtune.api.routes.<name>`` if that module exists (the live helper's)."""
    try:
        return importlib.import_module(f"{__package__}.routes.{name}")
    except ModuleNotFoundError as exc:
        if exc.name == f"{__package__}.routes.{name}":
            return None
        raise


def _services(app: FastAPI, settings: Settings) -> list[Service]:
    """The live services. Hook for the live helper: a module ``api/routes/live.py`` (or
    ``viewer.py``) that defines ``services(app, settings) -> list[Service]`` has them started
    here when ``settings.live``; they find the store as ``app.state.store`` and subscribe
    to parameter changes with ``app.state.param_listeners.append(fn)``."""
    if not settings.live:
        return []
    out: list[Service] = []
    for name in ("viewer", "live"):
        module = _optional_router(name)
        if module is not None and hasattr(module, "services"):
            out.extend(module.services(app, settings))
    return out


async def _call(result: Any) -> None:
    if inspect.isawaitable(result):
        await result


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
        params = params_from_dicts(1, value["params"], value["info"]["dof_names"])
        row = store.add_decoder(None, value["info"], session_id=session["id"], params=params,
                                actor="demo", document=value["document"])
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
        store = Store(settings.data_dir)
        runner = JobRunner(store, workers=settings.job_workers, executor=settings.job_executor,
                           quick_workers=settings.quick_workers)
        app.state.store = store
        app.state.jobs = runner
        app.state.param_listeners = store.param_listeners
        started: list[Service] = []
        try:
            runner.start()
            app.state.services = _services(app, settings)
            for service in app.state.services:
                await _call(service.start())
                started.append(service)
            if settings.demo:
                _start_demo(store, runner)
            # Everything imported and built so far lives as long as the server: keep it out of
            # the cyclic collector's full passes, which otherwise pause requests for ~10 ms.
            gc.freeze()
            yield
        finally:
            for service in reversed(started):
                try:
                    await _call(service.stop())
                except Exception:
                    log.exception("service %r did not stop cleanly", service)
            runner.stop()
            store.close()

    app = FastAPI(title="handtune", version=__version__, description=DESCRIPTION,
                  lifespan=lifespan, responses=ERROR_RESPONSES)
    app.state.settings = settings
    install_handlers(app)
    app.include_router(health.router)
    secured = [Depends(bearer)]
    # params first: the router is scanned in order, and a slider's PATCH is the hot path.
    for module in (params, jobs, sessions, decoders, evaluation, audit):
        app.include_router(module.router, dependencies=secured)
    for name in ("live", "viewer"):
        module = _optional_router(name)
        if module is not None and hasattr(module, "router"):
            app.include_router(module.router, dependencies=secured)
    frontend = settings.frontend_dir
    if frontend is not None and (frontend / "index.html").is_file():
        vendor.mount_dashboard(app, frontend)  # last: the static mount matches every path
    app.add_middleware(TokenMiddleware, token=settings.token)
    return app
