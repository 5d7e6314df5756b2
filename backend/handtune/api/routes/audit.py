"""The append-only audit log of parameter changes and its hash-chain check."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query

from ..deps import StoreDep
from ..errors import ApiError
from ..schemas import AuditCheck, AuditRow

router = APIRouter(tags=["audit"])


@router.get("/api/audit", response_model=list[AuditRow])
def audit(
    store: StoreDep,
    decoder: Annotated[str | None, Query(max_length=64)] = None,
    since: Annotated[str | None, Query(max_length=64, json_schema_extra={"format": "date-time"},
                                       description=(
        "ISO 8601 time; rows at or after it (naive times are UTC)"))] = None,
    limit: Annotated[int | None, Query(ge=1, le=100000)] = None,
) -> list[dict]:
    """Rows in order: time (UTC), actor, source (page / api / optimiser), decoder, parameter
    path, old, new, reason, with ``prev_hash`` and ``hash`` (sha256 chain)."""
    try:
        return store.audit(decoder=decoder, since=since, limit=limit)
    except (ValueError, OverflowError) as exc:
        raise ApiError(422, f"query since: not an ISO 8601 datetime ({exc})") from None


@router.get("/api/audit/verify", response_model=AuditCheck)
def verify(store: StoreDep) -> dict:
    """Recompute the hash chain: ``ok`` false and ``first_bad`` when a row was altered."""
    return store.verify_audit()
