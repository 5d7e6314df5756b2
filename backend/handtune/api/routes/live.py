"""Live decoding: start / stop the 30 Hz loop, its state, the per-tick WebSocket, and the
hand-matching task. The loop itself is :mod:`handtune.live`; this module resolves decoders,
sessions and parameters from the store and subscribes the loop to parameter changes."""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import logging
import secrets
import typing
from typing import Annotated, Any, Literal

from fastapi import APIRouter, FastAPI, Request, WebSocket
from pydantic import BaseModel, Field, create_model

from ...decoder import Decoder, default_parameters
from ...live import (
    FaultCounts,
    LiveError,
    LiveParams,
    LiveService,
    LoopStats,
    LslSource,
    ReplaySource,
    SimulatorSource,
    TaskConfig,
    movement_programme,
)
from ...session import DOF_NAMES
from ...store import ParamSet, Store
from ..deps import StoreDep
from ..errors import ApiError
from ..schemas import Strict
from ..settings import Settings
from ..text import ascii_int

log = logging.getLogger(__name__)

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
    correction: float = Field(0.3, ge=0, le=5, description="intent = T + correction (T - c)")
    integral: float = Field(0.0, ge=0, le=10, description="slow effort correction, per second")
    programme: bool = Field(True, description="cycle through the movements when no task runs")


class LslSpec(Strict):
    """A Lab Streaming Layer inlet, by stream name or type (exactly one)."""

    kind: Literal["lsl"]
    name: str | None = Field(None, max_length=200)
    type: str | None = Field(None, max_length=200)
    timeout_s: float = Field(5.0, gt=0, le=60)
    max_backlog: int = Field(3, ge=1, le=3000)


SourceSpec = Annotated[ReplaySpec | SimulatorSpec | LslSpec, Field(discriminator="kind")]


class StartRequest(Strict):
    decoder: str
    source: SourceSpec = Field(default_factory=lambda: ReplaySpec(kind="replay"))
    lsl_outlet: str | None = Field(None, max_length=200,
                                   description="publish the commands as an LSL stream of "
                                   "this name")
    top_speed: float = Field(1.0, gt=0, le=10,
                             description="velocity DOFs: full ranges per second at output 1")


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
    clients: int
    viewer: str | None
    task: str | None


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
    window: float = Field(0.05, gt=0, le=0.5)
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


# -- services (started in the app's lifespan) ------------------------------------------------------
def live_params(params: ParamSet, top_speed: float) -> LiveParams:
    """A stored parameter version as the loop's immutable snapshot."""
    thresholds, gains, _, modes = params.arrays()
    return LiveParams.build(thresholds, gains, modes=modes, top_speed=top_speed,
                            version=params.version)


class LiveRunner:
    """The live service in the lifespan: made after the viewer (so loops show the hand),
    subscribed to parameter changes, stopped (hand to rest) before the store closes."""

    def __init__(self, app: FastAPI, settings: Settings):
        self.app = app
        app.state.live = None

    def start(self) -> None:
        service = LiveService(getattr(self.app.state, "viewer", None))
        self.app.state.live = service

        def on_change(decoder_id: str, params: ParamSet) -> None:
            loop = service.running_loop()
            if loop is not None:
                service.params_changed(decoder_id, live_params(params, loop.params.top_speed))

        self._listener = on_change
        self.app.state.param_listeners.append(on_change)

    def stop(self) -> None:
        service, self.app.state.live = self.app.state.live, None
        with contextlib.suppress(ValueError):
            self.app.state.param_listeners.remove(self._listener)
        if service is not None:
            service.shutdown()


def services(app: FastAPI, settings: Settings) -> list[Any]:
    return [LiveRunner(app, settings)]


def _live(request: Request | WebSocket) -> LiveService:
    service = getattr(request.app.state, "live", None)
    if service is None:
        raise ApiError(503, "live services are off (the server runs with live=False)")
    return service


def _answer(call: Any, *args: Any, **kwargs: Any) -> Any:
    try:
        return call(*args, **kwargs)
    except LiveError as exc:
        raise ApiError(exc.status, str(exc)) from None


# -- sources -------------------------------------------------------------------------------------
def _channels(decoder: Decoder) -> int:
    return len(decoder.baseline_)


def _programme(decoder: Decoder) -> Any:
    from ...simulate import MOVEMENTS_16

    ours = [(label, d) for label, d in MOVEMENTS_16
            if all(DOF_NAMES[j] in decoder.dof_names_ for j in d.nonzero()[0])]
    return movement_programme(ours, rate_hz=decoder.rate_hz_) if ours else None


