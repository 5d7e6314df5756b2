"""Decoders: train (a job), list, get, delete, export and import the portable JSON."""

from __future__ import annotations

import json
from typing import Annotated, Any

from fastapi import APIRouter, Query, Request, Response
from fastapi.responses import JSONResponse

from ... import services
from .. import work
from ..bodies import IMPORT_MAX_BYTES
from ..deps import ActorDep, JobsDep, StoreDep
from ..errors import ApiError
from ..schemas import DecoderOut, Job, TrainRequest
from ..text import ascii_int, is_json
from . import exports

router = APIRouter(tags=["decoders"])



@router.post("/api/sessions/{session_id}/decoders", status_code=202, response_model=Job)
def train_decoder(session_id: str, body: TrainRequest, store: StoreDep, jobs: JobsDep,
                  actor: ActorDep) -> JSONResponse:
    """Train a decoder on the session (a job). The split is the seeded per-movement half
    split; the job's result is ``{"decoder": "<id>"}``. Feature columns the session's
    ``meta["excluded_channels"]`` switched off are never selected. Recalibration:
    ``parameters_from`` names a decoder whose current thresholds, gains, modes and stages
    become the new decoder's version 1 (DOF by DOF; the others get the defaults)."""
    path = str(store.session_path(session_id))
    parameters = None
    if body.parameters_from is not None:
        parameters = [d.to_dict() for d in store.params(body.parameters_from).dofs]
    job = store.create_job("train", session_id, body.model_dump())

    def on_done(value: dict[str, Any]) -> None:
        services.store_trained(store, value, session_id=session_id, actor=actor.name,
                               source=actor.source, job_id=job["id"])

    jobs.submit(job["id"], work.train, path, body.channels, body.seed, body.protocol,
                parameters, body.parameters_from, on_done=on_done)
    return JSONResponse(job, status_code=202)


@router.get("/api/decoders", response_model=list[DecoderOut])
def list_decoders(
    store: StoreDep,
    session: Annotated[str | None, Query(max_length=64, description="only this session's")] = None,
) -> list[dict]:
    return store.list_decoders(session)


@router.get("/api/decoders/{decoder_id}", response_model=DecoderOut)
def get_decoder(decoder_id: str, store: StoreDep) -> dict:
    """Lag, selected channels by kind, the train/test split and the training timings."""
    return store.get_decoder(decoder_id)


@router.delete("/api/decoders/{decoder_id}", status_code=204)
def delete_decoder(decoder_id: str, store: StoreDep, actor: ActorDep) -> Response:
    """Delete a decoder and its parameter versions (its audit rows stay): the audit event
    ``decoder.delete`` names the account."""
    store.delete_decoder(decoder_id, by=actor.by())
    return Response(status_code=204)


@router.get("/api/decoders/{decoder_id}/export", response_model=None)
def export_decoder(
    decoder_id: str, store: StoreDep, actor: ActorDep,
    version: Annotated[int | None, Query(ge=1, le=2**62, description=(
        "a parameter version: its signed unit for a take-home runtime (docs/formats.md)"))] = None,
) -> Response:
    """The portable decoder JSON (``Decoder.from_json`` reads it) with the current thresholds
    and gains (a disabled DOF's gains are 0), plus ``params`` (modes and switches), for
    ``POST /api/decoders/import``. With ``version``: the signed export of that version
    (``api/routes/exports.py``), an audit event."""
    if version is not None:
        return exports.signed_export(decoder_id, version, store, actor)
    info = store.get_decoder(decoder_id)
    params = store.params(decoder_id)
    thresholds, gains, _, _ = params.arrays()
    document = json.loads(store.decoder_path(decoder_id).read_text())
    document.update(
        thresholds=thresholds.tolist(), gains=gains.tolist(), params=params.to_dict(),
        session=info["session"], exported_from=decoder_id,
    )
    return JSONResponse(document, headers={
        "Content-Disposition": f'attachment; filename="{decoder_id}.json"'})


def _parse_json(body: bytes) -> Any:
    try:
        return json.loads(body)
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ApiError(422, f"body: not valid JSON ({exc})") from None
    except RecursionError:
        raise ApiError(422, "body: JSON nested too deeply") from None


@router.post("/api/decoders/import", status_code=201, response_model=DecoderOut,
             openapi_extra={"requestBody": {"required": True, "content": {
                 "application/json": {"schema": {"type": "object", "description": (
                     "a decoder document from GET /api/decoders/{id}/export")}}}}})
async def import_decoder(
    request: Request, store: StoreDep, actor: ActorDep,
    reason: Annotated[str | None, Query(max_length=500, description=(
        "why, for the audit log (its parameters may drive the hand)"))] = None,
) -> dict:
    """Store a portable decoder JSON (validated; 422 names what is wrong). It is linked to
    its session when that session is in this store and fits. Its parameters become version
    1 with ``reason``; the import is an audit event (``decoder.import``)."""
    import anyio

    declared = ascii_int(request.headers.get("content-length", ""))
    if declared is not None and declared > IMPORT_MAX_BYTES:
        raise ApiError(413, f"content-length: {declared} bytes, more than {IMPORT_MAX_BYTES}")
    content_type = request.headers.get("content-type", "")
    if content_type and not is_json(content_type):
        raise ApiError(415, f"content-type: expected application/json, got {content_type}")
    chunks, size = [], 0
    async for chunk in request.stream():
        size += len(chunk)
        if size > IMPORT_MAX_BYTES:
            raise ApiError(413, f"body: more than {IMPORT_MAX_BYTES} bytes")
        chunks.append(chunk)
    def add() -> dict:  # parse, validate, link and store: all off the event loop
        return services.import_decoder(store, _parse_json(b"".join(chunks)), actor=actor.name,
                                       source=actor.source, user=actor.user, note=actor.note,
                                       reason=reason)

    return await anyio.to_thread.run_sync(add)
