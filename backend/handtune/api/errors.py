"""Every error answer is JSON ``{"error": "<code>", "detail": "<what and where>"}``."""

from __future__ import annotations

import errno
import logging
import re
import sqlite3
from collections.abc import Sequence
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

from ..errors import Refused
from ..params import ParamsError
from ..session import SessionError, TooLarge
from ..store import Busy, NotFound, StaleVersion
from .text import is_json

log = logging.getLogger(__name__)

CODES = {
    400: "bad_request",
    401: "unauthorized",
    403: "forbidden",
    404: "not_found",
    405: "method_not_allowed",
    406: "not_acceptable",
    408: "request_timeout",
    409: "conflict",
    411: "length_required",
    412: "precondition_failed",
    413: "payload_too_large",
    415: "unsupported_media_type",
    422: "invalid",
    423: "locked",
    428: "precondition_required",
    429: "too_many_requests",
    500: "internal_error",
    502: "bad_gateway",
    503: "unavailable",
    507: "insufficient_storage",
}

ERROR_SCHEMA = {
    "type": "object",
    "properties": {"error": {"type": "string"}, "detail": {"type": "string"}},
    "required": ["error", "detail"],
}


class ApiError(Exception):
    """Raised by routes: becomes ``status`` with ``{"error": code, "detail": detail}``."""

    def __init__(self, status: int, detail: str, code: str | None = None,
                 headers: dict[str, str] | None = None):
        super().__init__(detail)
        self.status, self.detail = status, detail
        self.code = code or CODES.get(status, "error")
        self.headers = headers


def out_of_space(exc: BaseException) -> bool:
    """Whether ``exc`` says the disk (or quota) is full: ``ENOSPC``/``EDQUOT`` from a write,
    or SQLite's "database or disk is full"."""
    if isinstance(exc, OSError):
        return exc.errno in (errno.ENOSPC, errno.EDQUOT)
    return isinstance(exc, sqlite3.OperationalError) and "disk is full" in str(exc)


def storage_full(exc: BaseException, where: str = "server") -> ApiError:
    """507: the server is out of disk space (never the client's fault)."""
    why = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
    return ApiError(507, f"{where}: the server is out of disk space ({why}); nothing was "
                         "stored. Free space on the server's data disk and try again.")


def error_response(status: int, detail: str, code: str | None = None,
                   headers: dict[str, str] | None = None) -> JSONResponse:
    return JSONResponse(
        {"error": code or CODES.get(status, "error"), "detail": detail},
        status_code=status, headers=headers,
    )


def field_path(loc: Sequence[Any]) -> str:
    """``("body", "dofs", 0, "threshold", "pos")`` -> ``"dofs[0].threshold.pos"``; a query or
    path parameter is named ``"query max_points"``."""
    parts = list(loc)
    prefix = ""
    if parts and parts[0] in ("query", "path", "header", "cookie"):
        prefix = f"{parts.pop(0)} "
    elif parts and parts[0] == "body":
        parts.pop(0)
    out = ""
    for part in parts:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += f".{part}" if out else str(part)
    return prefix + (out or "body")


def _validation_detail(exc: RequestValidationError) -> str:
    messages = []
    for error in exc.errors():
        message = str(error.get("msg", "invalid"))
        message = message.removeprefix("Value error, ")
        loc = error.get("loc", ())
        if error.get("type") == "json_invalid":
            ctx = error.get("ctx", {}) or {}
            where = f" at character {loc[1]}" if len(loc) > 1 else ""
            message = f"not valid JSON ({ctx.get('error', 'parse error')}){where}"
            loc = ("body",)
        messages.append(f"{field_path(loc)}: {message}")
    return "; ".join(messages) or "invalid request"


def allowed_methods(request: Request) -> list[str]:
    """Every method the API documents at this request's path (for ``Allow``)."""
    app = request.app
    table = getattr(app.state, "allowed_methods", None)
    if table is None:
        table = []
        for template, item in app.openapi().get("paths", {}).items():
            pattern = re.sub(r"\\\{[^}]+\\\}", "[^/]+", re.escape(template))
            methods = sorted(m.upper() for m in item if m.lower() in _METHODS)
            table.append((re.compile(f"^{pattern}$"), template.count("{"), methods))
        app.state.allowed_methods = table
    path = request.url.path
    matches = [(n, methods) for pattern, n, methods in table if pattern.match(path)]
    if not matches:
        return []
    # A literal segment wins over a parameter (/api/sessions/simulate is not a session id).
    fewest = min(n for n, _ in matches)
    return sorted({m for n, methods in matches if n == fewest for m in methods})


