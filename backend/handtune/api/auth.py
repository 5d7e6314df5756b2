"""Access token, Jupyter style: made on first start, kept in ``data_dir/token`` (mode 0600),
printed with the URL by ``handtune serve``.

A request is let in with ``Authorization: Bearer <token>``, with the ``handtune_token``
cookie, or with ``?token=<token>``; the query form also sets that cookie (HttpOnly,
SameSite=Strict) so that the page's own API calls carry it. A page address with ``?token=``
is redirected to the same address without it, so the token does not stay in the address bar.

SameSite ignores ports: a page served from another port of the same host (another local
app) is "same-site", so the browser sends it our cookie. A state-changing request (POST,
PUT, PATCH, DELETE) or a WebSocket authenticated by the cookie alone must therefore come
from our own origin, else 403 (WebSocket: close 4403): the browser says so with
``Sec-Fetch-Site: same-origin`` (a header page scripts cannot set), or its ``Origin`` names
our host and port (the ``Host`` header, or ``X-Forwarded-Host`` behind a reverse proxy).
The scheme is not compared: behind a proxy that ends TLS the page is ``https`` while the
server sees ``http``, and one host and port serve one scheme anyway. Requests with the
bearer header or ``?token=`` are exempt (a script, not a browser).
"""

from __future__ import annotations

import os
import secrets
from collections.abc import Mapping
from pathlib import Path
from urllib.parse import urlencode

from starlette.datastructures import URL
from starlette.responses import RedirectResponse
from starlette.types import ASGIApp, Receive, Scope, Send

from .errors import error_response

COOKIE = "handtune_token"
TOKEN_FILE = "token"
# Paths open without a token: health for probes, the API docs, and the static page itself
# (it holds no data; its API calls need the token, through the cookie).
PUBLIC_API = ("/api/health",)
PUBLIC_EXACT = ("/docs", "/redoc", "/openapi.json", "/docs/oauth2-redirect")


