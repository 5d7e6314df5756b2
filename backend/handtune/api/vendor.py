"""The dashboard's static files: the page in ``frontend/`` and the vendored plotly.js bundle.

Nothing is fetched from the internet: plotly.js comes from the installed ``plotly`` wheel
(``plotly/package_data/plotly.min.js``), so the project's own install delivers the charting
library. The page loads it from ``/vendor/plotly.min.js``.
"""

from __future__ import annotations

import importlib.util
import logging
import os
from collections.abc import Callable
from http import HTTPStatus
from pathlib import Path
from typing import TYPE_CHECKING, Any

from starlette.requests import Request
from starlette.responses import FileResponse, HTMLResponse

if TYPE_CHECKING:  # pragma: no cover - typing only
    from fastapi import FastAPI

log = logging.getLogger(__name__)

#: Environment variable that points the app at another copy of ``frontend/`` (e.g. in Docker).
FRONTEND_ENV = "HANDTUNE_FRONTEND_DIR"
REPO_FRONTEND = Path(__file__).resolve().parents[3] / "frontend"


def plotly_js() -> Path:
    """Path of ``plotly.min.js`` inside the installed ``plotly`` package.

    Raises:
        FileNotFoundError: when plotly is not installed or its wheel lacks the bundle.
    """
    spec = importlib.util.find_spec("plotly")
    if spec is None or not spec.submodule_search_locations:
        raise FileNotFoundError("plotly is not installed: the dashboard needs its plotly.min.js")
    for location in spec.submodule_search_locations:
        bundle = Path(location) / "package_data" / "plotly.min.js"
        if bundle.is_file():
            return bundle
    raise FileNotFoundError(
        f"plotly.min.js not found under {list(spec.submodule_search_locations)}/package_data"
    )


DOCS_ASSETS = "/vendor/docs"  # the Swagger UI and ReDoc bundles, served from the wheel
_DOCS_FILES = {"swagger-ui-bundle.js": "text/javascript", "swagger-ui.css": "text/css",
               "redoc.standalone.js": "text/javascript", "favicon.png": "image/png"}


def docs_assets() -> Path:
    """The folder of the Swagger UI and ReDoc bundles inside the installed ``fastapi-offline``
    wheel (a maintained package that ships them: Swagger UI 5, which reads the OpenAPI 3.1
    FastAPI writes, and ReDoc).

    Raises:
        FileNotFoundError: when it is not installed.
    """
    spec = importlib.util.find_spec("fastapi_offline")
    if spec is None or not spec.submodule_search_locations:
        raise FileNotFoundError("fastapi-offline is not installed: /docs needs its Swagger UI")
    for location in spec.submodule_search_locations:
        folder = Path(location) / "static"
        if all((folder / name).is_file() for name in _DOCS_FILES):
            return folder
    raise FileNotFoundError(f"Swagger UI files not found under {spec.submodule_search_locations}")


def mount_docs(app: FastAPI) -> None:
    """``/docs`` (Swagger UI) and ``/redoc`` with every script, stylesheet and icon served by
    this server from :func:`docs_assets` at ``/vendor/docs/...``: the API reference works on
    a clinic network without internet. Open (no token), like ``/openapi.json``."""
    from fastapi.openapi.docs import (
        get_redoc_html,
        get_swagger_ui_html,
        get_swagger_ui_oauth2_redirect_html,
    )

    try:
        folder = docs_assets()
    except FileNotFoundError as exc:
        log.warning("API docs at /docs are off: %s", exc)
        return

    def asset(name: str, media_type: str) -> Callable[[], FileResponse]:
        def serve() -> FileResponse:
            return FileResponse(folder / name, media_type=media_type,
                                headers={"Cache-Control": "public, max-age=86400"})

        return serve

    for name, media_type in _DOCS_FILES.items():
        app.add_api_route(f"{DOCS_ASSETS}/{name}", asset(name, media_type), methods=["GET"],
                          include_in_schema=False)

    async def swagger(request: Request) -> HTMLResponse:
        root = request.scope.get("root_path", "")
        return get_swagger_ui_html(
            openapi_url=f"{root}{app.openapi_url}", title=f"{app.title} - API",
            swagger_js_url=f"{root}{DOCS_ASSETS}/swagger-ui-bundle.js",
            swagger_css_url=f"{root}{DOCS_ASSETS}/swagger-ui.css",
            swagger_favicon_url=f"{root}{DOCS_ASSETS}/favicon.png",
            oauth2_redirect_url=f"{root}{app.swagger_ui_oauth2_redirect_url}")

    async def redirect() -> HTMLResponse:
        return get_swagger_ui_oauth2_redirect_html()

    async def redoc(request: Request) -> HTMLResponse:
        root = request.scope.get("root_path", "")
        return get_redoc_html(openapi_url=f"{root}{app.openapi_url}",
                              title=f"{app.title} - ReDoc",
                              redoc_js_url=f"{root}{DOCS_ASSETS}/redoc.standalone.js",
                              redoc_favicon_url=f"{root}{DOCS_ASSETS}/favicon.png",
                              with_google_fonts=False)

    app.add_api_route("/docs", swagger, methods=["GET"], include_in_schema=False)
    if app.swagger_ui_oauth2_redirect_url:
        app.add_api_route(app.swagger_ui_oauth2_redirect_url, redirect, methods=["GET"],
                          include_in_schema=False)
    app.add_api_route("/redoc", redoc, methods=["GET"], include_in_schema=False)


