"""Cued recordings over HTTP: start one, follow it, redo / pause / resume / cancel, the
participant's page and its WebSocket; and what comes after: a recorded session's raw signals,
appending one session's trials to another as a new session, and old and new decoders compared
on a recording's test trials (docs/design.md, "Signals and recording")."""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Annotated, Any, Literal

import anyio
from fastapi import APIRouter, Query, Request, WebSocket
from fastapi.responses import FileResponse, HTMLResponse
from pydantic import BaseModel, Field

from ... import services
from ...movements import TRAINING
from ...signals.record_bridge import raw_path
from ...signals.recording import DEFAULT_RAW_MAX_BYTES
from ...signals.source_checks import DEFAULT_SOURCE_TIMEOUT_S, SOURCE_TIMEOUT_RANGE_S
from ...store import session_summary
from ..deps import ActorDep, StoreDep
from ..errors import ApiError
from ..schemas import SessionOut, Strict
from ..text import ascii_int
from .live import SourceSpec
from .signals import _poll, recorder

router = APIRouter(tags=["recordings"])
pages = APIRouter(tags=["recordings"])  # the participant's page: static, no data in it

MAX_COMPARED = 4
Label = Annotated[str, Field(max_length=200)]


class RecordRequest(Strict):
    """A cued recording: the paper's paradigm by default (13 movements, 4 trials each, in
    blocks; 0.7 s ramps, 5 s hold, 2 s rest)."""

    source: SourceSpec
    movements: list[Label] | None = Field(None, min_length=1, max_length=64, description=(
        "labels like 'thumb_flex- index_flex-'; default the paper's 13 (the 12 individuated "
        "directions and the extension of thumb and index together)"))
    # The phases' defaults are the simulator's and the page's: movements.TRAINING.
    trials: int = Field(TRAINING.trials, ge=1, le=20, description="trials per movement")
    ramp_s: float = Field(TRAINING.ramp_s, ge=0.1, le=5)
    hold_s: float = Field(TRAINING.hold_s, ge=0, le=30)
    rest_s: float = Field(TRAINING.rest_s, ge=0.3, le=30, description="before each trial and after the "
                          "last (at least 0.3 s: the features' window)")
    order: Literal["blocked", "interleaved"] = Field(
        "blocked", description="blocked: every trial of a movement in a row (the paper); "
        "interleaved: rounds of every movement once")
    participant: str | None = Field(None, max_length=200)
    notes: str | None = Field(None, max_length=4000)
    exclude_channels: list[Annotated[str, Field(max_length=64)]] | None = Field(
        None, max_length=1024, description="channels training skips; default the signal "
        "monitor's switched-off channels when it watches the same source")
    clock: Literal["real", "virtual"] = Field(
        "real", description="virtual: as fast as the CPU allows (simulator or replay only)")
    append_to: str | None = Field(None, max_length=64, description=(
        "store the result as a new session: this session's trials, then the new ones (the "
        "channels must be the same; the original never changes)"))
    keep_raw: bool = Field(True, description="keep the raw signals of a raw source")
    raw_max_bytes: int = Field(DEFAULT_RAW_MAX_BYTES, ge=0, le=64 * 1024**3, description=(
        "the most raw signal kept; beyond it only the features are"))
    source_timeout_s: float = Field(
        DEFAULT_SOURCE_TIMEOUT_S, ge=SOURCE_TIMEOUT_RANGE_S[0], le=SOURCE_TIMEOUT_RANGE_S[1],
        description="a source that gives no sample for this long fails the recording (it "
        "pauses after 1 s without samples)")


class RecordingOut(BaseModel):
    id: str
    state: Literal["running", "done", "failed", "cancelled"]
    progress: float
    trial: int = Field(description="the trial being recorded, from 1")
    n_trials: int
    movement: str
    session: str | None = Field(description="the stored session once done")
    next_movement: str | None = None
    phase: str = Field(description="settling, rest, ramp, hold, return, final, paused, "
                                   "saving or done")
    reason: dict[str, Any] | None = Field(None, description=(
        "paused by the source checks: why ({check, stream, message, source_frame, unit}; "
        "check is gap, nonfinite, stall, rate or channels); null when running or paused by "
        "the clinician"))
    interruptions: int = Field(0, description="times the source checks paused it")
    resume_blocked: str | None = Field(None, description=(
        "why resume is refused now (no samples, a changed rate or channel count)"))
    phase_left_s: float
    starts_in_s: float | None = Field(description="rest: seconds until the cue moves")
    trials_done: int
    redos: int
    pauses: int
    discarded_frames: int
    source_frames: int
    clock: str
    source: dict[str, Any]
    created: str
    finished: str | None
    error: str | None
    excluded_channels: list[str]
    settings: dict[str, Any]
    cue: list[float] = Field(description="the cue the hand shows now (DOF order)")
    cue_frame: int = Field(0, description="the source frame (counted from the recording's "
                           "start) this cue is shown for")
    append_to: str | None = None


@router.post("/api/recordings", status_code=202, response_model=RecordingOut)
def start_recording(body: RecordRequest, request: Request, actor: ActorDep) -> dict[str, Any]:
    """Start a cued recording: the viser hand plays the cue (and ``/patient`` shows it large,
    with the trial and a countdown), the source's frames are recorded with it, and when done
    the recording is a stored session (``session``). 409 while the live loop drives the hand
    or another recording runs."""
    return recorder(request).start_recording(body.model_dump(), clinician=actor.name,
                                             by=actor.by())


@router.get("/api/recordings", response_model=list[RecordingOut])
def list_recordings(request: Request) -> list[dict[str, Any]]:
    """The recordings since the server started, oldest first."""
    return recorder(request).recordings()


