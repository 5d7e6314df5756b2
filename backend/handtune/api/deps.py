"""Dependencies injected into routes: ``StoreDep``, ``SettingsDep``, ``JobsDep``, ``ActorDep``.

They are ``async def`` on purpose: FastAPI runs a plain ``def`` dependency in the thread pool,
one hop per dependency per request, which tripled the cost of a PATCH."""

from __future__ import annotations

import dataclasses
import re
from typing import Annotated

from fastapi import Depends, Header, Request
from fastapi.security import HTTPBearer

from ..store import Store
from .errors import ApiError
from .jobs import JobRunner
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


@dataclasses.dataclass(frozen=True)
class Actor:
    """Who changes something, for the audit log: the ``X-Handtune-Actor`` header (default
    ``"anonymous"``) and the ``X-Handtune-Source`` header, ``page`` or ``api`` (default)."""

    name: str
    source: str


async def get_actor(
    x_handtune_actor: Annotated[str | None, Header(description="who, for the audit log")] = None,
    x_handtune_source: Annotated[
        str | None, Header(description="'page' (the dashboard) or 'api' (default)")
    ] = None,
) -> Actor:
    name = (x_handtune_actor or "anonymous").strip()
    if not _ACTOR.match(name):
        raise ApiError(
            422, "header X-Handtune-Actor: 1-64 letters, digits, spaces or . @ : + - _"
        )
    source = (x_handtune_source or "api").strip().lower()
    if source not in ("page", "api"):
        raise ApiError(422, f"header X-Handtune-Source: expected 'page' or 'api', got {source!r}")
    return Actor(name, source)


StoreDep = Annotated[Store, Depends(get_store)]
SettingsDep = Annotated[Settings, Depends(get_settings)]
JobsDep = Annotated[JobRunner, Depends(get_jobs)]
ActorDep = Annotated[Actor, Depends(get_actor)]