def build_source(spec: Any, decoder_id: str, decoder: Decoder, store: Store,
                 *, programme: bool | None = None) -> tuple[Any, dict[str, Any]]:
    """The source a spec asks for, checked against the decoder's channels, and its
    description for ``GET /api/live``."""
    session_id = store.get_decoder(decoder_id).get("session")
    n = _channels(decoder)
    if isinstance(spec, ReplaySpec):
        sid = spec.session or session_id
        if sid is None:
            raise ApiError(409, f"source.session: decoder {decoder_id} has no stored session; "
                                "give the session to replay")
        session = store.load_session(sid)
        if session.n_channels != n:
            raise ApiError(422, f"source.session: {sid} has {session.n_channels} channels, "
                                f"decoder {decoder_id} expects {n}")
        return ReplaySource.from_session(session, loop=spec.loop), {
            "kind": "replay", "session": sid, "n_samples": session.n_samples, "loop": spec.loop}
    if isinstance(spec, SimulatorSpec):
        from ...simulate import PRESETS, Participant

        preset, seed = spec.preset, spec.seed
        if preset is None or seed is None:
            meta = store.get_session(session_id).get("meta", {}) if session_id else {}
            generator = meta.get("generator") or {}
            preset = preset if preset is not None else generator.get("preset")
            seed = seed if seed is not None else generator.get("seed")
        if preset is None or seed is None:
            raise ApiError(422, "source.preset / source.seed: the decoder's session was not "
                                "simulated; say which participant to simulate")
        if preset not in PRESETS:
            raise ApiError(422, f"source.preset: unknown {preset!r} (one of {sorted(PRESETS)})")
        participant = Participant.from_preset(preset, int(seed))
        if participant.n_channels != n:
            raise ApiError(422, f"source: participant {preset}/{seed} gives "
                                f"{participant.n_channels} channels, decoder {decoder_id} "
                                f"expects {n}")
        use_programme = spec.programme if programme is None else programme
        source = SimulatorSource(
            participant, decoder.dof_names_, seed=spec.stream_seed,
            reaction=spec.reaction_ticks, correction=spec.correction, integral=spec.integral,
            programme=_programme(decoder) if use_programme else None,
        )
        return source, {"kind": "simulator", "preset": preset, "seed": int(seed),
                        "reaction_ticks": source.reaction, "correction": spec.correction,
                        "integral": spec.integral, "programme": use_programme}
    if (spec.name is None) == (spec.type is None):
        raise ApiError(422, "source: give exactly one of name or type for an LSL stream")
    source = LslSource(n, name=spec.name, stream_type=spec.type, timeout_s=spec.timeout_s,
                       max_backlog=spec.max_backlog)
    return source, {"kind": "lsl", "name": spec.name, "type": spec.type}


# -- routes -------------------------------------------------------------------------------------
@router.get("/api/live", response_model=LiveOut)
def get_live(request: Request) -> dict[str, Any]:
    """State of the loop: tick statistics (times in ms over the last 4096 ticks; jitter =
    |period - 1/rate|), fault counters, the latest tick."""
    return _live(request).status()


@router.post("/api/live/start", response_model=LiveOut)
def start_live(body: StartRequest, request: Request, store: StoreDep) -> dict[str, Any]:
    """Start decoding (replacing a running loop, whose hand first ramps to rest)."""
    live = _live(request)
    decoder = store.decoder_model(body.decoder)
    params = store.params(body.decoder)
    source, info = build_source(body.source, body.decoder, decoder, store)
    status = _answer(live.start, body.decoder, decoder, live_params(params, body.top_speed),
                     source, source_info=info, lsl_outlet=body.lsl_outlet)
    latest = store.params(body.decoder)  # a change that landed while we were starting
    if latest.version != params.version:
        live.params_changed(body.decoder, live_params(latest, body.top_speed))
    return status


@router.post("/api/live/stop", response_model=LiveOut)
def stop_live(request: Request) -> dict[str, Any]:
    """Ramp every command to rest, then stop (cancels a real-time task)."""
    return _live(request).stop()


@router.websocket("/api/live/ws")
async def live_ws(websocket: WebSocket) -> None:
    """One JSON message per tick: ``{t, seq, raw, output, command, target}`` (a slow client
    loses the oldest messages, never delays the loop)."""
    service = getattr(websocket.app.state, "live", None)
    if service is None:
        await websocket.close(code=1013, reason="live services are off")
        return
    await websocket.accept()
    sub = service.broadcaster.subscribe()

    async def send() -> None:
        while True:
            await websocket.send_text(await sub.get())

    async def receive() -> None:
        while True:
            message = await websocket.receive()
            if message["type"] == "websocket.disconnect":
                return

    tasks = [asyncio.create_task(send()), asyncio.create_task(receive())]
    try:
        await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
    finally:
        service.broadcaster.unsubscribe(sub)
        for task in tasks:
            task.cancel()
        for task in tasks:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await task


