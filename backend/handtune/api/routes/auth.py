"""Signing in and out, who is signed in, one's password and API tokens (docs/security.md,
docs/api.md "Access"). Open to every role: these are the account's own business."""

from __future__ import annotations

import secrets
from collections.abc import Callable
from typing import Annotated, Any, TypeVar

import anyio
from fastapi import APIRouter, Header, Request, Response
from fastapi.responses import JSONResponse
from pydantic import BaseModel, Field

from ...errors import Refused
from ...passwords import MAX_LENGTH, check_new_password, hash_password, verify_password
from ...store import secret_hash
from ..access import Principal, principal_of
from ..auth import (
    COOKIE,
    SESSION_COOKIE,
    client_address,
    cookie_header,
    from_own_origin,
    secure_request,
)
from ..deps import AccessDep, PrincipalDep, StoreDep
from ..errors import ApiError
from ..permissions import refused
from ..ratelimit import Blocked
from ..schemas import Reason, Strict

router = APIRouter(tags=["auth"])
T = TypeVar("T")

Source = Annotated[str | None, Header(description="'page' or 'api' (default)")]


class Login(Strict):
    username: str = Field(min_length=1, max_length=64)
    password: str = Field(min_length=1, max_length=MAX_LENGTH)


class Me(BaseModel):
    username: str
    role: str
    via: str = Field(description="'session' (a signed-in browser), 'token' or 'cookie'")
    password_set: bool
    idle_timeout_s: float = Field(description="a session signs out after this long idle")
    idle_left_s: float | None = Field(None, description="sessions: until it signs out")
    session_max_s: float
    refused: dict[str, str] = Field(default_factory=dict, description=(
        "what this role may not do: {'METHOD /path': role needed}, path parameters as {}"))


class PasswordChange(Strict):
    current: str | None = Field(None, max_length=MAX_LENGTH,
                                description="required when the account has a password")
    new: str = Field(min_length=1, max_length=MAX_LENGTH)


class TokenRequest(Strict):
    name: str = Field(min_length=1, max_length=100, description="what the token is for")
    reason: Reason = None


class TokenCreated(BaseModel):
    id: str
    token: str = Field(description="shown once: only its sha256 is kept")
    name: str
    created: str


class TokenOut(BaseModel):
    id: str
    username: str
    name: str
    created: str
    last_used: str | None
    revoked: str | None


HASHES_AT_ONCE = 2  # Argon2id, 46 MiB each: more at once on 2 cores only adds memory


async def argon2(request: Request, func: Callable[..., T], *args: Any) -> T:
    """``func(*args)`` (an Argon2id hash or check) in a worker thread, at most
    :data:`HASHES_AT_ONCE` at a time: the others wait here, holding neither a thread nor the
    hash's memory (200 sign-ins of 200 names from 200 addresses would otherwise hold 40
    threads x 46 MiB)."""
    state = request.app.state
    limiter = getattr(state, "argon2_limiter", None)
    if limiter is None:  # made on the event loop that serves the app
        limiter = state.argon2_limiter = anyio.CapacityLimiter(HASHES_AT_ONCE)
    return await anyio.to_thread.run_sync(func, *args, limiter=limiter)


def _source(value: str | None) -> str:
    return "page" if (value or "").strip().lower() == "page" else "api"


def _by(username: str | None, source: str, actor: str | None = None) -> dict[str, Any]:
    return {"actor": actor or username or "anonymous", "user": username, "source": source,
            "note": None}


def _me(request: Request, principal: Principal) -> dict[str, Any]:
    access = request.app.state.access
    account = access.account(principal.username) or {}
    return {"username": principal.username, "role": principal.role, "via": principal.via,
            "password_set": bool(account.get("password_set")),
            "idle_timeout_s": access.idle_s, "idle_left_s": access.idle_left(principal),
            "session_max_s": access.max_s,
            "refused": refused(request.app, principal.role)}


@router.post("/api/auth/login", response_model=Me,
             responses={401: {"description": "wrong username or password"},
                        403: {"description": "account disabled, or another origin"},
                        429: {"description": "too many failed sign-ins; see Retry-After"}})
