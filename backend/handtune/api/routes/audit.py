"""The append-only audit log of parameter changes and its hash-chain check."""

from __future__ import annotations

from typing import Annotated, Literal

import anyio
from fastapi import APIRouter, Depends, Query

from ..deps import ActorDep, StoreDep
from ..errors import ApiError
from ..roles import require
from ..schemas import AcknowledgeRequest, AuditCheck, AuditRow, AuditStatus

router = APIRouter(tags=["audit"])


@router.get("/api/audit", response_model=list[AuditRow])
def audit(
    store: StoreDep,
    decoder: Annotated[str | None, Query(max_length=64)] = None,
    since: Annotated[str | None, Query(max_length=64, json_schema_extra={"format": "date-time"},
                                       description=(
        "ISO 8601 time; rows at or after it (naive times are UTC)"))] = None,
    limit: Annotated[int | None, Query(ge=1, le=100000)] = None,
    kind: Annotated[Literal["param", "event"] | None, Query(description=(
        "'param' (parameter changes) or 'event' (sign-in, tokens, accounts, live, import)"
    ))] = None,
    user: Annotated[str | None, Query(max_length=64, description="one account's rows")] = None,
) -> list[dict]:
    """Rows in order: time (UTC), actor and ``user`` (the signed-in account), ``note`` (the
    client's own words), source (page / api / optimiser / cli / system), decoder, path (a
    parameter leaf, or an event such as ``auth.login``), old, new, reason, ``kind``, with
    ``prev_hash`` and ``hash`` (sha256 chain)."""
    try:
        return store.audit(decoder=decoder, since=since, limit=limit, kind=kind, user=user)
    except (ValueError, OverflowError) as exc:
        raise ApiError(422, f"query since: not an ISO 8601 datetime ({exc})") from None


@router.get("/api/audit/verify", response_model=AuditCheck)
def verify(store: StoreDep) -> dict:
    """Verify the trail again (the keyed seals, every audit row, parameter version and decoder
    against its seal, the SHA-256 chain): ``ok`` false while a problem is unacknowledged,
    ``first_bad`` the first bad audit row. ``GET /api/audit/status`` says what is wrong."""
    return store.verify_audit()


@router.get("/api/audit/status", response_model=AuditStatus)
def status(store: StoreDep) -> dict:
    """The whole verification, done now: every unacknowledged problem with a stable ``key``
    and what it is, the chain's head, the key file's id (never the key)."""
    return store.seals.verify()


@router.get("/api/audit/head")
def head(store: StoreDep) -> dict:
    """The chain's head (``seq``, ``time``, ``mac``, the key's id, counts) to keep outside the
    server; ``handtune audit verify --head FILE`` later checks that it is still there (same as
    ``handtune audit head``)."""
    return store.audit_head()


@router.post("/api/audit/acknowledge", response_model=AuditStatus,
             dependencies=[Depends(require("admin"))],
             responses={409: {"description": "nothing to acknowledge, or the problems changed"}})
async def acknowledge(body: AcknowledgeRequest, store: StoreDep, actor: ActorDep) -> dict:
    """An admin acknowledges the problems the trail shows (read them at
    ``GET /api/audit/status``): they are recorded in the trail with who and why, what
    differs from its seal is sealed as it is now (a new key is started when the key file was
    lost or replaced), and parameter changes are allowed again. 409 when nothing is wrong, or
    when ``problems`` is given and no longer matches."""
    return await anyio.to_thread.run_sync(lambda: store.acknowledge_audit(
        actor=actor.name, reason=body.reason, expect=body.problems))