@router.get("/api/recordings/current", response_model=RecordingOut)
def current_recording(request: Request) -> dict[str, Any]:
    """The running recording, else the latest (404 when none)."""
    view = recorder(request).view()
    if view is None:
        raise ApiError(404, "recording: none yet; POST /api/recordings")
    return view


@router.get("/api/recordings/{recording_id}", response_model=RecordingOut)
def get_recording(recording_id: str, request: Request) -> dict[str, Any]:
    return recorder(request).recording(recording_id)


def _command(name: str, doc: str) -> None:
    def route(recording_id: str, request: Request) -> dict[str, Any]:
        return recorder(request).command(recording_id, name)

    route.__doc__ = doc
    route.__name__ = f"{name}_recording"
    router.add_api_route(f"/api/recordings/{{recording_id}}/{name}", route, methods=["POST"],
                         response_model=RecordingOut)


_command("redo", "Record the last trial again: the one in progress if its cue has begun, "
                 "else the last kept one (from its rest).")
_command("pause", "Pause: the trial in progress is thrown away, the hand rests; resume "
                  "records it again from its rest.")
_command("resume", "Go on after a pause (409 while the source gives no samples or its rate "
                   "or channel count changed: ``resume_blocked`` says which).")
_command("cancel", "Stop and keep nothing.")


@router.websocket("/api/recordings/ws")
async def recordings_ws(websocket: WebSocket) -> None:
    """The running (else latest) recording's state whenever it changes (up to 20 a second):
    what ``/patient`` shows."""
    if getattr(websocket.app.state, "live", None) is None:
        await websocket.close(code=1013, reason="live services are off")
        return
    bridge = recorder(websocket)
    await websocket.accept()

    def read() -> dict[str, Any] | None:
        view = bridge.view()
        if view is not None:
            view["_mark"] = (view["state"], view["cue_frame"], view["phase"], view["trial"])
        return view

    await _poll(websocket, read, key="_mark")


@pages.get("/patient", include_in_schema=False)
def patient_page(request: Request) -> Any:
    """The participant's page (a second screen): a large hand, the trial, a countdown."""
    frontend = request.app.state.settings.frontend_dir
    page = None if frontend is None else Path(frontend) / "patient.html"
    if page is None or not page.is_file():
        return HTMLResponse("<!doctype html><title>handtune</title><p>The participant's page "
                            "is not installed.</p>", status_code=404)
    return FileResponse(page, media_type="text/html", headers={"Cache-Control": "no-cache"})


# -- after a recording ------------------------------------------------------------------------------
@router.get("/api/sessions/{session_id}/raw")
def session_raw(session_id: str, store: StoreDep) -> FileResponse:
    """A recorded session's raw signals (a raw session file, docs/formats.md; with
    ``raw_to_session`` its frames are the session's at ``meta.recording.segments``). 404 when
    the session kept none."""
    store.get_session(session_id)
    path = raw_path(store.data_dir, session_id)
    if not path.is_file():
        raise ApiError(404, f"session {session_id}: no raw signals kept (the source gave "
                            "features, or the raw signals were over raw_max_bytes)")
    return FileResponse(path, media_type="application/octet-stream",
                        filename=f"{session_id}-raw.npz")


class AppendRequest(Strict):
    session: str = Field(max_length=64, description="whose trials go after this session's")
    participant: str | None = Field(None, max_length=200)


@router.post("/api/sessions/{session_id}/append", status_code=201, response_model=SessionOut)
async def append_session(session_id: str, body: AppendRequest, store: StoreDep,
                         actor: ActorDep) -> dict:
    """A new session: this session's trials, then ``session``'s (same channels, DOFs and
    rate); neither changes."""
    def make() -> dict:
        base, added = store.load_session(session_id), store.load_session(body.session)
        joined = services.append_sessions(base, added)
        if body.participant is not None:
            joined = _with_participant(joined, body.participant)
        out = store.tmp_path(".npz")
        try:
            joined.save(out)
            summary = {**session_summary(joined), "notes": None}
            return store.add_session(out, summary, original_name=None, source="recorded",
                                     session=joined, by=actor.by())
        finally:
            out.unlink(missing_ok=True)

    return await anyio.to_thread.run_sync(make)


def _with_participant(session: Any, participant: str) -> Any:
    import dataclasses

    return dataclasses.replace(session, meta={**session.meta, "participant": participant})


@router.get("/api/sessions/{session_id}/comparison")
async def compare_decoders(
    session_id: str, store: StoreDep,
    decoders: Annotated[str, Query(max_length=400, description=(
        f"comma-separated decoder ids, at most {MAX_COMPARED}: e.g. the old decoder and the "
        "one recalibrated on this session"))],
    seed: Annotated[int, Query(ge=0, le=2**31 - 1)] = 0,
) -> dict[str, Any]:
    """Decoders side by side on this session's test trials (those of the decoder trained on
    it, else the seeded per-movement test half): KF, MKF and current parameters of each."""
    ids = list(dict.fromkeys(part.strip() for part in decoders.split(",") if part.strip()))
    if not ids or len(ids) > MAX_COMPARED:
        raise ApiError(422, f"query decoders: 1 to {MAX_COMPARED} decoder ids")

    def run() -> dict[str, Any]:
        session = store.load_session(session_id)
        entries = []
        for ident in ids:
            thresholds, gains, _, _ = store.params(ident).arrays()
            entries.append((ident, store.decoder_model(ident), thresholds, gains))
        return {"session": session_id, **services.compare_decoders(session, entries,
                                                                   seed=seed)}

    return await anyio.to_thread.run_sync(functools.partial(run))


__all__ = ["ascii_int", "pages", "router"]
