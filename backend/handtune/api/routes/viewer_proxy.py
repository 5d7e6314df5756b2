"""The 3D hand behind the same door (docs/security.md, "One port"): viser's page and its
WebSocket, proxied under ``/viewer/`` of the app's own origin, so that the same sign-in and
roles apply; viser itself listens on 127.0.0.1 only.

viser's client opens its WebSocket at its own address with ``http`` replaced by ``ws``, the
query dropped and a trailing ``/`` removed (viser ``client/src/App.tsx``,
``getDefaultServerFromUrl``): the page at ``/viewer/`` connects to ``/viewer``. The client
offers the subprotocol ``viser-v<version>``, which the server checks; it is passed through.
The router is mounted with ``require("viewer")``: every signed-in role may watch the hand
(nothing in the viewer reaches the hand).
"""

from __future__ import annotations

import contextlib
import logging
import time
from typing import Any
from urllib.parse import urlsplit

import httpx
from fastapi import APIRouter, Request, WebSocket
from fastapi.responses import RedirectResponse, Response, StreamingResponse
from starlette.background import BackgroundTask

from ...viewer.pace import pace_script
from ..errors import ApiError
from ..sockets import run_until_first_done

log = logging.getLogger(__name__)

router = APIRouter(include_in_schema=False)

PREFIX = "/viewer"
MAX_MESSAGE = 50 * 1024 * 1024  # viser's own limit for one message (viser to the browser)
# What a browser may send to viser, which runs in the live loop's process: every byte is
# unpacked there, under the loop's interpreter lock (issue 30: 1 MiB messages dropped 8-16
# ticks each). viser's client sends camera and GUI updates of a few hundred bytes, at most
# one a frame; nothing a viewer sends reaches the hand.
MAX_CLIENT_MESSAGE = 16 * 1024
CLIENT_BYTES_PER_S = 64 * 1024  # sustained, after a burst of CLIENT_BURST bytes
CLIENT_BURST = 256 * 1024
CLIENT_MESSAGES_PER_S = 120  # sustained, after a burst of as many
PASSED_HEADERS = ("content-type", "content-length", "content-encoding", "cache-control",
                  "etag", "last-modified")


def viewer_upstream(app: Any) -> tuple[str, int] | None:
    """``(host, port)`` of the viser server the live services started, None without one."""
    live = getattr(app.state, "live", None)
    service = getattr(live, "service", live)
    url = getattr(service, "viewer_url", None)
    if url is None:
        viewer = getattr(app.state, "viewer", None)  # an app that runs viser itself
        url = getattr(viewer, "url", None)
    if not url:
        return None
    parts = urlsplit(url)
    host = parts.hostname or "127.0.0.1"
    if host in ("localhost", "0.0.0.0", "::", ""):
        host = "127.0.0.1"
    return host, int(parts.port or 80)


def viewer_path(request: Request) -> str:
    """The proxied viewer's address as this request reached the server (``GET /api/viewer``)."""
    return str(request.url.replace(path=f"{PREFIX}/", query="", fragment=""))


@router.get(PREFIX)
async def viewer_root() -> RedirectResponse:
    return RedirectResponse(f"{PREFIX}/", status_code=307)


@router.api_route(PREFIX + "/{path:path}", methods=["GET", "HEAD"])
async def viewer_http(path: str, request: Request) -> Response:
    """viser's page and files, streamed as viser sends them (gzip included)."""
    upstream = viewer_upstream(request.app)
    if upstream is None:
        raise ApiError(503, f"{PREFIX}/: no 3D viewer runs (live services off or no viewer "
                            "port)")
    host, port = upstream
    client = httpx.AsyncClient(timeout=httpx.Timeout(30.0, connect=5.0))
    forwarded = {"accept-encoding": request.headers.get("accept-encoding", "identity")}
    try:
        answer = await client.send(
            client.build_request(request.method, f"http://{host}:{port}/{path}",
                                 headers=forwarded, params=request.query_params),
            stream=True)
    except httpx.HTTPError as exc:
        await client.aclose()
        raise ApiError(502, f"{PREFIX}/{path}: the 3D viewer does not answer ({exc})") from None
    headers = {k: v for k, v in answer.headers.items() if k.lower() in PASSED_HEADERS}
    headers.setdefault("cache-control", "no-store")
    headers["x-frame-options"] = "SAMEORIGIN"
    if path in ("", "index.html") and answer.status_code == 200:
        try:
            page = with_pace(await answer.aread())  # decoded: httpx undoes viser's gzip
        finally:
            await answer.aclose()
            await client.aclose()
        for name in ("content-encoding", "content-length", "etag"):
            headers.pop(name, None)
        return Response(page if request.method == "GET" else b"", status_code=200,
                        headers=headers, media_type="text/html")

    async def close() -> None:
        await answer.aclose()
        await client.aclose()

    return StreamingResponse(answer.aiter_raw(), status_code=answer.status_code,
                             headers=headers, background=BackgroundTask(close))