_METHODS = {"get", "put", "post", "delete", "patch", "head", "options", "trace"}


def install_handlers(app: FastAPI) -> None:
    @app.exception_handler(ApiError)
    async def _api_error(request: Request, exc: ApiError) -> JSONResponse:
        return error_response(exc.status, exc.detail, exc.code, exc.headers)

    @app.exception_handler(StarletteHTTPException)
    async def _http_error(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        detail = exc.detail if isinstance(exc.detail, str) else str(exc.detail)
        if exc.status_code == 404 and detail == "Not Found":
            detail = f"{request.url.path}: no such resource"
        if exc.status_code == 400 and detail == "There was an error parsing the body":
            detail = ("body: could not be parsed (JSON must be UTF-8 text; a form must be "
                      "well-formed)")
        headers = getattr(exc, "headers", None)
        if exc.status_code == 405:
            allowed = allowed_methods(request)
            if not allowed:  # e.g. the static mount refusing a PUT: no such API resource
                return error_response(404, f"{request.url.path}: no such resource")
            detail = (f"{request.method} {request.url.path}: method not allowed "
                      f"(allowed: {', '.join(allowed)})")
            headers = {**(headers or {}), "Allow": ", ".join(allowed)}
        return error_response(exc.status_code, detail, headers=headers)

    @app.exception_handler(RequestValidationError)
    async def _invalid(request: Request, exc: RequestValidationError) -> JSONResponse:
        # FastAPI reads a body as JSON only when it is declared so; any other type reaches
        # the model as raw bytes and fails as "not a dictionary": say what is really wrong.
        content_type = request.headers.get("content-type", "")
        body_errors = [e for e in exc.errors() if tuple(e.get("loc", ()))[:1] == ("body",)]
        if body_errors and content_type and not is_json(content_type):
            return error_response(415, f"content-type: expected application/json, got "
                                       f"{content_type}")
        return error_response(422, _validation_detail(exc))

    @app.exception_handler(Refused)
    async def _refused(request: Request, exc: Refused) -> JSONResponse:
        return error_response(exc.status, str(exc))

    @app.exception_handler(NotFound)
    async def _not_found(request: Request, exc: NotFound) -> JSONResponse:
        return error_response(404, str(exc))

    @app.exception_handler(Busy)
    async def _busy(request: Request, exc: Busy) -> JSONResponse:
        return error_response(409, str(exc))

    @app.exception_handler(StaleVersion)
    async def _stale(request: Request, exc: StaleVersion) -> JSONResponse:
        return error_response(412, str(exc), headers={"ETag": f'"{exc.current}"'})

    @app.exception_handler(ParamsError)
    async def _params(request: Request, exc: ParamsError) -> JSONResponse:
        return error_response(422, str(exc))

    @app.exception_handler(TooLarge)
    async def _too_large(request: Request, exc: TooLarge) -> JSONResponse:
        return error_response(413, str(exc))

    @app.exception_handler(OSError)
    async def _os_error(request: Request, exc: OSError) -> JSONResponse:
        if out_of_space(exc):
            log.error("%s %s: out of disk space: %s", request.method, request.url.path, exc)
            error = storage_full(exc, f"{request.method} {request.url.path}")
            return error_response(error.status, error.detail)
        return _internal_response(request, exc)

    @app.exception_handler(sqlite3.OperationalError)
    async def _sqlite_error(request: Request, exc: sqlite3.OperationalError) -> JSONResponse:
        if out_of_space(exc):
            log.error("%s %s: database full: %s", request.method, request.url.path, exc)
            error = storage_full(exc, f"{request.method} {request.url.path}")
            return error_response(error.status, error.detail)
        if "database is locked" in str(exc):  # another process held the write lock too long
            return error_response(503, f"{request.method} {request.url.path}: the store is busy "
                                       "(another process holds its write lock); try again",
                                  headers={"Retry-After": "1"})
        return _internal_response(request, exc)

    @app.exception_handler(SessionError)
    async def _session(request: Request, exc: SessionError) -> JSONResponse:
        return error_response(422, str(exc))

    def _internal_response(request: Request, exc: Exception) -> JSONResponse:
        log.error("unhandled error in %s %s", request.method, request.url.path, exc_info=exc)
        return error_response(
            500, f"{request.method} {request.url.path}: {type(exc).__name__}: {exc}"
        )

    @app.exception_handler(Exception)
    async def _internal(request: Request, exc: Exception) -> JSONResponse:
        log.exception("unhandled error in %s %s", request.method, request.url.path)
        return error_response(
            500, f"{request.method} {request.url.path}: {type(exc).__name__}: {exc}"
        )
