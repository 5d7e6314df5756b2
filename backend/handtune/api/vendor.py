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
from pathlib import Path
from typing import TYPE_CHECKING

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
    app.mount("/", StaticFiles(directory=directory, html=True), name="dashboard")
