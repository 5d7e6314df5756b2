"""Versioned per-DOF parameters: get, replace (If-Match), patch one DOF, history, revert,
apply an optimiser result. Every change is a new version with one audit row per leaf."""

from __future__ import annotations

import functools
from typing import Annotated

import anyio
from fastapi import APIRouter, Header
from fastapi.responses import JSONResponse

from ... import services
from ...params import ParamSet, params_from_dicts, patched
from ..deps import ActorDep, StoreDep
from ..errors import ApiError
from ..schemas import ApplyResult, DofPatch, HistoryEntry, Params, ParamsPut, Revert
from ..text import ascii_int

router = APIRouter(tags=["params"])
# get/put/patch are ``async`` (a slider being dragged is the latency-critical path): GET reads
# the store's cache on the event loop; PUT/PATCH hand only their write to a thread. The write
# is a BEGIN IMMEDIATE transaction that may wait up to the busy timeout (10 s) for another
# process, or for the shared connection's lock held by a long write of another request: on
# the loop that wait would stall every request and WebSocket. The hop costs ~0.1 ms.

IfMatch = Annotated[str | None, Header(description="the version the change is based on")]


def _answer(params: ParamSet, status: int = 200) -> JSONResponse:
    return JSONResponse(params.to_dict(), status_code=status,
                        headers={"ETag": f'"{params.version}"'})


def parse_if_match(value: str | None) -> int | None:
    """``3``, ``"3"`` or ``W/"3"`` -> 3; None when absent."""
    if value is None:
        return None
    text = value.strip()
    text = text.removeprefix("W/")
    version = ascii_int(text.strip('"'))
    if version is None:
        raise ApiError(412, f"header If-Match: {value!r} is not a parameter version")
    return version


@router.get("/api/decoders/{decoder_id}/params", response_model=Params)
async def get_params(decoder_id: str, store: StoreDep) -> JSONResponse:
    """The current version; its number is also the ``ETag``."""
    return _answer(store.params(decoder_id))


@router.put("/api/decoders/{decoder_id}/params", response_model=Params,
            responses={412: {"description": "stale If-Match"},
                       428: {"description": "If-Match missing"}})
async def put_params(decoder_id: str, body: ParamsPut, store: StoreDep, actor: ActorDep,
               if_match: IfMatch = None) -> JSONResponse:
    """Replace the whole set (every DOF once). Needs ``If-Match: <version>``: 412 when another
    change came first, 428 without it."""
    expected = parse_if_match(if_match)
    if expected is None:
        raise ApiError(428, "header If-Match: required (send the version you read, e.g. "
                            "If-Match: 3) so that a concurrent change is not overwritten")
    dofs = [d.model_dump() for d in body.dofs]

    def change(current: ParamSet) -> ParamSet:
        return params_from_dicts(current.version, dofs, current.names)

    new, _ = await anyio.to_thread.run_sync(functools.partial(
        store.update_params, decoder_id, change, expected_version=expected,
        actor=actor.name, source=actor.source, reason=body.reason, user=actor.user,
        note=actor.note))
    return _answer(new)


@router.patch("/api/decoders/{decoder_id}/params/{dof}", response_model=Params,
              responses={412: {"description": "stale If-Match"}})
async def patch_dof(decoder_id: str, dof: str, body: DofPatch, store: StoreDep, actor: ActorDep,
              if_match: IfMatch = None) -> JSONResponse:
    """Change some of one DOF's values, e.g. ``{"threshold": {"pos": 0.3}}``. ``If-Match`` is
    optional here (each PATCH is applied to the current version atomically). A PATCH that
    changes nothing makes no new version."""
    changes = body.changes()

    def change(current: ParamSet) -> ParamSet:
        return patched(current, dof, changes, current.version)

    new, _ = await anyio.to_thread.run_sync(functools.partial(
        store.update_params, decoder_id, change, expected_version=parse_if_match(if_match),
        actor=actor.name, source=actor.source, reason=body.reason, user=actor.user,
        note=actor.note))
    return _answer(new)


@router.get("/api/decoders/{decoder_id}/params/history", response_model=list[HistoryEntry])
def params_history(decoder_id: str, store: StoreDep) -> list[dict]:
    """Every version, oldest first: who, when, why, what changed, and the whole set."""
    return store.history(decoder_id)


@router.post("/api/decoders/{decoder_id}/params/revert", response_model=Params)
def revert_params(decoder_id: str, body: Revert, store: StoreDep,
                  actor: ActorDep) -> JSONResponse:
    """A new version equal to an earlier one (history is never rewritten)."""
    old = store.params(decoder_id, body.version)
    new, _ = store.update_params(
        decoder_id, lambda current: old, actor=actor.name, source=actor.source,
        reason=body.reason or f"revert to version {body.version}", user=actor.user,
        note=actor.note,
    )
    return _answer(new)


@router.post("/api/decoders/{decoder_id}/params/apply", response_model=Params,
             responses={409: {"description": "a change made since the job started would be "
                                             "overwritten"},
                        412: {"description": "stale If-Match"}})
def apply_result(decoder_id: str, body: ApplyResult, store: StoreDep, actor: ActorDep,
                 if_match: IfMatch = None) -> JSONResponse:
    """Apply a finished optimisation job's thresholds and gains, or frontier point ``point``
    of a frontier job, as a new version (audit source ``optimiser``). A value changed after
    the job started is never overwritten: 409 names the versions and values. ``If-Match``
    (optional) is the version the caller has seen: 412 when it is not the current one;
    when it is, the result goes on top of it (the caller has seen the later changes)."""
    thresholds, gains, label = services.job_parameters(store, decoder_id, body.job, body.point)
    return _answer(services.apply_parameters(
        store, decoder_id, thresholds, gains, actor=actor.name,
        reason=body.reason or f"apply {label}", user=actor.user, note=actor.note,
        stages=services.job_stages(store, body.job, body.point),
        based_on=services.job_base_version(store, body.job),
        expected_version=parse_if_match(if_match), what=label))