def vendor_files() -> dict[str, Path]:
    """``{url path: file path}`` of every third-party file the page loads."""
    return {"/vendor/plotly.min.js": plotly_js()}


def frontend_dir() -> Path:
    """The ``frontend/`` directory (``$HANDTUNE_FRONTEND_DIR`` or the repository's own).

    Raises:
        FileNotFoundError: when it has no ``index.html``.
    """
    override = os.environ.get(FRONTEND_ENV)
    directory = Path(override) if override else REPO_FRONTEND
    if not (directory / "index.html").is_file():
        raise FileNotFoundError(
            f"dashboard not found: {directory}/index.html is missing (set {FRONTEND_ENV})"
        )
    return directory


def mount_dashboard(app: FastAPI, frontend: Path | None = None) -> None:
    """Serve ``/vendor/*`` and the page (``frontend``, default :func:`frontend_dir`) at ``/``.

    Call it after every API route is added: the static mount at ``/`` matches any path, so
    routes added after it are never reached. Each vendor route is a closure without
    parameters: a default argument would become a query parameter (``?path=/etc/passwd``).
    """
    from fastapi.responses import FileResponse
    from fastapi.staticfiles import StaticFiles

    def route(path: Path) -> Callable[[], FileResponse]:  # FastAPI must see no parameters
        def serve() -> FileResponse:
            return FileResponse(
                path,
                media_type="text/javascript",
                headers={"Cache-Control": "public, max-age=86400"},
            )

        return serve

    try:
        files = vendor_files()
    except FileNotFoundError as exc:  # the page still works, without charts
        log.warning("dashboard without charts: %s", exc)
        files = {}
    for url, path in files.items():
        app.add_api_route(url, route(path), methods=["GET"], include_in_schema=False)
    directory = frontend if frontend is not None else frontend_dir()
    app.mount("/", JsonErrors(StaticFiles(directory=directory, html=True)), name="dashboard")


class JsonErrors:
    """ASGI wrapper of the static files: an error they answer themselves in plain text (a
    ``Range`` that cannot be served: 400 or 416) becomes the API's ``{"error", "detail"}``."""

    def __init__(self, app: Any):
        self.app = app

    async def __call__(self, scope: dict, receive: Any, send: Any) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        held: dict[str, Any] = {}

        async def wrapped(message: dict) -> None:
            if message["type"] == "http.response.start":
                headers = dict(message.get("headers", []))
                plain = not headers.get(b"content-type", b"").startswith(b"application/json")
                if message["status"] >= 400 and plain:
                    held["status"] = message["status"]
                    held["body"] = b""
                    return
            elif message["type"] == "http.response.body" and "status" in held:
                held["body"] += message.get("body", b"")
                if message.get("more_body"):
                    return
                from .errors import error_response

                text = held["body"].decode("utf-8", "replace").strip()
                detail = f"{scope.get('path', '')}: {text or HTTPStatus(held['status']).phrase}"
                if held["status"] == 416:
                    detail += " (the Range header asks for bytes beyond the file)"
                await error_response(held["status"], detail)(scope, receive, send)
                return
            await send(message)

        await self.app(scope, receive, wrapped)
