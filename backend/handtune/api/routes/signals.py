"""The signal monitor over HTTP: start and stop it on a source, the channels' levels and
flags, raw traces on demand, the channels' exclude switches, and a WebSocket of the levels
(docs/design.md, "Signals and recording"). The monitor runs in the live process; the
:class:`~handtune.signals.record_bridge.RecordBridge` resolves sources from the store."""

from __future__ import annotations

import asyncio
import json
import threading
from typing import Annotated, Any

import anyio
from fastapi import APIRouter, Query, Request, WebSocket
from pydantic import BaseModel, Field

from ...signals.monitor import (
    FLAT_FRACTION,
    MAINS_SHARE,
    MIN_PEERS,
    NOISY_FACTOR,
    SATURATED_SHARE,
    WINDOW_BINS,
)
from ...signals.record_bridge import RecordBridge
from ..errors import ApiError
from ..schemas import Strict
from ..sockets import run_until_first_done, until_disconnect
from ..text import ascii_int
from .live import SourceSpec

router = APIRouter(tags=["signals"])

WS_POLL_S = 0.05  # the levels change ten times a second; this polls twice as often
MAX_TRACE_CHANNELS = 8
_LOCK = threading.Lock()


def recorder(request: Request | WebSocket) -> RecordBridge:
    """The app's :class:`RecordBridge` (made on first use beside the live bridge)."""
    app = request.app
    bridge = getattr(app.state, "recorder", None)
    if bridge is not None:
        return bridge
    live = getattr(app.state, "live", None)
    if live is None:
        raise ApiError(503, "live services are off (the server runs with live=False)")
    from ...store import session_summary

    with _LOCK:
        bridge = getattr(app.state, "recorder", None)
        if bridge is None:
            bridge = RecordBridge(live.service, live.store, session_summary)
            app.state.recorder = bridge
    return bridge


# -- bodies ---------------------------------------------------------------------------------------
class SignalsStart(Strict):
    source: SourceSpec = Field(description="replay (give the session), simulator, lsl or "
                                           "lsl-raw")


class ExcludeRequest(Strict):
    channels: list[Annotated[str, Field(max_length=64)]] = Field(min_length=1, max_length=1024)
    excluded: bool = Field(True, description="false: include them again")


class ChannelOut(BaseModel):
    index: int
    name: str
    kind: str
    rate_hz: float
    level: float | None = Field(description="raw: RMS about the mean over the last second; "
                                            "features: the mean")
    flags: list[str] = Field(description="flat, saturated, mains, noisy; no_data (alone, "
                                         "level null) while the source gives no samples")
    excluded: bool


class SignalsOut(BaseModel):
    state: str = Field(description="idle, running, stopped or failed")
    source: dict[str, Any] | None
    rate_hz: float | None = Field(description="the (first) stream's rate")
    raw: bool
    streams: list[dict[str, Any]]
    n_features: int = Field(description="the decoder's feature columns this source gives")
    settled: bool = Field(description="a full second judged: flags are shown from then on")
    seq: int
    started: str | None
    error: str | None
    recording: str | None = Field(description="the recording running on this source")
    clock: str
    no_data: bool = Field(False, description="no sample for 1 s or more: levels are null")
    last_sample_s: float | None = Field(None, description=(
        "seconds since the last sample came (since the start, before any)"))
    problem: dict[str, Any] | None = Field(None, description=(
        "the source checks' latest finding: {check, stream, message, at}"))
    channels: list[ChannelOut]
    thresholds: dict[str, float] | None = None
    opening: dict[str, Any] | None = Field(
        None, description="a start still looking for its source (e.g. an LSL stream, up to "
        "its timeout_s): the spec and since when")


THRESHOLDS = {"window_s": WINDOW_BINS / 10, "flat_fraction": FLAT_FRACTION,
              "saturated_share": SATURATED_SHARE, "mains_share": MAINS_SHARE,
              "noisy_factor": NOISY_FACTOR, "min_peers": MIN_PEERS}


