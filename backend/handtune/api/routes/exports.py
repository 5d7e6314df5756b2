"""Signed exports (docs/api.md, "Signed exports"): the unit of a parameter version
(``GET /api/decoders/{id}/export?version=N``, answered here for the decoders router), the
exports made of a decoder, and the server's public signing keys."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Depends, Query, Response

from ... import unit_export
from ..deps import Actor, ActorDep, StoreDep
from ..roles import require

router = APIRouter(tags=["exports"])


def signed_export(decoder_id: str, version: int, store: Any, actor: Actor,
                  reason: str | None = None) -> Response:
    """The signed unit file of ``decoder_id`` at ``version`` (an audit event
    ``decoder.export``); the route is a plain ``def``, so it runs off the event loop."""
    data = unit_export.export_unit(store, decoder_id, version, reason=reason, **actor.by())
    return Response(data, media_type="application/json", headers={
        "Content-Disposition": f'attachment; filename="{decoder_id}-v{version}.unit.json"'})


@router.get("/api/decoders/{decoder_id}/exports")
def list_exports(decoder_id: str, store: StoreDep) -> list[dict[str, Any]]:
    """The signed exports made of this decoder, oldest first: ``time``, ``version`` (which
    version went home), ``by`` (the account), ``source``, ``reason``, ``note``, ``key_id``
    (the signing key), ``sha256`` and ``bytes`` of the file, ``audit_id`` (its audit row)."""
    return unit_export.list_exports(store, decoder_id)


@router.get("/api/keys", responses={200: {"content": {
    "application/json": {}, "application/x-pem-file": {"schema": {"type": "string"}}}}})
def list_keys(
    store: StoreDep,
    format: Annotated[str, Query(pattern="^(json|pem)$", description=(
        "json (default), or pem: every public key, oldest first, one PEM file"))] = "json",
) -> Any:
    """The server's Ed25519 public keys for verifying signed exports: ``{"current": key id,
    "keys": [{"key_id", "created", "current", "pem"}]}``, oldest first. Old keys stay after a
    rotation, so exports signed with them still verify."""
    ring = unit_export.key_ring(store)
    keys = ring.public_keys()
    if format == "pem":
        return Response("".join(k["pem"] for k in keys), media_type="application/x-pem-file")
    return {"current": next(k["key_id"] for k in keys if k["current"]), "keys": keys}


@router.post("/api/keys/rotate", dependencies=[Depends(require("admin"))])
def rotate_key(store: StoreDep, actor: ActorDep) -> dict[str, Any]:
    """Make a new current signing key (role ``admin``); the old ones stay listed. An audit
    event ``keys.rotate``."""
    new = unit_export.rotate_key(store, **actor.by())
    return {"current": new, "keys": unit_export.key_ring(store).public_keys()}
