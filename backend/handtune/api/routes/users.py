"""Accounts, for admins (docs/security.md, "Accounts"): list, add, change role, disable or
enable, reset a password. The router is mounted with ``require("admin")``."""

from __future__ import annotations

from typing import Literal

import anyio
from fastapi import APIRouter
from pydantic import BaseModel, Field

from ...errors import Refused
from ...passwords import MAX_LENGTH, check_new_password, hash_password
from ..deps import AccessDep, ActorDep, StoreDep
from ..errors import ApiError
from ..schemas import Reason, Strict

router = APIRouter(tags=["users"])

Role = Literal["admin", "clinician", "viewer"]


class UserOut(BaseModel):
    username: str
    role: Role
    disabled: bool
    password_set: bool
    created: str
    updated: str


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
    """Every account by name (never a password hash)."""
    return await anyio.to_thread.run_sync(store.users.all)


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
                      actor: ActorDep) -> dict:
    """Change an account's ``role``, ``disabled`` flag or ``password``. Disabling ends its
    sessions and stops its tokens at once; the last enabled admin stays one (409)."""
    digest = None
    if body.password is not None:
        _checked(body.password, username)
        digest = await anyio.to_thread.run_sync(hash_password, body.password)

    def change() -> dict:
        row = store.users.update(username, role=body.role, disabled=body.disabled,
                                 password_hash=digest, by=actor.by(), reason=body.reason)
        access.load()
        return row

    return await anyio.to_thread.run_sync(change)
