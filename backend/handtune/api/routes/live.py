"""Live decoding over HTTP: start / stop the 30 Hz loop, its state, the per-tick WebSocket,
and the hand-matching task. Request and response models, status codes and calls of the
:class:`~handtune.live.LiveBridge`, which does the rest."""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import logging
import typing
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Request, WebSocket
from pydantic import BaseModel, Field, create_model

from ...evaluate.metrics import HOLD_WINDOW
from ...live import FaultCounts, LiveBridge, LoopStats
from ..deps import ActorDep, StoreDep
from ..errors import ApiError
from ..events import record_live
from ..schemas import Reason, Strict
from ..sockets import run_until_first_done, until_disconnect

log = logging.getLogger(__name__)

STOP_AUDIT_WAIT_S = 0.02  # a stop's answer waits this long for its audit row (then it follows)


def _log_failure(future: Future[Any]) -> None:
    if future.exception() is not None:
        log.error("the audit row of a live stop was not written", exc_info=future.exception())

router = APIRouter(tags=["live"])


# -- request and response bodies -----------------------------------------------------------------
class ReplaySpec(Strict):
    """A stored session's features in real time, looping (default: the decoder's own
    training session)."""

    kind: Literal["replay"]
    session: str | None = None
    loop: bool = True


class SimulatorSpec(Strict):
    """A simulated participant in closed loop (default: the one who produced the decoder's
    training session, from its metadata)."""

    kind: Literal["simulator"]
    preset: str | None = None
    seed: int | None = Field(None, ge=0)
    stream_seed: int = Field(0, ge=0, description="noise seed of the live feature stream")
    reaction_ticks: int | None = Field(None, ge=0, le=90,
                                       description="perception delay; default the "
                                       "participant's reaction lag")
    correction: float | None = Field(None, ge=0, le=5, description="proportional correction "
                                     "of the seen error; default the participant's own")
    integral: float | None = Field(None, ge=0, le=10, description="integral correction of the "
                                   "seen error, per second; default the participant's own")
    programme: bool = Field(True, description="cycle through the movements when no task runs")


class LslSpec(Strict):
    """A Lab Streaming Layer inlet, by stream name or type (exactly one)."""

    kind: Literal["lsl"]
    name: str | None = Field(None, max_length=200)
    type: str | None = Field(None, max_length=200)
    timeout_s: float = Field(1.0, gt=0, le=60, description="how long to look for the stream "
                             "(a stream on this network answers within milliseconds)")
    max_backlog: int = Field(3, ge=1, le=3000)


class LslRawSpec(Strict):
    """Raw EMG (500 Hz - 4 kHz, up to 32 channels) and/or raw neural (30 kHz) LSL streams, by
    name or type (exactly one; a type may match one EMG and one neural stream), turned into
    the decoder's 30 Hz features by the same extractors as a raw import."""

    kind: Literal["lsl-raw"]
    name: str | None = Field(None, max_length=200)
    type: str | None = Field(None, max_length=200)
    timeout_s: float = Field(1.0, gt=0, le=60, description="how long to look for the streams")
    max_backlog: int = Field(3, ge=1, le=3000, description="feature frames kept waiting")


SourceSpec = Annotated[ReplaySpec | SimulatorSpec | LslSpec | LslRawSpec,
                       Field(discriminator="kind")]


class StartRequest(Strict):
    decoder: str
    source: SourceSpec = Field(default_factory=lambda: ReplaySpec(kind="replay"))
    lsl_outlet: str | None = Field(None, max_length=200,
                                   description="publish the commands as an LSL stream of "
                                   "this name")
    top_speed: float = Field(1.0, gt=0, le=10,
                             description="velocity DOFs: full ranges per second at output 1")
    reason: Reason = None


class LiveAction(Strict):
    """Stop or resume: why, for the audit log."""

    reason: Reason = None


class StopAction(LiveAction):
    """Stop: why, and whether to answer only once the hand is at rest."""

    wait: bool = Field(False, description=(
        "false: answer as soon as the ramp to rest is under way (state 'stopping'); true: "
        "answer once every command is at rest (state 'stopped'; at most the ramp time, "
        "0.5 s from full deflection)"))


class TickOut(BaseModel):
    t: float
    seq: int
    raw: list[float]
    output: list[float]
    command: list[float]
    target: list[float] | None


