"""Accounts, for admins (docs/security.md, "Accounts"): list, add, change role, disable or
enable, reset a password, an account's sign-ins and tokens, revoke its tokens, sign it out
everywhere; every change audited with the admin and the reason. The router is mounted with
``require("admin")``; the page's Accounts view calls these routes."""

from __future__ import annotations

from typing import Literal

import anyio
from fastapi import APIRouter
from pydantic import BaseModel, Field

from ...errors import Refused
from ...passwords import MAX_LENGTH, check_new_password, hash_password
from ..deps import AccessDep, ActorDep, PrincipalDep, StoreDep
from ..errors import ApiError
from ..schemas import Reason, Strict
from .auth import TokenOut  # one shape of a token, here and at /api/auth/tokens

router = APIRouter(tags=["users"])

Role = Literal["admin", "clinician", "viewer"]


class UserOut(BaseModel):
    username: str
    role: Role
    disabled: bool
    password_set: bool
    created: str
    updated: str
    last_sign_in: str | None = Field(None, description="GET /api/users: its latest sign-in")
    open_sessions: int | None = Field(None, description="GET /api/users: browsers signed in")
    tokens: int | None = Field(None, description="GET /api/users: its unrevoked API tokens")


class SignIn(BaseModel):
    id: str
    username: str
    created: str = Field(description="when it signed in")
    with_: str = Field(alias="with", description="'password' or 'token link'")
    token_id: str | None
    address: str | None
    last_seen: str = Field(description="its last activity (recorded every 30 s)")
    ended: str | None = Field(description="None: still signed in")
    end_reason: str | None

    model_config = {"populate_by_name": True}


class RevokeTokens(Strict):
    ids: list[str] | None = Field(None, max_length=1000,
                                  description="these tokens; null or absent: every unrevoked")
    reason: Reason = None


class SignOut(Strict):
    reason: Reason = None


class SignedOut(BaseModel):
    ended: int = Field(description="how many sessions ended")


class NewUser(Strict):
    username: str = Field(min_length=1, max_length=64,
                          description="1-64 lower-case letters, digits or . _ @ -")
    role: Role
    password: str = Field(min_length=1, max_length=MAX_LENGTH)
    reason: Reason = None


class UserPatch(Strict):
    role: Role | None = None
    disabled: bool | None = None
    password: str | None = Field(None, min_length=1, max_length=MAX_LENGTH,
                                 description="a new password (the user's sessions end)")
    reason: Reason = None


def _checked(password: str, username: str) -> str:
    try:
        return check_new_password(password, username)
    except Refused as exc:
        raise ApiError(exc.status, str(exc)) from None


@router.get("/api/users", response_model=list[UserOut])
async def list_users(store: StoreDep) -> list[dict]:
    """Every account by name (never a password hash), with its latest sign-in, open
    sessions and unrevoked tokens."""
    return await anyio.to_thread.run_sync(store.users.overview)


@router.post("/api/users", status_code=201, response_model=UserOut,
             responses={409: {"description": "the name is taken"}})
async def add_user(body: NewUser, store: StoreDep, access: AccessDep, actor: ActorDep) -> dict:
    """A new account with a password (at least 10 characters, not the username)."""
    _checked(body.password, body.username)
    digest = await anyio.to_thread.run_sync(hash_password, body.password)

    def add() -> dict:
        row = store.users.add(body.username, body.role, digest, by=actor.by(),
                              reason=body.reason)
        access.load()
        return row

    return await anyio.to_thread.run_sync(add)


@router.patch("/api/users/{username}", response_model=UserOut,
              responses={409: {"description": "the last enabled admin"}})
async def change_user(username: str, body: UserPatch, store: StoreDep, access: AccessDep,
                      actor: ActorDep, principal: PrincipalDep) -> dict:
    """Change an account's ``role``, ``disabled`` flag or ``password``. Disabling ends its
    sessions and stops its tokens at once; the last enabled admin stays one (409)."""
    digest = None
    if body.password is not None:
        _checked(body.password, username)
        digest = await anyio.to_thread.run_sync(hash_password, body.password)

    def change() -> dict:
        # One's own new password keeps this browser signed in (the others end).
        keep = principal.session_id if username == principal.username else None
        row = store.users.update(username, role=body.role, disabled=body.disabled,
                                 password_hash=digest, by=actor.by(), reason=body.reason,
                                 keep_session=keep)
        access.load()
        return row

    return await anyio.to_thread.run_sync(change)


@router.get("/api/users/{username}/sign-ins", response_model=list[SignIn],
            response_model_by_alias=True)
async def sign_ins(username: str, store: StoreDep, limit: int = 50) -> list[dict]:
    """Who signed in when: the account's browser sessions, newest first (at most ``limit``,
    1-500), open ones with ``ended`` null."""
    if not 1 <= limit <= 500:
        raise ApiError(422, f"limit: expected 1-500, got {limit}")
    return await anyio.to_thread.run_sync(lambda: store.users.sign_ins(username, limit))


@router.get("/api/users/{username}/tokens", response_model=list[TokenOut])
async def account_tokens(username: str, store: StoreDep) -> list[dict]:
    """The account's API tokens, oldest first (never their value), revoked ones included."""
    def read() -> list[dict]:
        store.users.get(username)
        return store.users.tokens(username)

    return await anyio.to_thread.run_sync(read)


@router.post("/api/users/{username}/tokens/revoke", response_model=list[TokenOut],
             responses={409: {"description": "a token was revoked already"}})
async def revoke_tokens(username: str, body: RevokeTokens, store: StoreDep, access: AccessDep,
                        actor: ActorDep) -> list[dict]:
    """Revoke the account's tokens (``ids``, or every unrevoked one): refused from the next
    request on, the browser sessions opened with them end; each audited."""
    def revoke() -> list[dict]:
        rows = store.users.revoke_tokens(username, body.ids, by=actor.by(),
                                         reason=body.reason)
        access.load()
        return rows

    return await anyio.to_thread.run_sync(revoke)


@router.post("/api/users/{username}/sign-out", response_model=SignedOut)
async def sign_out_everywhere(username: str, body: SignOut, store: StoreDep,
                              access: AccessDep, actor: ActorDep,
                              principal: PrincipalDep) -> dict:
    """End the account's browser sessions (one's own: all but this one), each audited as
    ``auth.logout``; its API tokens stay (revoke them to stop those)."""
    keep = principal.session_id if username == principal.username else None

    def end() -> dict:
        ended = store.users.end_sessions(username, by=actor.by(), reason=body.reason,
                                         keep=keep)
        access.load()
        return {"ended": ended}

    return await anyio.to_thread.run_sync(end)
