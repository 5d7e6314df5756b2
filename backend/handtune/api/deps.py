"""Dependencies injected into routes: ``StoreDep``, ``SettingsDep``, ``JobsDep``, ``ActorDep``,
``AccessDep``, ``PrincipalDep``.

They are ``async def`` on purpose: FastAPI runs a plain ``def`` dependency in the thread pool,
one hop per dependency per request, which tripled the cost of a PATCH."""

from __future__ import annotations

import dataclasses
import re
from typing import Annotated

from fastapi import Depends, Header, Request
from fastapi.security import HTTPBearer

from ..store import Store
from .access import AccessControl, Principal, principal_of
from .errors import ApiError
from .jobs import JobRunner
from .roles import require
from .settings import Settings

# Documents the bearer token in OpenAPI (the "Authorize" button in /docs); the check itself is
# TokenMiddleware's, which also covers cookies, ?token= and WebSockets.
bearer = HTTPBearer(auto_error=False, description="the token printed by `handtune serve`")

_ACTOR = re.compile(r"^[\w .@:+\-]{1,64}$")


async def get_store(request: Request) -> Store:
    return request.app.state.store


async def get_settings(request: Request) -> Settings:
    return request.app.state.settings


async def get_jobs(request: Request) -> JobRunner:
    return request.app.state.jobs


async def get_access(request: Request) -> AccessControl:
    return request.app.state.access


async def get_principal(request: Request) -> Principal:
    principal = principal_of(request.scope)
    if principal is None:  # the middleware lets no such request reach a protected route
        raise ApiError(401, f"{request.url.path}: not signed in")
    return principal


signed_in = require("viewer")  # any account: the role dependency of one's own business


@dataclasses.dataclass(frozen=True)
class Actor:
    """Who changes something, for the audit log (docs/security.md, "What is logged"): the
    signed-in account (``name`` and ``user``: the username, whatever a client says), the
    ``X-Handtune-Source`` header (``page`` or ``api``, default) and, from the
    ``X-Handtune-Actor`` header, a ``note`` (e.g. the script's name): never the user."""

    name: str
    source: str
    note: str | None = None

    @property
    def user(self) -> str:
        return self.name

    def by(self) -> dict[str, str | None]:
        """Keyword arguments of the store's audit events: who did it."""
        return {"actor": self.name, "user": self.name, "source": self.source, "note": self.note}


async def get_actor(
    request: Request,
    x_handtune_actor: Annotated[str | None, Header(description=(
        "a note for the audit log (e.g. the script's name); the user is always the signed-in "
        "account"))] = None,
    x_handtune_source: Annotated[
        str | None, Header(description="'page' (the dashboard) or 'api' (default)")
    ] = None,
) -> Actor:
    note = None
    if x_handtune_actor is not None:
        note = x_handtune_actor.strip()
        if not _ACTOR.match(note):
            raise ApiError(
                422, "header X-Handtune-Actor: 1-64 letters, digits, spaces or . @ : + - _"
            )
    source = (x_handtune_source or "api").strip().lower()
    if source not in ("page", "api"):
        raise ApiError(422, f"header X-Handtune-Source: expected 'page' or 'api', got {source!r}")
    principal = await get_principal(request)
    return Actor(principal.username, source, note)


StoreDep = Annotated[Store, Depends(get_store)]
SettingsDep = Annotated[Settings, Depends(get_settings)]
JobsDep = Annotated[JobRunner, Depends(get_jobs)]
ActorDep = Annotated[Actor, Depends(get_actor)]
AccessDep = Annotated[AccessControl, Depends(get_access)]
PrincipalDep = Annotated[Principal, Depends(signed_in)]
