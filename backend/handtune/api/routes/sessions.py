"""Training sessions: upload (streamed), simulate, list, get, delete, traces for plots."""

from __future__ import annotations

import dataclasses
import os
import zipfile
from pathlib import Path
from typing import Annotated, Literal

import anyio
from fastapi import APIRouter, Query, Request, Response

from ... import services
from ...session import MAX_ZIP_MEMBERS, zip_members
from .. import work
from ..deps import ActorDep, JobsDep, SettingsDep, StoreDep
from ..errors import ApiError, out_of_space, storage_full
from ..schemas import SessionOut, SessionPatch, SimulateRequest, Traces
from ..text import ascii_int
from ..upload import receive_upload

router = APIRouter(tags=["sessions"])

UPLOAD_BODY = {
    "requestBody": {
        "required": True,
        "content": {
            "multipart/form-data": {
                "schema": {
                    "type": "object",
                    "properties": {"file": {"type": "string", "format": "binary",
                                            "description": (
                        "a format-1 session (.npz), a raw session (.npz), a .mat")}},
                    "required": ["file"],
                }
            }
        },
    }
}
MAX_TRACE_CHANNELS = 16


FORMATS = ("auto", "session", "raw", "mat", "ninapro")
Format = Literal["auto", "session", "raw", "mat", "ninapro"]


def detect_format(path: Path, filename: str, requested: str) -> list[str]:
    """The formats to try, in order: ``session`` (format 1), or importer formats
    (``handtune.importers``). ``auto`` looks at the file: a zip with ``features`` is format 1,
    one with ``emg`` / ``neural`` / ``spike_times`` a raw session; a MATLAB file is tried as
    ``mat``, then as ``ninapro``."""
    if requested != "auto":
        return [requested]
    with open(path, "rb") as f:
        head = f.read(128)
    if head.startswith(b"PK\x03\x04"):
        members = zip_members(path)
        if members is None or members > MAX_ZIP_MEMBERS:
            return ["session"]  # load_session names the problem (cut short, too many members)
        try:
            with zipfile.ZipFile(path) as archive:
                keys = {n[:-4] for n in archive.namelist() if n.endswith(".npy")}
        except zipfile.BadZipFile:
            return ["session"]  # load_session names the problem
        if "features" not in keys and keys & {"emg", "neural", "spike_times"}:
            return ["raw"]
        return ["session"]
    suffix = Path(filename).suffix.lower()
    if suffix == ".npz":
        return ["session"]
    if suffix == ".mat" or head.startswith((b"MATLAB", b"\x89HDF")):
        return ["mat", "ninapro"]
    raise ApiError(415, f"file: {filename!r} is neither a format-1 .npz session nor a file the "
                        f"importers read (.mat, raw .npz); pass ?format= one of {FORMATS[1:]}")


@router.post("/api/sessions", status_code=201, response_model=SessionOut,
             openapi_extra=UPLOAD_BODY,
             responses={413: {"description": "too large"}, 415: {"description": "not multipart"}})
async def upload_session(
    request: Request, store: StoreDep, settings: SettingsDep, jobs: JobsDep, actor: ActorDep,
    format: Annotated[Format, Query(description=(
        "file format; auto: by content (format-1 .npz, raw .npz, .mat, NinaPro .mat)"))] = "auto",
) -> dict:
    """Upload a session as multipart form field ``file``; it is streamed to disk, validated
    (or imported) in the worker pool within the memory budget (docs/formats.md, "Memory
    budget") and stored. 422 names what is wrong, 413 what is too large, 408 a stalled body,
    429 too many uploads at once, 507 a full disk; nothing is stored then."""
    active = getattr(request.app.state, "uploads", 0)
    if active >= settings.max_uploads:
        raise ApiError(429, f"uploads: {active} uploads are in progress, the most this server "
                            f"takes at once (settings.max_uploads); try again shortly",
                       headers={"Retry-After": "5"})
    request.app.state.uploads = active + 1
    dest = store.tmp_path(".upload")
    out = store.tmp_path(".npz")
    named: Path | None = None
    try:
        upload = await receive_upload(request, dest, max_bytes=settings.upload_max_bytes,
                                      idle_s=settings.upload_idle_s)
        # Under its own (sanitised) name, so that validation messages name the user's file.
        named = store.tmp_path("") / upload.filename
        try:
            named.parent.mkdir()
        except OSError as exc:
            if out_of_space(exc):
                raise storage_full(exc, "file: storing the upload") from None
            raise
        os.replace(upload.path, named)
        upload = dataclasses.replace(upload, path=named)
        formats = detect_format(upload.path, upload.filename, format)
        # Validation and imports run in the worker pool: the arrays never enter this process.
        if formats == ["session"]:
            done = await jobs.call(work.run_job, None, work.validate_upload,
                                   (str(upload.path), str(out), settings.upload_max_bytes,
                                    settings.import_memory_bytes))
            summary, path = done["summary"], Path(done["path"])
            source = "upload"
        else:
            limits = {"memory_bytes": settings.import_memory_bytes,
                      "stream_bytes": settings.raw_stream_bytes}
            summary = await jobs.call(work.run_job, None, work.import_session,
                                      (str(upload.path), formats, str(out), limits))
            path = out
            # A raw recording's features were computed here; a .mat / NinaPro file converted.
            source = "recording" if formats == ["raw"] else "import"

        def add() -> dict:
            return store.add_session(path, summary, original_name=upload.filename,
                                     source=source, by=actor.by())

        return await anyio.to_thread.run_sync(add)
    finally:
        request.app.state.uploads = getattr(request.app.state, "uploads", 1) - 1
        dest.unlink(missing_ok=True)
        out.unlink(missing_ok=True)
        if named is not None:
            named.unlink(missing_ok=True)
            if named.parent.is_dir():
                named.parent.rmdir()