def _condition_params(name: str, decoder_id: str, decoder: Decoder, current: LiveParams,
                      store: Store) -> LiveParams:
    """The parameters of one task condition. ``kf`` and ``mkf`` are reference filters and
    take nothing from the clinician's settings: ``kf`` is the unmodified filter output with
    position control (:meth:`LiveParams.kalman`); ``mkf`` the paper's defaults (threshold
    0.2, gain 1 on the directions the decoder was trained on, 0 elsewhere) with position
    control. ``current`` and ``v<n>`` are stored versions with their own modes (velocity
    DOFs integrate at the loop's top speed)."""
    d = len(decoder.dof_names_)
    if name == "current":
        return current
    if name == "kf":
        return LiveParams.kalman(d, version="kf")
    if name == "mkf":
        thresholds, gains = default_parameters(decoder.cued_)
        return LiveParams.build(thresholds, gains, version="mkf")
    version = ascii_int(name[1:]) if name.startswith("v") else None
    if version is not None:
        try:
            return live_params(store.params(decoder_id, version), current.top_speed)
        except LookupError:
            raise ApiError(422, f"conditions: decoder {decoder_id} has no parameter version "
                                f"{version}") from None
    raise ApiError(422, f"conditions: unknown condition {name!r} (expected 'kf', 'mkf', "
                        "'current' or 'v<version>')")


def _movements(body: TaskRequest, decoder: Decoder) -> tuple[tuple[str, tuple[float, ...]], ...]:
    from ...simulate import MOVEMENTS_16, movement_target

    if body.movements is None:
        items = [(label, d) for label, d in MOVEMENTS_16
                 if all(DOF_NAMES[j] in decoder.dof_names_ for j in d.nonzero()[0])]
    else:
        items = []
        for i, label in enumerate(body.movements):
            try:
                items.append((label, movement_target(label)))
            except ValueError as exc:
                raise ApiError(422, f"movements[{i}]: {exc}") from None
    if not items:
        raise ApiError(422, "movements: none that this decoder's DOFs can show")
    return tuple((label, tuple(float(v) for v in d)) for label, d in items)


@router.post("/api/live/task", response_model=TaskOut, status_code=202)
def start_task(body: TaskRequest, request: Request, store: StoreDep) -> dict[str, Any]:
    """Run a hand-matching task: the conditions in blocks, randomised and counterbalanced,
    blinded. Conditions: ``kf`` the unmodified Kalman filter (thresholds 0, gains 1,
    position control on every DOF, whatever the clinician set); ``mkf`` the default
    modification (threshold 0.2 and gain 1 on trained directions, position control);
    ``current`` and ``v<n>`` stored parameter versions with their own position / velocity
    modes. Real time uses the running loop (or starts one with ``source``, default the
    simulator); ``clock: "virtual"`` runs a private simulated-time loop."""
    live = _live(request)
    running = live.running_decoder
    decoder_id = body.decoder or running
    if decoder_id is None:
        raise ApiError(422, "decoder: no live loop is running; say which decoder to use")
    decoder = store.decoder_model(decoder_id)
    loop = live.running_loop()
    top_speed = loop.params.top_speed if loop is not None and running == decoder_id else 1.0
    current = live_params(store.params(decoder_id), top_speed)
    params = {c: _condition_params(c, decoder_id, decoder, current, store)
              for c in body.conditions}
    try:
        config = TaskConfig(
            movements=_movements(body, decoder), trials=body.trials, duration_s=body.duration_s,
            rest_s=body.rest_s, target=body.target, window=body.window,
            conditions=tuple(body.conditions),
            seed=body.seed if body.seed is not None else secrets.randbelow(2**31),
        )
    except ValueError as exc:
        raise ApiError(422, str(exc)) from None
    spec = body.source or SimulatorSpec(kind="simulator", programme=False)
    if body.clock == "virtual":
        if isinstance(spec, LslSpec):
            raise ApiError(422, "source: an LSL stream runs in real time; use clock 'real'")
        source, _ = build_source(spec, decoder_id, decoder, store, programme=False)
        return _answer(live.start_task, decoder_id, decoder, config, params, clock="virtual",
                       source_factory=lambda: source)
    if running is None:
        source, info = build_source(spec, decoder_id, decoder, store, programme=False)
        _answer(live.start, decoder_id, decoder, current, source, source_info=info)
    return _answer(live.start_task, decoder_id, decoder, config, params, clock="real")


@router.get("/api/live/task/{task_id}", response_model=TaskOut)
def get_task(task_id: str, request: Request) -> dict[str, Any]:
    """Progress while running (nothing about which condition is on); when done, per trial
    and per condition the intended and unintended RMSE and the hold duration, after one lag
    alignment for all conditions."""
    return _answer(_live(request).task, task_id)
