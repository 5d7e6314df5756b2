"""Who may come in (docs/security.md): every request names an account, by an API token or a
signed-in browser's session cookie; :class:`TokenMiddleware` finds the
:class:`~.access.Principal` and leaves it in the scope, and the routers' role dependencies
(:mod:`.roles`) decide what it may do.

A script sends ``Authorization: Bearer <token>`` (or ``?token=<token>``, which also sets the
``handtune_token`` cookie). The printed token, Jupyter style, is made on first start, kept in
``data_dir/token`` (mode 0600) and is the ``admin`` account's API token. A page address with
``?token=`` signs that browser in: the server opens a session, sets the ``handtune_session``
cookie beside ``handtune_token`` and redirects to the same address without the token, so it
does not stay in the address bar. A browser also signs in with a username and password
(``POST /api/auth/login``). Both cookies are HttpOnly and SameSite=Strict, and Secure when the
request came over https. A request carrying the session cookie is judged by the session
alone: once it is signed out (idle time-out, sign-out, password change, account disabled,
token revoked) the answer is 401 and both cookies are cleared. WebSockets are checked at the
handshake and closed (4401) as soon as their principal would no longer be let in.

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

import asyncio
import contextlib
import math
import os
import secrets
from collections.abc import Mapping
from pathlib import Path
from typing import Any
from urllib.parse import urlencode

from starlette.datastructures import URL
from starlette.requests import cookie_parser
from starlette.responses import RedirectResponse
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from .access import PRINCIPAL, AccessControl, Principal
from .bodies import unread_body_headers
from .errors import error_response

COOKIE = "handtune_token"
SESSION_COOKIE = "handtune_session"
TOKEN_FILE = "token"
IDLE_HEADER = "x-handtune-idle"  # seconds since the person last touched the page
WS_CHECK_S = 1.0  # how often an open WebSocket's principal is checked again
# Paths open without a token: health for probes, signing in and out, the API docs, and the
# static page itself (it holds no data; its API calls need a session or a token).
PUBLIC_API = ("/api/health", "/api/auth/login", "/api/auth/logout")
PUBLIC_EXACT = ("/docs", "/redoc", "/openapi.json", "/docs/oauth2-redirect")
# Served only to a signed-in principal although outside /api: the proxied 3D hand.
PROTECTED_PREFIXES = ("/api", "/viewer")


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
    return not any(path == p or path.startswith(p + "/") for p in PROTECTED_PREFIXES)


def cookie_header(name: str, value: str, *, secure: bool, clear: bool = False
                  ) -> tuple[bytes, bytes]:
    """A ``Set-Cookie`` header of one of our cookies (HttpOnly, SameSite=Strict, Path=/,
    Secure behind TLS); ``clear``: expire it."""
    text = f"{name}={'' if clear else value}; HttpOnly; SameSite=Strict; Path=/"
    if secure:
        text += "; Secure"
    if clear:
        text += "; Max-Age=0"
    return b"set-cookie", text.encode("latin-1")


def _cookie_header(token: str) -> tuple[bytes, bytes]:
    return cookie_header(COOKIE, token, secure=False)


def secure_request(scope: Scope, setting: bool | None) -> bool:
    """Whether our cookies get ``Secure``: the setting, else whether this came over TLS."""
    if setting is not None:
        return setting
    return scope.get("scheme") in ("https", "wss")


def idle_hint(value: str | None) -> float | None:
    """The ``X-Handtune-Idle`` header as seconds (None when absent or not a finite number)."""
    if not value:
        return None
    try:
        seconds = float(value)
    except ValueError:
        return None
    return seconds if math.isfinite(seconds) and seconds >= 0 else None


def client_address(scope: Scope) -> str:
    client = scope.get("client")
    return str(client[0]) if client else "unknown"


class TokenMiddleware:
    """Pure ASGI middleware (HTTP and WebSocket): finds the principal of every request (an API
    token, or a browser session), 401 JSON for a protected path without one, 403 for a
    cookie-borne change from another origin; ``?token=`` signs a page in. The principal is
    left in ``scope["handtune.principal"]`` for the role dependencies (:mod:`.roles`).

    ``token`` is unused (kept for callers of the single-token middleware); the accounts come
    from ``app.state.access``, the :class:`~.access.AccessControl` the lifespan made.
    """

    def __init__(self, app: ASGIApp, token: str | None = None):
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        state = scope["app"].state
        access: AccessControl | None = getattr(state, "access", None)
        path = scope["path"]
        public = is_public(path)
        if access is None:  # the lifespan has not run (or failed): nothing can be checked
            if public:
                await self.app(scope, receive, send)
            else:
                await error_response(503, f"{path}: the server is starting")(scope, receive, send)
            return
        query = scope.get("query_string", b"")
        if scope["type"] == "http" and b"token=" not in query:
            # Fast path (every call of a script): a bearer token and nothing else to decide.
            for name, raw in scope["headers"]:
                if name == b"authorization":
                    if raw[:7].lower() == b"bearer ":
                        principal = access.by_token(raw[7:].decode("latin-1").strip())
                        if principal is not None:
                            scope[PRINCIPAL] = principal
                            await self.app(scope, receive, send)
                            return
                    break
        headers = {k.decode("latin-1"): v.decode("latin-1") for k, v in scope["headers"]}
        query_token = None
        if b"token=" in query:
            from starlette.datastructures import QueryParams

            query_token = QueryParams(query.decode("latin-1")).get("token") or None
        principal: Principal | None = None
        why, via_cookie, clear = "no token", False, False
        scheme, _, value = headers.get("authorization", "").partition(" ")
        if scheme.lower() == "bearer" and value.strip():
            principal = access.by_token(value.strip())
            why = "wrong token"
        elif query_token is not None:
            principal = access.by_token(query_token)
            why = "wrong token"
        else:
            cookies = cookie_parser(headers.get("cookie", ""))
            if cookies.get(SESSION_COOKIE):
                principal, why = access.by_session(cookies[SESSION_COOKIE],
                                                   idle_hint(headers.get(IDLE_HEADER)))
                via_cookie, clear = True, principal is None
            elif cookies.get(COOKIE):
                principal = access.by_token(cookies[COOKIE], via="cookie")
                via_cookie, why, clear = True, "wrong token", principal is None
        secure = secure_request(scope, state.settings.secure_cookies)
        clearing = [cookie_header(n, "", secure=secure, clear=True)
                    for n in (SESSION_COOKIE, COOKIE)] if clear else []
        # A WebSocket handshake is a GET, but cross-site WebSocket hijacking reads the live
        # stream with the cookie: browsers always send Origin there, so check it too.
        unsafe = scope["type"] == "websocket" or scope["method"].upper() in UNSAFE_METHODS
        if via_cookie and principal is not None and unsafe and not from_own_origin(headers):
            await _refuse_cross_origin(scope, receive, send, headers)
            return
        if principal is None and not public:
            if scope["type"] == "websocket":
                await send({"type": "websocket.close", "code": 4401, "reason": "unauthorized"})
                return
            if why == "no token":
                detail = (f"{path}: no token; sign in, or send 'Authorization: Bearer <token>' "
                          "(the token is in the data directory's 'token' file and printed by "
                          "'handtune serve')")
            elif why == "wrong token":
                detail = (f"{path}: wrong token (unknown, revoked, or its account is disabled);"
                          " send 'Authorization: Bearer <token>' (the token is in the data "
                          "directory's 'token' file and printed by 'handtune serve')")
            else:
                detail = f"{path}: {why}"
            response = error_response(401, detail, headers={"WWW-Authenticate": "Bearer"})
            response.raw_headers.extend(clearing)
            response.raw_headers.extend(unread_body_headers(scope))  # never read a stranger's
            await response(scope, receive, send)
            return
        scope[PRINCIPAL] = principal
        if (query_token is not None and principal is not None and scope["type"] == "http"
                and not path.startswith("/api")):
            await self._sign_in_page(scope, receive, send, access, principal, query_token,
                                     secure)
            return
        extra = list(clearing)
        if query_token is not None and principal is not None and scope["type"] == "http":
            extra.append(cookie_header(COOKIE, query_token, secure=secure))
        if scope["type"] == "websocket" and principal is not None:
            await _guarded_websocket(self.app, scope, receive, send, access, principal)
            return
        if extra:
            await self.app(scope, receive, _with_headers(send, extra))
            return
        await self.app(scope, receive, send)

    async def _sign_in_page(self, scope: Scope, receive: Receive, send: Send,
                            access: AccessControl, principal: Principal, token: str,
                            secure: bool) -> None:
        """A page opened with ``?token=``: a session for the token's account, both cookies,
        and a redirect to the address without the token."""
        import anyio

        by = {"actor": principal.username, "user": principal.username, "source": "page",
              "note": None}
        cookie = await anyio.to_thread.run_sync(lambda: access.open_session(
            principal.username, by=by, token_id=principal.token_id,
            address=client_address(scope), reason="signed in with the token link"))
        query = [(k, v) for k, v in _query_items(scope) if k != "token"]
        url = URL(scope=scope).replace(query=urlencode(query))
        response = RedirectResponse(url.path + (f"?{url.query}" if url.query else ""), 303)
        response.raw_headers.append(cookie_header(COOKIE, token, secure=secure))
        response.raw_headers.append(cookie_header(SESSION_COOKIE, cookie, secure=secure))
        await response(scope, receive, send)


def _query_items(scope: Scope) -> list[tuple[str, str]]:
    from starlette.datastructures import QueryParams

    return QueryParams(scope.get("query_string", b"").decode("latin-1")).multi_items()


def _with_headers(send: Send, extra: list[tuple[bytes, bytes]]) -> Send:
    async def sending(message: Message) -> None:
        if message["type"] == "http.response.start":
            message = {**message, "headers": [*message.get("headers", []), *extra]}
        await send(message)

    return sending


async def _refuse_cross_origin(scope: Scope, receive: Receive, send: Send,
                               headers: Mapping[str, str]) -> None:
    origin = headers.get("origin")
    scheme = scope.get("scheme", "http")
    scheme = {"ws": "http", "wss": "https"}.get(scheme, scheme)
    expected = f"{scheme}://{headers.get('host', '')}"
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
    response.raw_headers.extend(unread_body_headers(scope))
    await response(scope, receive, send)


async def _guarded_websocket(app: ASGIApp, scope: Scope, receive: Receive, send: Send,
                             access: AccessControl, principal: Principal) -> None:
    """Run a WebSocket whose principal is checked again every :data:`WS_CHECK_S`: once it
    would no longer be let in (signed out, timed out, token revoked, account disabled or its
    role changed) the connection is closed with 4401 and the app sees a disconnect."""
    revoked = asyncio.Event()
    state: dict[str, Any] = {"accepted": False, "closed": False}

    async def watch() -> None:
        while not state["closed"]:
            await asyncio.sleep(WS_CHECK_S)
            if not access.still_valid(principal):
                revoked.set()
                if state["accepted"] and not state["closed"]:
                    state["closed"] = True
                    with contextlib.suppress(Exception):
                        await send({"type": "websocket.close", "code": 4401,
                                    "reason": "signed out"})
                return

    async def guarded_receive() -> Message:
        if revoked.is_set():
            return {"type": "websocket.disconnect", "code": 4401}
        incoming = asyncio.ensure_future(receive())
        stop = asyncio.ensure_future(revoked.wait())
        done, _ = await asyncio.wait({incoming, stop}, return_when=asyncio.FIRST_COMPLETED)
        if incoming in done:
            stop.cancel()
            return incoming.result()
        incoming.cancel()
        return {"type": "websocket.disconnect", "code": 4401}

    async def guarded_send(message: Message) -> None:
        if message["type"] == "websocket.accept":
            state["accepted"] = True
        if state["closed"]:
            return  # the close frame has gone out: nothing more to say
        if message["type"] == "websocket.close":
            state["closed"] = True
        await send(message)

    watcher = asyncio.create_task(watch())
    try:
        await app(scope, guarded_receive, guarded_send)
    finally:
        state["closed"] = True
        watcher.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await watcher