@router.post("/api/sessions/simulate", status_code=201, response_model=SessionOut)
async def simulate_session(body: SimulateRequest, store: StoreDep, jobs: JobsDep,
                           actor: ActorDep) -> dict:
    """Simulate a participant's session (``handtune.simulate``) and store it (the audit event
    ``session.add`` names the account)."""
    from ...simulate import PRESETS

    if body.preset not in PRESETS:
        raise ApiError(422, f"preset: unknown {body.preset!r} (expected one of {sorted(PRESETS)})")
    out = store.tmp_path(".npz")
    try:
        summary = await jobs.call(work.run_job, None, work.simulate,
                                  (str(out), body.preset, body.seed, body.trials, body.hold_s))

        def add() -> dict:
            return store.add_session(out, summary, original_name=None, source="simulate",
                                     by=actor.by())

        return await anyio.to_thread.run_sync(add)
    finally:
        out.unlink(missing_ok=True)


@router.get("/api/sessions", response_model=list[SessionOut])
def list_sessions(store: StoreDep) -> list[dict]:
    return store.list_sessions()


@router.get("/api/sessions/{session_id}", response_model=SessionOut)
def get_session(session_id: str, store: StoreDep) -> dict:
    return store.get_session(session_id)


@router.patch("/api/sessions/{session_id}", response_model=SessionOut)
def patch_session(session_id: str, body: SessionPatch, store: StoreDep,
                  actor: ActorDep) -> dict:
    """Change the session's ``participant`` and / or ``notes`` (fields left out stay; ``""``
    clears). Each changed field is an audit event ``session.<id>.<field>`` with the old and
    new value, who and why."""
    changes = {k: getattr(body, k) for k in ("participant", "notes") if k in body.model_fields_set}
    by = actor.by() if hasattr(actor, "by") else {"actor": actor.name, "source": actor.source}
    return store.update_session(session_id, changes, by=by, reason=body.reason)


@router.delete("/api/sessions/{session_id}", status_code=204)
def delete_session(session_id: str, store: StoreDep, actor: ActorDep) -> Response:
    """Delete a session and the decoders trained on it (their audit rows stay): the audit
    events ``session.delete`` and ``decoder.delete`` name the account."""
    store.delete_session(session_id, by=actor.by())
    return Response(status_code=204)


def _channel_list(text: str | None, n_channels: int) -> list[int]:
    if not text:
        return []
    channels = [ascii_int(part, 9) for part in text.split(",") if part.strip()]
    if None in channels:
        raise ApiError(422, f"query channels: expected comma-separated integers, got {text!r}")
    if len(channels) > MAX_TRACE_CHANNELS:
        raise ApiError(422, f"query channels: at most {MAX_TRACE_CHANNELS}, got {len(channels)}")
    bad = [c for c in channels if not 0 <= c < n_channels]
    if bad:
        raise ApiError(422, f"query channels: {bad[0]} is outside [0, {n_channels})")
    return list(dict.fromkeys(channels))


@router.get("/api/sessions/{session_id}/traces", response_model=Traces)
def session_traces(
    session_id: str,
    store: StoreDep,
    start: Annotated[int, Query(ge=0, description="first sample")] = 0,
    stop: Annotated[int | None, Query(ge=1, description="end sample (exclusive)")] = None,
    max_points: Annotated[int, Query(ge=2, le=20000)] = 2000,
    channels: Annotated[str | None, Query(max_length=200, description=(
        "comma-separated feature columns to include, at most 16"))] = None,
) -> dict:
    """Downsampled cue (every DOF) and features for plots: every ``step``-th sample of
    [start, stop), ``step = ceil((stop - start) / max_points)``. Features are the mean over
    the channels of each kind (``"neural (mean)"``, ``"emg (mean)"``) plus the requested
    ``channels`` (keyed by channel name, else ``"channel <i>"``). Read from the file's memory
    map: only the shown rows are touched."""
    arrays = store.session_arrays(session_id)
    return services.session_traces(arrays, start=start, stop=stop, max_points=max_points,
                                   channels=_channel_list(channels, arrays["features"].shape[1]))