def load_or_create_token(data_dir: Path) -> str:
    """The token in ``data_dir/token``, made (``secrets.token_urlsafe(32)``, mode 0600) when
    absent."""
    path = Path(data_dir) / TOKEN_FILE
    try:
        token = path.read_text().strip()
        if token:
            return token
    except FileNotFoundError:
        pass
    path.parent.mkdir(parents=True, exist_ok=True)
    token = secrets.token_urlsafe(32)
    tmp = path.with_name(f".{TOKEN_FILE}.{secrets.token_hex(4)}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(token + "\n")
    try:
        os.link(tmp, path)  # never replace a token another server made meanwhile
    except FileExistsError:
        pass
    finally:
        tmp.unlink(missing_ok=True)
    return path.read_text().strip()


def presented_token(headers: Mapping[str, str], query: Mapping[str, str],
                    cookies: Mapping[str, str]) -> str | None:
    """The token a request carries: bearer header, then ``?token=``, then the cookie."""
    auth = headers.get("authorization", "")
    scheme, _, value = auth.partition(" ")
    if scheme.lower() == "bearer" and value.strip():
        return value.strip()
    if query.get("token"):
        return query["token"]
    return cookies.get(COOKIE) or None


UNSAFE_METHODS = frozenset({"POST", "PUT", "PATCH", "DELETE"})


def _host_port(host: str) -> str:
    """``host[:port]`` lower case, a default port (80, 443) left out."""
    host = host.strip().lower().rstrip("/")
    for port in ("80", "443"):
        if host.endswith(f":{port}") and not host.endswith("]"):
            return host[: -len(port) - 1]
    return host


def from_own_origin(headers: Mapping[str, str]) -> bool:
    """Whether a browser request comes from the page this server serves (see the module's
    docstring)."""
    if headers.get("sec-fetch-site") == "same-origin":
        return True
    _, sep, origin = (headers.get("origin") or "").partition("://")
    if not sep:
        return False
    ours = {_host_port(headers.get("host", ""))}
    forwarded = headers.get("x-forwarded-host")
    if forwarded:
        ours.add(_host_port(forwarded.split(",")[0]))
    return _host_port(origin) in ours


def token_ok(expected: str, presented: str | None) -> bool:
    return presented is not None and secrets.compare_digest(
        presented.encode(), expected.encode()
    )


def is_public(path: str) -> bool:
    if path in PUBLIC_EXACT or path in PUBLIC_API:
        return True
    return not (path == "/api" or path.startswith("/api/"))


def _cookie_header(token: str) -> tuple[bytes, bytes]:
    value = f"{COOKIE}={token}; HttpOnly; SameSite=Strict; Path=/"
    return b"set-cookie", value.encode("latin-1")


class TokenMiddleware:
    """Pure ASGI middleware (HTTP and WebSocket): 401 JSON for an API request without the
    token; ``?token=`` sets the cookie."""

    def __init__(self, app: ASGIApp, token: str):
        self.app, self.token = app, token
        self._bearer = f"Bearer {token}".encode("latin-1")

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        # Fast path (every API call of a script): the exact bearer header, no ?token=.
        if b"token=" not in scope.get("query_string", b""):
            for name, value in scope["headers"]:
                if name == b"authorization":
                    if secrets.compare_digest(value, self._bearer):
                        await self.app(scope, receive, send)
                        return
                    break
        from starlette.requests import HTTPConnection

        conn = HTTPConnection(scope)
        presented = presented_token(conn.headers, conn.query_params, conn.cookies)
        ok = token_ok(self.token, presented)
        path = scope["path"]
        via_query = ok and conn.query_params.get("token") == presented
        via_cookie_only = (ok and not via_query
                           and presented_token(conn.headers, {}, {}) is None)
        # A WebSocket handshake is a GET, but cross-site WebSocket hijacking reads the live
        # stream with the cookie: browsers always send Origin there, so check it too.
        unsafe = scope["type"] == "websocket" or scope["method"].upper() in UNSAFE_METHODS
        if via_cookie_only and unsafe and not from_own_origin(conn.headers):
            origin = conn.headers.get("origin")
            scheme = scope.get("scheme", "http")
            scheme = {"ws": "http", "wss": "https"}.get(scheme, scheme)
            expected = f"{scheme}://{conn.headers.get('host', '')}"
            if scope["type"] == "websocket":
                await send({"type": "websocket.close", "code": 4403,
                            "reason": "cross-origin request refused"})
                return
            response = error_response(
                403, f"cross-origin request refused: Origin {origin or '(none)'} does not "
                f"match {expected}; a request authenticated by the cookie alone must come "
                "from the dashboard's own origin (scripts: send 'Authorization: Bearer "
                "<token>')",
            )
            await response(scope, receive, send)
            return
        if not ok and not is_public(path):
            if scope["type"] == "websocket":
                await send({"type": "websocket.close", "code": 4401, "reason": "unauthorized"})
                return
            why = "wrong token" if presented else "no token"
            response = error_response(
                401, f"{path}: {why}; send 'Authorization: Bearer <token>' (the token is in "
                "the data directory's 'token' file and printed by 'handtune serve')",
                headers={"WWW-Authenticate": "Bearer"},
            )
            await response(scope, receive, send)
            return
        if via_query and scope["type"] == "http" and not path.startswith("/api"):
            # A page opened with ?token=: set the cookie and drop the token from the address.
            query = [(k, v) for k, v in conn.query_params.multi_items() if k != "token"]
            url = URL(scope=scope).replace(query=urlencode(query))
            response = RedirectResponse(url.path + (f"?{url.query}" if url.query else ""), 303)
            response.raw_headers.append(_cookie_header(self.token))
            await response(scope, receive, send)
            return
        if via_query and scope["type"] == "http":
            async def send_with_cookie(message: dict) -> None:
                if message["type"] == "http.response.start":
                    message = {**message, "headers": [*message.get("headers", []),
                                                      _cookie_header(self.token)]}
                await send(message)

            await self.app(scope, receive, send_with_cookie)
            return
        await self.app(scope, receive, send)
