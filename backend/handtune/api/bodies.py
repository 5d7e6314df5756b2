"""Request bodies: who may send one, and how large it may be, decided from the headers before
any byte of it is read (docs/security.md, "Request bodies"; issue 30).

:class:`BodyLimit` is pure ASGI middleware inside the token check (which has found the
principal, or refused with 401). For every HTTP request it looks the route up in the app's
own role table (:func:`.roles.route_roles`, read from the routes' dependencies) and

1. refuses a principal without the route's role at once, with the very 403 the route's
   dependency gives (FastAPI reads a body before it runs a route's dependencies);
2. holds the body to the route's limit, whatever its content type: an upload route (one that
   documents a ``multipart/form-data`` body: ``POST /api/sessions``)
   ``settings.upload_max_bytes`` plus the multipart framing, and the route itself streams it
   to disk under its own limits (:mod:`.upload`); the decoder import 64 MiB; every other body
   ``json_max_bytes`` (2 MiB). A declared ``Content-Length`` over the limit is answered 413 at
   once; a chunked body is counted as it arrives and cut off with 413 once it goes over.

A refusal before the body is read closes the connection when more than :data:`DRAIN_MAX`
bytes of body are announced (or a chunked body of unknown length), so that an unwanted body
costs the server neither memory nor the time to receive it; a small one is read and dropped
by the server, which keeps the connection.
"""

from __future__ import annotations

import json
import re
from collections.abc import Awaitable, Callable
from typing import Any

from starlette.requests import HTTPConnection
from starlette.routing import compile_path

from .access import principal_of

Scope = dict[str, Any]
Message = dict[str, Any]
ASGIApp = Callable[[Scope, Callable[[], Awaitable[Message]],
                    Callable[[Message], Awaitable[None]]], Awaitable[None]]

JSON_MAX_BYTES = 2 * 1024**2
IMPORT_MAX_BYTES = 64 * 1024**2  # a 720-channel decoder with every channel kept is ~15 MB
OWN_LIMITS = (("POST", "/api/decoders/import"),)  # their limit: IMPORT_MAX_BYTES
DRAIN_MAX = 64 * 1024  # a refused body up to this is read and dropped; a larger one: close
# Over an upload's own limit (upload.py: the file, 64 KiB of framing and 64 KiB of other
# fields): the server hands a body on in pieces of up to a few hundred KiB, and the route's
# precise limit must answer first.
FRAMING = 1024**2


class Rule:
    """What the gate knows of one route: its role (None: open) and its body limit."""

    __slots__ = ("allowed", "limit", "pattern", "role")

    def __init__(self, path: str, role: str | None, limit: int, allowed: str):
        self.pattern: re.Pattern[str] = compile_path(path)[0]
        self.role, self.limit, self.allowed = role, limit, allowed


def route_rules(app: Any, *, json_max: int, upload_max: int) -> dict[str, list[Rule]]:
    """``{method: [Rule, ...]}`` in routing order (the first match is the route Starlette
    takes), from :func:`.roles.route_roles` and the routes' documented bodies."""
    from .roles import route_roles

    uploads = {(method.upper(), path)
               for path, item in app.openapi().get("paths", {}).items()
               for method, operation in item.items() if isinstance(operation, dict)
               and "multipart/form-data" in operation.get("requestBody", {}).get("content", {})}
    rules: dict[str, list[Rule]] = {}
    for entry in route_roles(app):
        method, path = entry["method"], entry["path"]
        if method == "WEBSOCKET":
            continue
        if (method, path) in uploads:
            limit = upload_max + FRAMING
            allowed = (f"the {upload_max} bytes allowed for an upload "
                       f"(settings.upload_max_bytes) and {FRAMING} of multipart framing")
        elif (method, path) in OWN_LIMITS:
            limit = IMPORT_MAX_BYTES
            allowed = f"the {limit} bytes allowed for {method} {path}"
        else:
            limit = json_max
            allowed = f"the {limit} bytes allowed for a request body (settings.json_max_bytes)"
        rules.setdefault(method, []).append(Rule(path, entry["role"], limit, allowed))
    return rules


