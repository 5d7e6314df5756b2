"""Request body size limits, enforced before anything parses a body.

Every request body is limited to ``json_max_bytes`` (2 MiB by default: a parameter set of 32
DOFs is 5 KB) except the two that carry files and check their own, larger limits while they
stream: uploads (``multipart/form-data``, ``settings.upload_max_bytes``) and decoder imports
(``POST /api/decoders/import``, 64 MiB). A declared ``Content-Length`` over the limit is
answered 413 at once; a body that goes over it while arriving is cut off with 413.
"""

from __future__ import annotations

import json
from collections.abc import Awaitable, Callable
from typing import Any

Scope = dict[str, Any]
Message = dict[str, Any]
ASGIApp = Callable[[Scope, Callable[[], Awaitable[Message]],
                    Callable[[Message], Awaitable[None]]], Awaitable[None]]

JSON_MAX_BYTES = 2 * 1024**2
OWN_LIMITS = (("POST", "/api/decoders/import"),)


class BodyLimit:
    """Pure ASGI middleware: 413 for a request body over ``max_bytes`` (see the module)."""

    def __init__(self, app: ASGIApp, max_bytes: int = JSON_MAX_BYTES):
        self.app = app
        self.max_bytes = max_bytes

    async def __call__(self, scope: Scope, receive: Callable[[], Awaitable[Message]],
                       send: Callable[[Message], Awaitable[None]]) -> None:
        if scope["type"] != "http" or self._exempt(scope):
            await self.app(scope, receive, send)
            return
        declared = _content_length(scope)
        if declared is not None and declared > self.max_bytes:
            await _too_large(send, f"body: {declared} bytes declared, more than the "
                                   f"{self.max_bytes} allowed for a request body")
            return
        received = 0
        refused = False

        async def limited() -> Message:
            nonlocal received, refused
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > self.max_bytes:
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
            await _too_large(send, f"body: more than the {self.max_bytes} bytes allowed for a "
                                   "request body")

    @staticmethod
    def _exempt(scope: Scope) -> bool:
        if (scope["method"], scope["path"]) in OWN_LIMITS:
            return True
        for name, value in scope["headers"]:
            if name == b"content-type":
                return value.split(b";", 1)[0].strip().lower() == b"multipart/form-data"
        return False


def _content_length(scope: Scope) -> int | None:
    for name, value in scope["headers"]:
        if name == b"content-length":
            text = value.decode("latin-1").strip()
            return int(text) if text.isascii() and text.isdigit() else None
    return None


async def _too_large(send: Callable[[Message], Awaitable[None]], detail: str) -> None:
    body = json.dumps({"error": "payload_too_large", "detail": detail}).encode()
    await send({"type": "http.response.start", "status": 413,
                "headers": [(b"content-type", b"application/json"),
                            (b"content-length", str(len(body)).encode()),
                            (b"connection", b"close")]})
    await send({"type": "http.response.body", "body": body})