def _fields(cls: type, *, rename: dict[str, str] | None = None,
            extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """A dataclass's fields as ``create_model`` field definitions (all required)."""
    hints = typing.get_type_hints(cls)
    rename = rename or {}
    out = {rename.get(f.name, f.name): (hints[f.name], ...) for f in dataclasses.fields(cls)}
    return {**out, **(extra or {})}


# The ``ticks`` and ``faults`` of GET /api/live: derived from the loop's dataclasses (the
# status renames ``ticks`` to ``count`` and adds two counters the loop does not own).
TickStats = create_model("TickStats", **_fields(LoopStats, rename={"ticks": "count"}))
Faults = create_model("Faults", **_fields(FaultCounts, extra={
    "sink_errors": (int, ...), "lsl_dropped_frames": (int, ...)}))


class LiveOut(BaseModel):
    state: str
    decoder: str | None
    source: dict[str, Any] | None
    started: str | None = None
    rate_hz: float | None = None
    priority: str | None = Field(None, description="the loop thread's scheduling")
    params_version: int | str | None = None
    lsl_outlet: str | None = None
    dof_names: list[str] | None = None
    ticks: TickStats | None
    faults: Faults | None
    last: TickOut | None
    error: str | None = None
    fault: str | None = Field(None, description="state 'fault': why the hand is held at rest "
                              "(until POST /api/live/resume or stop)")
    clients: int
    viewer: str | None
    task: str | None
    opening: str | None = Field(None, description="a start still opening its source (its "
                                "kind, e.g. 'lsl' waiting for its stream); a stop cancels it")


class TaskRequest(Strict):
    decoder: str | None = Field(None, description="default: the running loop's decoder")
    movements: list[str] | None = Field(
        None, min_length=1, max_length=64,
        description="labels like 'thumb_flex- index_flex-'; default the paper's 16",
    )
    trials: int = Field(4, ge=1, le=20)
    duration_s: float = Field(7.0, gt=0, le=60)
    rest_s: float = Field(1.0, ge=0, le=30)
    target: float = Field(0.5, gt=0, le=1)
    window: float = Field(HOLD_WINDOW, gt=0, le=0.5)
    conditions: list[str] = Field(
        default_factory=lambda: ["kf", "current"], min_length=1, max_length=6,
        description="'kf' (unmodified), 'mkf' (defaults), 'current', or 'v<n>' (a version)",
    )
    seed: int | None = Field(None, ge=0, description="randomisation seed (default: random)")
    clock: Literal["real", "virtual"] = Field(
        "real", description="'virtual': simulated time, as fast as possible, not streamed",
    )
    source: SourceSpec | None = Field(
        None, description="when no loop runs (real) or for a virtual run; default simulator",
    )
    reason: Reason = None


class TaskOut(BaseModel):
    id: str
    state: str
    decoder: str
    clock: str
    progress: float
    n_trials: int
    duration_s: float
    created: str
    finished: str | None
    error: str | None
    config: dict[str, Any]
    result: dict[str, Any] | None


def _live(request: Request | WebSocket) -> LiveBridge:
    bridge = getattr(request.app.state, "live", None)
    if bridge is None:
        raise ApiError(503, "live services are off (the server runs with live=False)")
    return bridge


# -- routes -------------------------------------------------------------------------------------
@router.get("/api/live", response_model=LiveOut)
def get_live(request: Request) -> dict[str, Any]:
    """State of the loop: tick statistics (times in ms over the last 4096 ticks; jitter =
    |period - 1/rate|), fault counters, the latest tick."""
    return _live(request).service.status()


@router.post("/api/live/start", response_model=LiveOut)
def start_live(body: StartRequest, request: Request, store: StoreDep,
               actor: ActorDep) -> dict[str, Any]:
    """Start decoding (replacing a running loop, whose hand first ramps to rest). Audited
    (``live.start``) with ``reason`` in the name of the signed-in account."""
    status = _live(request).start_loop(body.decoder, body.source.model_dump(),
                                       top_speed=body.top_speed, lsl_outlet=body.lsl_outlet)
    record_live(store, actor, "live.start", status,
                reason=body.reason or f"start live decoding ({body.source.kind})")
    return status


@router.post("/api/live/stop", response_model=LiveOut)
async def stop_live(request: Request, store: StoreDep, actor: ActorDep,
                    body: StopAction | None = None) -> dict[str, Any]:
    """Ramp every command to rest, then stop (cancels a real-time task and a start still
    opening its source). Answers within milliseconds whatever the live process or the rest of
    the server is doing: state ``stopping`` while the ramp runs (``wait``: once at rest).
    Audited (``live.stop``)."""
    bridge = _live(request)
    lane: ThreadPoolExecutor = request.app.state.stop_lane
    loop = asyncio.get_running_loop()
    # The stop's own threads: the shared pool may be full of requests waiting for the store.
    before = await loop.run_in_executor(lane, bridge.service.status)
    status = await loop.run_in_executor(lane, bridge.service.stop, bool(body and body.wait))
    if before.get("state") not in (None, "stopped"):
        audit = lane.submit(record_live, store, actor, "live.stop",
                            {**before, "state": status.get("state")},
                            reason=(body.reason if body else None) or "stop live decoding")
        audit.add_done_callback(_log_failure)
        # The row is written before the answer unless the store is held up: then the answer
        # goes now (the hand is already ramping) and the row follows on the stop's lane.
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(asyncio.shield(asyncio.wrap_future(audit)), STOP_AUDIT_WAIT_S)
    return status


@router.post("/api/live/resume", response_model=LiveOut)
def resume_live(request: Request, store: StoreDep, actor: ActorDep,
                body: LiveAction | None = None) -> dict[str, Any]:
    """Leave state ``fault``: the commands ramp back from rest to what the decoder says.
    409 when the loop holds no fault. Audited (``live.resume``)."""
    status = _live(request).service.resume()
    record_live(store, actor, "live.resume", status,
                reason=(body.reason if body else None) or "resume after a fault")
    return status


@router.websocket("/api/live/ws")
async def live_ws(websocket: WebSocket) -> None:
    """One JSON message per tick: ``{t, seq, raw, output, command, target}`` (a slow client
    loses the oldest messages, never delays the loop)."""
    bridge = getattr(websocket.app.state, "live", None)
    if bridge is None:
        await websocket.close(code=1013, reason="live services are off")
        return
    service = bridge.service
    await websocket.accept()
    sub = service.broadcaster.subscribe()

    async def send() -> None:
        while True:
            await websocket.send_text(await sub.get())

    try:
        await run_until_first_done(send(), until_disconnect(websocket))
    finally:
        service.broadcaster.unsubscribe(sub)


@router.post("/api/live/task", response_model=TaskOut, status_code=202)
def start_task(body: TaskRequest, request: Request, store: StoreDep,
               actor: ActorDep) -> dict[str, Any]:
    """Run a hand-matching task: the conditions in blocks, randomised and counterbalanced,
    blinded. Conditions: ``kf`` the unmodified Kalman filter (thresholds 0, gains 1,
    position control on every DOF, whatever the clinician set); ``mkf`` the default
    modification (threshold 0.2 and gain 1 on trained directions, position control);
    ``current`` and ``v<n>`` stored parameter versions with their own position / velocity
    modes. Real time uses the running loop (or starts one with ``source``, default the
    simulator); ``clock: "virtual"`` runs a private simulated-time loop."""
    task = _live(request).start_task(
        body.decoder, movements=body.movements,
        conditions=body.conditions, clock=body.clock,
        source=None if body.source is None else body.source.model_dump(), seed=body.seed,
        trials=body.trials, duration_s=body.duration_s, rest_s=body.rest_s,
        target=body.target, window=body.window)
    if body.clock == "real":  # a real-time task drives the hand
        record_live(store, actor, "live.task", {"decoder": task.get("decoder"),
                                                "state": task.get("state")},
                    reason=body.reason or "hand-matching task",
                    details={"task": task.get("id"), "conditions": body.conditions})
    return task


@router.get("/api/live/task/{task_id}", response_model=TaskOut)
def get_task(task_id: str, request: Request, store: StoreDep) -> dict[str, Any]:
    """Progress while running (nothing about which condition is on); when done, per trial
    and per condition the intended and unintended RMSE and the hold duration, after one lag
    alignment for all conditions, and ``result.statistics``: the paper's tests per metric
    with a verdict per pair of conditions (``handtune.evaluate.taskstats``). A finished task
    is kept in the store for the report and the CSV export, and answered from there once the
    live services no longer know it (after a restart)."""
    from ...errors import Refused
    from ...report import record_task, stored_task, with_statistics

    bridge = getattr(request.app.state, "live", None)
    if bridge is not None:
        try:
            return record_task(store, bridge.task(task_id))
        except Refused as exc:
            if exc.status != 404:
                raise
    stored = stored_task(store, task_id)
    if stored is None:
        raise ApiError(404, f"task {task_id!r}: no such task")
    return with_statistics(stored)
