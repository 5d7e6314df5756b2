"""The app factory: store, job pool and live services in the lifespan; routers per resource
with the role each needs (docs/security.md, "Roles"); JSON errors; accounts and tokens; the
static dashboard at ``/`` and the proxied 3D hand at ``/viewer/``."""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import gc
import logging
from collections.abc import AsyncIterator
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import anyio
from fastapi import Depends, FastAPI
from pydantic import BaseModel

from .. import __version__, services
from ..live import LiveBridge
from ..live.process import LiveProcess
from ..store import Store
from . import vendor, work
from .access import AccessControl
from .auth import TokenMiddleware, load_or_create_token
from .bodies import BodyLimit
from .deps import bearer
from .errors import install_handlers
from .firststart import ensure_admin
from .jobs import JobRunner
from .ratelimit import LoginLimiter
from .roles import by_method, require
from .routes import (
    audit,
    auth,
    decoders,
    evaluation,
    exports,
    health,
    jobs,
    limits,
    live,
    params,
    preview,
    recordings,
    report,
    sessions,
    signals,
    users,
    viewer,
    viewer_proxy,
)
from .settings import Settings

log = logging.getLogger(__name__)

DESCRIPTION = """
REST API of the handtune tuning dashboard: training sessions, decoders, versioned per-DOF
parameters with an audit trail, background jobs. Every request except `/api/health` and
`/api/auth/login` names an account: `Authorization: Bearer <token>` (an API token; the one
`handtune serve` prints is admin's), or the session cookie of a browser signed in with
`POST /api/auth/login` or the printed `?token=` address. Roles: `viewer` reads, `clinician`
changes everything but accounts, `admin` also manages accounts (each endpoint's role is in
docs/api.md). Errors are `{"error": "<code>", "detail": "<what and where>"}`.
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


async def _maintain(access: AccessControl, period_s: float = 1.0) -> None:
    """Every second: reload accounts another process changed, time idle sessions out."""
    while True:
        await asyncio.sleep(period_s)
        try:
            await anyio.to_thread.run_sync(access.maintain)
        except Exception:
            log.exception("account maintenance failed")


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
        store = Store(settings.data_dir, audit_key_file=settings.audit_key_file)
        store.jobs.max_unfinished = settings.max_queued_jobs  # one more job: 429
        runner = JobRunner(store, workers=settings.job_workers, executor=settings.job_executor,
                           quick_workers=settings.quick_workers,
                           max_quick_calls=settings.max_quick_calls)
        bridge: LiveBridge | None = None
        app.state.store, app.state.jobs = store, runner
        app.state.live = None
        # POST /api/live/stop runs here, never in the shared thread pool that long requests fill
        app.state.stop_lane = ThreadPoolExecutor(max_workers=4, thread_name_prefix="handtune-stop")
        maintenance: asyncio.Task | None = None
        try:
            # Accounts first: the first start's admin owns the printed token.
            token = ensure_admin(store.users, settings.token, settings.data_dir)
            if token != settings.token:
                app.state.settings = dataclasses.replace(settings, token=token)
            access = AccessControl(store.users, idle_s=settings.session_idle_s,
                                   max_s=settings.session_max_s)
            access.load()
            app.state.access = access
            maintenance = asyncio.create_task(_maintain(access))
            runner.start()
            if settings.live:
                # The loop and the viser hand run in a process of their own: no request can
                # hold the interpreter lock the 30 Hz loop needs.
                # viser listens on loopback only: browsers reach it through /viewer/, behind
                # the sign-in (docs/security.md, "One port").
                process = LiveProcess(viewer_host="127.0.0.1", viewer_port=settings.viser_port)
                await anyio.to_thread.run_sync(process.start)
                if process.viewer_url is not None:
                    log.info("viser hand at %s", process.viewer_url)
                bridge = LiveBridge(process, store)
                bridge.start()
            app.state.live = bridge
            if settings.demo:
                _start_demo(store, runner)
            # Everything imported and built so far lives as long as the server: keep it out of
            # the cyclic collector's full passes, which otherwise pause requests for ~10 ms.
            gc.freeze()
            yield
        finally:
            if maintenance is not None:
                maintenance.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await maintenance
                app.state.access.persist()
            app.state.access = None
            app.state.live = None
            if bridge is not None:
                try:
                    bridge.stop()  # the hand ramps to rest, the live process ends
                except Exception:
                    log.exception("the live process did not stop cleanly")
            app.state.stop_lane.shutdown(wait=True)  # a stop's audit row still on its way
            runner.stop()
            store.close()

    # /docs and /redoc are served below from local files (no CDN): docs_url=None here.
    app = FastAPI(title="handtune", version=__version__, description=DESCRIPTION,
                  lifespan=lifespan, responses=ERROR_RESPONSES, docs_url=None, redoc_url=None)
    app.state.settings = settings
    app.state.uploads = 0  # uploads in progress (settings.max_uploads)
    app.state.access = None
    app.state.login_limiter = LoginLimiter(settings.login_failures_per_user,
                                           settings.login_failures_per_address,
                                           settings.login_window_s)
    install_handlers(app)
    vendor.mount_docs(app)
    app.include_router(health.router)
    # viewer: GET (and the live WebSocket); clinician: every change, job, upload, live start.
    secured = [Depends(bearer), Depends(by_method(read="viewer", write="clinician"))]
    # params first: the router is scanned in order, and a slider's PATCH is the hot path.
    for module in (params, preview, jobs, sessions, decoders, evaluation, audit, limits, live,
                   viewer, report, signals, recordings, exports):
        app.include_router(module.router, dependencies=secured)
    app.include_router(recordings.pages)  # /patient: a static page, its data behind sign-in
    app.include_router(auth.router, dependencies=[Depends(bearer)])  # one's own account
    app.include_router(users.router, dependencies=[Depends(bearer), Depends(require("admin"))])
    app.include_router(viewer_proxy.router, dependencies=[Depends(require("viewer"))])
    frontend = settings.frontend_dir
    if frontend is not None and (frontend / "index.html").is_file():
        vendor.mount_dashboard(app, frontend)  # last: the static mount matches every path
    app.add_middleware(BodyLimit, max_bytes=settings.json_max_bytes)  # inside the token check
    app.add_middleware(TokenMiddleware, token=settings.token)
    return app
