"""A live preview of a change of one DOF (issue 27): the running loop takes the values on its
next tick and nothing is stored. The page sends each step of a gesture (a drag, a burst of
arrow-key presses, typing) here at once, so that the hand follows every step, and commits the
gesture as one version (``PATCH /api/decoders/{id}/params/{dof}``) once it settles; a script
that wants every step recorded PATCHes each one.

A preview is the current version with the change on top, labelled ``"preview of N"`` in the
loop's status; the next committed version replaces it. It needs the role that a PATCH needs
(clinician) and changes no version, so it writes no audit row: the version the gesture ends
in does."""

from __future__ import annotations

from typing import Any

import anyio
from fastapi import APIRouter, Request
from pydantic import BaseModel, Field

from ...live import LiveParams
from ...live.service import preview_label
from ...params import patched
from ..deps import StoreDep
from ..schemas import DofPatch

router = APIRouter(tags=["params"])


class PreviewOut(BaseModel):
    decoder: str
    dof: str
    based_on: int = Field(description="the stored version the change is put on")
    applied: bool = Field(description="true when this decoder drives the hand and the loop "
                                      "took the values; false when no loop runs it")
    version: str = Field(description="the loop's label of the preview, 'preview of N'")


@router.post("/api/decoders/{decoder_id}/params/{dof}/preview", response_model=PreviewOut)
async def preview_dof(decoder_id: str, dof: str, body: DofPatch, request: Request,
                      store: StoreDep) -> dict[str, Any]:
    """Drive the hand with one DOF's change, e.g. ``{"threshold": {"pos": 0.3}}``, on top of
    the current version, without storing it (422 as a PATCH for a value out of range)."""
    current = store.params(decoder_id)
    new = patched(current, dof, body.changes(), current.version)
    label = preview_label(current.version)
    bridge = getattr(request.app.state, "live", None)
    applied = False
    if bridge is not None:
        top_speed = await anyio.to_thread.run_sync(lambda: bridge.service.top_speed)
        if top_speed is not None:
            snapshot = LiveParams.from_params(new, top_speed=top_speed).with_(version=label)
            applied = bool(await anyio.to_thread.run_sync(
                bridge.service.params_changed, decoder_id, snapshot))
    return {"decoder": decoder_id, "dof": dof, "based_on": current.version,
            "applied": applied, "version": label}