async def login(body: Login, request: Request, store: StoreDep, access: AccessDep,
                x_handtune_source: Source = None) -> JSONResponse:
    """Sign a browser in with username and password: 200 with who it is and the session
    cookie (HttpOnly, SameSite=Strict, Secure behind TLS). Failed sign-ins are audited and
    limited per account name and per address (429 with ``Retry-After``)."""
    headers = request.headers
    if headers.get("origin") and not from_own_origin(headers):
        raise ApiError(403, f"cross-origin sign-in refused: Origin {headers['origin']} is not "
                            "this server")
    source = _source(x_handtune_source)
    username, address = body.username.strip().lower(), client_address(request.scope)
    # Counted before the Argon2 work, in one step with the check: parallel guesses cannot all
    # pass the check before the first of them has failed (issue 30).
    attempt = request.app.state.login_limiter.begin(username, address)
    tried = {"username": username, "address": address}
    if isinstance(attempt, Blocked):
        which = "account" if attempt.what == "user" else "address"
        wait = attempt.retry_after_s
        if attempt.first:  # one event per window: a flood of refusals must not flood the log
            await anyio.to_thread.run_sync(lambda: store.users.record(
                "auth.login_refused", by=_by(None, source), new=tried,
                reason=f"too many failed sign-ins for this {which}; refused for {wait} s"))
        raise ApiError(429, f"too many failed sign-ins for this {which}: try again in {wait} s",
                       headers={"Retry-After": str(wait)})
    try:
        stored = await anyio.to_thread.run_sync(store.users.password_hash, username)
        ok = await argon2(request, verify_password, stored, body.password)
    except BaseException:
        attempt.failed()  # counted: an error must not give a guess back
        raise
    account = access.account(username)
    if not ok or account is None:
        attempt.failed()
        await anyio.to_thread.run_sync(lambda: store.users.record(
            "auth.login_failed", by=_by(None, source), new=tried,
            reason="wrong username or password"))
        raise ApiError(401, "username or password is wrong", headers={
            "WWW-Authenticate": 'Bearer realm="handtune"'})
    if account["disabled"]:
        attempt.release()
        await anyio.to_thread.run_sync(lambda: store.users.record(
            "auth.login_failed", by=_by(None, source), new=tried, reason="account disabled"))
        raise ApiError(403, f"account {username!r} is disabled; ask an administrator")
    attempt.succeeded()
    previous = principal_of(request.scope)
    if previous is not None and previous.via == "session":
        await anyio.to_thread.run_sync(lambda: access.end_session(
            previous, "signed in again", by=_by(previous.username, source)))
    cookie = await anyio.to_thread.run_sync(lambda: access.open_session(
        username, by=_by(username, source), address=address, reason="signed in with password"))
    principal = Principal(username, account["role"], "session",
                          session_id=_session_id(access, cookie))
    response = JSONResponse(_me(request, principal))
    secure = secure_request(request.scope, request.app.state.settings.secure_cookies)
    response.raw_headers.append(cookie_header(SESSION_COOKIE, cookie, secure=secure))
    response.raw_headers.append(cookie_header(COOKIE, "", secure=secure, clear=True))
    return response


def _session_id(access: Any, cookie: str) -> str | None:
    principal, _ = access.by_session(cookie)
    return None if principal is None else principal.session_id


@router.post("/api/auth/logout")
async def logout(request: Request, access: AccessDep,
                 x_handtune_source: Source = None) -> JSONResponse:
    """Sign this browser out: its session ends at once (audited) and both cookies are
    cleared. Open to anyone (a browser whose session timed out may still clear its cookies);
    a token is not affected (revoke it with ``DELETE /api/auth/tokens/{id}``)."""
    principal = principal_of(request.scope)
    ended = False
    if principal is not None and principal.via == "session":
        ended = await anyio.to_thread.run_sync(lambda: access.end_session(
            principal, "signed out", by=_by(principal.username, _source(x_handtune_source))))
    response = JSONResponse({"signed_out": ended})
    secure = secure_request(request.scope, request.app.state.settings.secure_cookies)
    for name in (SESSION_COOKIE, COOKIE):
        response.raw_headers.append(cookie_header(name, "", secure=secure, clear=True))
    return response