class BodyLimit:
    """Pure ASGI middleware: the route's role, then its body limit, before the body is read
    (see the module). ``max_bytes`` is the limit of every body but uploads and decoder
    imports; ``upload_max_bytes`` (default: the app's ``settings.upload_max_bytes``) that of
    uploads."""

    def __init__(self, app: ASGIApp, max_bytes: int = JSON_MAX_BYTES,
                 upload_max_bytes: int | None = None):
        self.app = app
        self.max_bytes = max_bytes
        self.upload_max_bytes = upload_max_bytes
        self._rules: dict[str, list[Rule]] | None = None

    def _rule(self, scope: Scope) -> Rule | None:
        if self._rules is None:  # once, at the first request: every router is included now
            app = scope["app"]
            upload_max = self.upload_max_bytes or app.state.settings.upload_max_bytes
            self._rules = route_rules(app, json_max=self.max_bytes, upload_max=upload_max)
        path = scope["path"]
        root = scope.get("root_path", "")
        if root and path.startswith(root):
            path = path[len(root):]
        for rule in self._rules.get(scope["method"], ()):
            if rule.pattern.match(path):
                return rule
        return None  # no route (404, 405) or not an API route: the app reads no body

    async def __call__(self, scope: Scope, receive: Callable[[], Awaitable[Message]],
                       send: Callable[[Message], Awaitable[None]]) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        rule = self._rule(scope)
        if rule is not None and rule.role is not None:
            principal = principal_of(scope)
            if principal is None or not principal.may(rule.role):
                await _refuse(scope, receive, send, rule.role)
                return
        if rule is not None:
            limit, allowed = rule.limit, rule.allowed
        else:
            limit, allowed = self.max_bytes, (f"the {self.max_bytes} bytes allowed for a "
                                              "request body (settings.json_max_bytes)")
        declared = content_length(scope)
        if declared is not None and declared > limit:
            await _too_large(send, f"content-length: {declared} bytes declared, more than "
                                   f"{allowed}")
            return
        received = 0
        refused = False

        async def limited() -> Message:
            nonlocal received, refused
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > limit:
                    refused = True
                    # The app sees the client leave; this middleware answers for it.
                    return {"type": "http.disconnect"}
            return message

        started = False

        async def guarded_send(message: Message) -> None:
            nonlocal started
            if refused and not started:
                return  # the app's answer to a cut-off body is replaced by the 413
            started = started or message["type"] == "http.response.start"
            await send(message)

        try:
            await self.app(scope, limited, guarded_send)
        except Exception:
            if not refused:
                raise
        if refused and not started:
            await _too_large(send, f"body: more than {allowed}; cut off after {received} "
                                   "bytes")


async def _refuse(scope: Scope, receive: Callable[[], Awaitable[Message]],
                  send: Callable[[Message], Awaitable[None]], role: str) -> None:
    """Answer with the route dependency's own 401/403 for a principal without ``role``."""
    from .errors import ApiError, error_response
    from .roles import require

    try:
        await require(role)(HTTPConnection(scope))
    except ApiError as exc:
        response = error_response(exc.status, exc.detail, exc.code, exc.headers)
        response.raw_headers.extend(unread_body_headers(scope))
        await response(scope, receive, send)
        return
    raise RuntimeError(f"{role!r}: refused by the body gate but let in by the route's own "
                       "dependency (handtune.api.roles)")


def content_length(scope: Scope) -> int | None:
    """The declared ``Content-Length`` (None: absent or not a number)."""
    for name, value in scope["headers"]:
        if name == b"content-length":
            text = value.decode("latin-1").strip()
            return int(text) if text.isascii() and text.isdigit() else None
    return None


def unread_body_headers(scope: Scope) -> list[tuple[bytes, bytes]]:
    """``[("connection", "close")]`` for an answer that leaves a body of more than
    :data:`DRAIN_MAX` bytes, or a chunked one, unread; else ``[]``."""
    declared = content_length(scope)
    if declared is not None:
        return [(b"connection", b"close")] if declared > DRAIN_MAX else []
    for name, value in scope["headers"]:
        if name == b"transfer-encoding" and b"chunked" in value.lower():
            return [(b"connection", b"close")]
    return []


async def _too_large(send: Callable[[Message], Awaitable[None]], detail: str) -> None:
    body = json.dumps({"error": "payload_too_large", "detail": detail}).encode()
    await send({"type": "http.response.start", "status": 413,
                "headers": [(b"content-type", b"application/json"),
                            (b"content-length", str(len(body)).encode()),
                            (b"connection", b"close")]})
    await send({"type": "http.response.body", "body": body})