def _out(status: dict[str, Any]) -> dict[str, Any]:
    return {**status, "thresholds": THRESHOLDS}


# -- routes ---------------------------------------------------------------------------------------
@router.get("/api/signals", response_model=SignalsOut)
def get_signals(request: Request) -> dict[str, Any]:
    """The monitored source and every channel's level and flags over the last second:
    ``flat`` (no variance), ``saturated`` (samples stuck at the extremes: clipping),
    ``mains`` (50 or 60 Hz hum dominating), ``noisy`` (broadband level far above the other
    channels of its kind); ``thresholds`` gives the numbers (docs/design.md, "Signals and
    recording")."""
    return _out(recorder(request).service.signals_status())


@router.post("/api/signals/start", response_model=SignalsOut)
def start_signals(body: SignalsStart, request: Request) -> dict[str, Any]:
    """Monitor a source (replacing the monitored one). 409 while a recording runs on it."""
    return _out(recorder(request).start_signals(body.source.model_dump()))


@router.post("/api/signals/stop", response_model=SignalsOut)
def stop_signals(request: Request) -> dict[str, Any]:
    """Stop monitoring (409 while a recording runs on the source)."""
    return _out(recorder(request).service.signals_stop())


@router.post("/api/signals/exclude", response_model=SignalsOut)
def exclude_channels(body: ExcludeRequest, request: Request) -> dict[str, Any]:
    """Switch channels off (or on again): a recording started without ``exclude_channels``
    takes this set, stores it in its session, and training skips those channels."""
    return _out(recorder(request).service.signals_exclude(body.channels, body.excluded))


@router.get("/api/signals/traces")
def signal_traces(
    request: Request,
    channels: Annotated[str, Query(max_length=200, description=(
        f"comma-separated channel indices, at most {MAX_TRACE_CHANNELS}"))],
    seconds: Annotated[float, Query(gt=0, le=2)] = 2.0,
    max_points: Annotated[int, Query(ge=10, le=5000)] = 1000,
) -> dict[str, Any]:
    """The last seconds of a few raw (or feature) channels, as a min/max envelope of at most
    ``max_points`` points: ``{"traces": [{"index", "name", "kind", "rate_hz", "step", "t_s",
    "lo", "hi"}]}`` (``t_s`` before now)."""
    index = [ascii_int(part.strip(), 6) for part in channels.split(",") if part.strip()]
    if not index or None in index:
        raise ApiError(422, f"query channels: expected comma-separated integers, got "
                            f"{channels!r}")
    if len(index) > MAX_TRACE_CHANNELS:
        raise ApiError(422, f"query channels: at most {MAX_TRACE_CHANNELS}")
    return recorder(request).service.signals_traces(list(dict.fromkeys(index)), seconds,
                                                    max_points)


@router.websocket("/api/signals/ws")
async def signals_ws(websocket: WebSocket) -> None:
    """Ten messages a second while the monitor runs: ``{"seq", "levels": [per channel],
    "flags": [[...] per channel], "settled", "state"}`` (channel order of GET
    /api/signals)."""
    if getattr(websocket.app.state, "live", None) is None:
        await websocket.close(code=1013, reason="live services are off")
        return
    service = recorder(websocket).service
    await websocket.accept()
    await _poll(websocket, lambda: service.signals_levels(), key="seq")


async def _poll(websocket: WebSocket, read: Any, *, key: str) -> None:
    """Send ``read()`` (run in a thread) whenever its ``key`` changes, until the client
    leaves."""
    last: Any = object()

    async def send() -> None:
        nonlocal last
        while True:
            value = await anyio.to_thread.run_sync(read)
            mark = None if value is None else value.get(key)
            if mark != last:
                last = mark
                await websocket.send_text(json.dumps(value, separators=(",", ":")))
            await asyncio.sleep(WS_POLL_S)

    await run_until_first_done(send(), until_disconnect(websocket))