@router.get("/api/auth/me", response_model=Me)
async def me(request: Request, principal: PrincipalDep) -> dict[str, Any]:
    """``{"username", "role"}`` of whoever asks, how they signed in, and the idle time-out."""
    return _me(request, principal)


@router.post("/api/auth/password", response_model=Me,
             responses={403: {"description": "the current password is wrong"}})
async def change_password(body: PasswordChange, request: Request, store: StoreDep,
                          access: AccessDep, principal: PrincipalDep,
                          x_handtune_source: Source = None) -> dict[str, Any]:
    """Change one's own password (the current one is needed once one is set). The account's
    other browser sessions end; this one stays signed in."""
    username = principal.username
    limiter = request.app.state.login_limiter
    address = client_address(request.scope)
    stored = await anyio.to_thread.run_sync(store.users.password_hash, username)
    if stored is not None:
        attempt = limiter.begin(username, address)  # counted before the hash, as sign-ins
        if isinstance(attempt, Blocked):
            raise ApiError(429, f"too many wrong passwords: try again in "
                                f"{attempt.retry_after_s} s",
                           headers={"Retry-After": str(attempt.retry_after_s)})
        try:
            right = body.current is not None and await argon2(
                request, verify_password, stored, body.current)
        except BaseException:
            attempt.failed()
            raise
        if not right:
            attempt.failed()
            await anyio.to_thread.run_sync(lambda: store.users.record(
                "auth.password_failed", by=_by(username, _source(x_handtune_source)),
                reason="wrong current password"))
            raise ApiError(403, "current: the current password is wrong" if body.current
                           else "current: required (the account has a password)")
        attempt.release()  # as before: a right current password clears no count
    try:
        check_new_password(body.new, username)
    except Refused as exc:
        raise ApiError(exc.status, f"new {exc}") from None
    if stored is not None and await argon2(request, verify_password, stored, body.new):
        raise ApiError(422, "new password: must differ from the current one")
    digest = await argon2(request, hash_password, body.new)

    def change() -> None:
        store.users.update(username, password_hash=digest, keep_session=principal.session_id,
                           by=_by(username, _source(x_handtune_source)),
                           reason="changed own password")
        access.load()

    await anyio.to_thread.run_sync(change)
    return _me(request, principal)


@router.post("/api/auth/tokens", status_code=201, response_model=TokenCreated)
async def create_token(body: TokenRequest, store: StoreDep, access: AccessDep,
                       principal: PrincipalDep, x_handtune_source: Source = None) -> dict:
    """A new API token of one's own account (``Authorization: Bearer <token>``), with its
    role. The token is in this answer only: the server keeps its sha256."""
    token = "ht_" + secrets.token_urlsafe(32)

    def add() -> dict:
        row = store.users.add_token(principal.username, body.name, secret_hash(token),
                                    by=_by(principal.username, _source(x_handtune_source)),
                                    reason=body.reason)
        access.load()
        return row

    row = await anyio.to_thread.run_sync(add)
    return {"id": row["id"], "token": token, "name": row["name"], "created": row["created"]}


@router.get("/api/auth/tokens", response_model=list[TokenOut])
async def list_tokens(store: StoreDep, principal: PrincipalDep) -> list[dict]:
    """One's own tokens, oldest first (never their value), revoked ones included."""
    return await anyio.to_thread.run_sync(store.users.tokens, principal.username)


@router.delete("/api/auth/tokens/{token_id}", status_code=204)
async def revoke_token(token_id: str, store: StoreDep, access: AccessDep,
                       principal: PrincipalDep, x_handtune_source: Source = None) -> Response:
    """Revoke a token of one's own (an admin: anyone's): refused from the next request on,
    and the browser sessions opened with it end."""
    def revoke() -> None:
        try:
            row = store.users.token(token_id)
        except LookupError:
            raise ApiError(404, f"token {token_id!r} not found") from None
        if row["username"] != principal.username and not principal.may("admin"):
            raise ApiError(404, f"token {token_id!r} not found")  # not one's own: not shown
        store.users.revoke_token(token_id, by=_by(principal.username,
                                                  _source(x_handtune_source)))
        access.load()

    await anyio.to_thread.run_sync(revoke)
    return Response(status_code=204)