def with_pace(page: bytes) -> bytes:
    """viser's page with the viewer's pace script (:func:`handtune.viewer.pace.pace_script`: the
    hand's pace where WebGL is drawn in software) first in its ``<head>``."""
    head = page.lower().find(b"<head>")
    at = head + len(b"<head>") if head >= 0 else 0
    return page[:at] + b"<script>" + pace_script() + b"</script>" + page[at:]


class ClientBudget:
    """What one viewer connection may send to viser: messages of at most
    :data:`MAX_CLIENT_MESSAGE` bytes, and token buckets of bytes and messages per second."""

    def __init__(self, clock: Any = time.monotonic):
        self.clock = clock
        self.bytes, self.messages = float(CLIENT_BURST), float(CLIENT_MESSAGES_PER_S)
        self.at = clock()

    def refuse(self, size: int) -> tuple[int, str] | None:
        """(close code, reason) when a message of ``size`` bytes is over the budget."""
        if size > MAX_CLIENT_MESSAGE:
            return 1009, f"a viewer message of {size} bytes; at most {MAX_CLIENT_MESSAGE}"
        now = self.clock()
        elapsed, self.at = now - self.at, now
        self.bytes = min(CLIENT_BURST, self.bytes + elapsed * CLIENT_BYTES_PER_S) - size
        self.messages = min(CLIENT_MESSAGES_PER_S,
                            self.messages + elapsed * CLIENT_MESSAGES_PER_S) - 1
        if self.bytes < 0 or self.messages < 0:
            return 1008, (f"a viewer sent more than {CLIENT_BYTES_PER_S // 1024} KiB or "
                          f"{CLIENT_MESSAGES_PER_S} messages a second")
        return None


@router.websocket(PREFIX)
@router.websocket(PREFIX + "/")
async def viewer_ws(websocket: WebSocket) -> None:
    """viser's WebSocket, both ways, message by message."""
    import websockets
    from websockets.asyncio.client import connect

    upstream = viewer_upstream(websocket.app)
    if upstream is None:
        await websocket.close(code=1013, reason="no 3D viewer runs")
        return
    host, port = upstream
    offered = list(websocket.scope.get("subprotocols") or [])
    try:
        viser = await connect(
            f"ws://{host}:{port}/", subprotocols=offered or None, max_size=MAX_MESSAGE,
            compression=None, open_timeout=10)
    except (OSError, websockets.exceptions.WebSocketException, TimeoutError) as exc:
        log.warning("viewer proxy: cannot reach viser at %s:%s: %s", host, port, exc)
        await websocket.close(code=1011, reason="the 3D viewer does not answer")
        return
    await websocket.accept(subprotocol=viser.subprotocol)

    async def to_browser() -> None:
        async for message in viser:
            if isinstance(message, bytes):
                await websocket.send_bytes(message)
            else:
                await websocket.send_text(message)

    budget = ClientBudget()

    async def to_viser() -> None:
        while True:
            message = await websocket.receive()
            if message["type"] == "websocket.disconnect":
                return
            data = message.get("bytes")
            payload = data if data is not None else message.get("text", "")
            size = len(payload) if isinstance(payload, bytes) else len(payload.encode())
            refusal = budget.refuse(size)
            if refusal is not None:  # closed here: nothing of it reaches the live process
                code, reason = refusal
                log.warning("viewer proxy: closed a viewer's connection: %s", reason)
                await websocket.close(code=code, reason=reason)
                return
            await viser.send(payload)

    try:
        await run_until_first_done(to_browser(), to_viser())
    finally:
        await viser.close()
        with contextlib.suppress(Exception):
            await websocket.close()
