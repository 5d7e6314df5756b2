"""The bridge between stored decoders and parameters and the live loop.

It owns everything between "a request names a decoder, a source and a task" and "the loop
runs": it reads decoders, sessions and parameter versions from the store, turns a parameter
version into the loop's snapshot (:meth:`LiveParams.from_params`), builds sources from plain
specs, and subscribes itself to the store's parameter changes so that a committed change of
the running decoder reaches the loop on its next tick. The API's live routes only translate
HTTP to these calls (docs/design.md, "Architecture").

The store is duck-typed (:class:`ParamStore`): the live package never imports the store.
"""

from __future__ import annotations

import secrets
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, Protocol

from ..decoder import Decoder, default_parameters
from ..evaluate.metrics import HOLD_WINDOW
from ..movements import movement_target
from ..params import ParamSet
from ..session import Session
from .control import DEFAULT_TOP_SPEED, LiveParams
from .service import LiveError, LiveService
from .specs import movements_for
from .task import TaskConfig

ParamListener = Callable[[str, ParamSet], None]


class ParamStore(Protocol):
    """What the bridge needs of the store."""

    param_listeners: list[ParamListener]
    busy_checks: list[Callable[[Sequence[str]], str | None]]

    def get_decoder(self, ident: str) -> dict[str, Any]: ...

    def get_session(self, ident: str) -> dict[str, Any]: ...

    def load_session(self, ident: str) -> Session: ...

    def decoder_model(self, ident: str) -> Decoder: ...

    def decoder_path(self, ident: str) -> Path: ...

    def session_path(self, ident: str) -> Path: ...

    def params(self, decoder_id: str, version: int | None = None) -> ParamSet: ...


class LiveBridge:
    """Stored decoders and parameters -> the live loop and the tasks.

    Args:
        service: what runs the loop: a :class:`LiveService` in this process or a
            :class:`~handtune.live.process.LiveProcess` (the same calls, in a process of its
            own so that no request can starve the loop).
        store: where decoders, sessions and parameter versions come from.
    """

    def __init__(self, service: LiveService | Any, store: ParamStore):
        self.service = service
        self.store = store
        self.virtual = LiveService()  # virtual-clock tasks: as fast as the CPU allows, here
        self._subscribed = False

    # -- lifecycle (the app's lifespan) -----------------------------------------------------------
    def start(self) -> None:
        """Subscribe to parameter changes; refuse deletes of what drives the hand."""
        if not self._subscribed:
            self.store.param_listeners.append(self._params_changed)
            self.store.busy_checks.append(self._in_use)
            self._subscribed = True

    def stop(self) -> None:
        """Unsubscribe, stop the loop (hand to rest) and every task."""
        if self._subscribed:
            self.store.param_listeners.remove(self._params_changed)
            self.store.busy_checks.remove(self._in_use)
            self._subscribed = False
        self.service.shutdown()
        self.virtual.shutdown()

    def _in_use(self, subjects: Sequence[str]) -> str | None:
        """Why a delete of ``subjects`` (session and decoder ids) must wait, or None."""
        decoder_id, replayed = self.service.in_use()
        if decoder_id is not None and decoder_id in subjects:
            return (f"decoder {decoder_id} drives the hand; stop the live loop (POST "
                    "/api/live/stop) before deleting it")
        if replayed is not None and replayed in subjects:
            return (f"the live loop replays session {replayed}; stop it (POST /api/live/stop) "
                    "before deleting it")
        return None

    def _params_changed(self, decoder_id: str, params: ParamSet) -> None:
        top_speed = self.service.top_speed
        if top_speed is not None:
            self.service.params_changed(
                decoder_id, LiveParams.from_params(params, top_speed=top_speed))

    # -- the loop ---------------------------------------------------------------------------------
    def start_loop(self, decoder_id: str, source: Mapping[str, Any], *,
                   top_speed: float = DEFAULT_TOP_SPEED,
                   lsl_outlet: str | None = None) -> dict[str, Any]:
        """Run ``decoder_id``'s current parameters on the source a spec describes."""
        decoder = self.store.decoder_model(decoder_id)
        params = self.store.params(decoder_id)
        spec, info = self.resolve_source(source, decoder_id, decoder)
        status = self.service.start_spec(
            decoder_id, str(self.store.decoder_path(decoder_id)),
            LiveParams.from_params(params, top_speed=top_speed), spec, source_info=info,
            lsl_outlet=lsl_outlet)
        latest = self.store.params(decoder_id)  # a change that landed while we were starting
        if latest.version != params.version:
            self.service.params_changed(
                decoder_id, LiveParams.from_params(latest, top_speed=top_speed))
        return status

    def resolve_source(self, spec: Mapping[str, Any], decoder_id: str, decoder: Decoder, *,
                       programme: bool | None = None) -> tuple[dict[str, Any], dict[str, Any]]:
        """A request's source (``{"kind": "replay" | "simulator" | "lsl" | "lsl-raw", ...}``)
        checked
        against the decoder's channels and resolved to files and values
        (:func:`~handtune.live.specs.make_source` builds it), and its description for the
        status."""
        session_id = self.store.get_decoder(decoder_id).get("session")
        n = len(decoder.baseline_)
        kind = spec.get("kind")
        if kind == "replay":
            sid = spec.get("session") or session_id
            if sid is None:
                raise LiveError(409, f"source.session: decoder {decoder_id} has no stored "
                                     "session; give the session to replay")
            row = self.store.get_session(sid)
            if row["n_channels"] != n:
                raise LiveError(422, f"source.session: {sid} has {row['n_channels']} "
                                     f"channels, decoder {decoder_id} expects {n}")
            loop = bool(spec.get("loop", True))
            return ({"kind": "replay", "session_path": str(self.store.session_path(sid)),
                     "loop": loop},
                    {"kind": "replay", "session": sid, "n_samples": row["n_samples"],
                     "loop": loop})
        if kind == "simulator":
            return self._simulator(spec, decoder_id, session_id, n, programme)
        if kind in ("lsl", "lsl-raw"):  # lsl-raw: raw EMG / neural streams -> features
            name, stream_type = spec.get("name"), spec.get("type")
            if (name is None) == (stream_type is None):
                raise LiveError(422, "source: give exactly one of name or type for an LSL "
                                     "stream")
            return ({"kind": kind, "name": name, "type": stream_type,
                     "timeout_s": spec.get("timeout_s", 1.0),
                     "max_backlog": spec.get("max_backlog", 3)},
                    {"kind": kind, "name": name, "type": stream_type})
        raise LiveError(422, f"source.kind: unknown {kind!r} (expected replay, simulator, "
                             "lsl or lsl-raw)")

    def _simulator(self, spec: Mapping[str, Any], decoder_id: str, session_id: str | None,
                   n: int, programme: bool | None) -> tuple[dict[str, Any], dict[str, Any]]:
        from ..simulate import PRESETS, Participant  # the simulator only when asked for

        preset, seed = spec.get("preset"), spec.get("seed")
        if preset is None or seed is None:
            meta = self.store.get_session(session_id).get("meta", {}) if session_id else {}
            generator = meta.get("generator") or {}
            preset = preset if preset is not None else generator.get("preset")
            seed = seed if seed is not None else generator.get("seed")
        if preset is None or seed is None:
            raise LiveError(422, "source.preset / source.seed: the decoder's session was not "
                                 "simulated; say which participant to simulate")
        if preset not in PRESETS:
            raise LiveError(422, f"source.preset: unknown {preset!r} (one of "
                                 f"{sorted(PRESETS)})")
        participant = Participant.from_preset(preset, int(seed))
        if participant.n_channels != n:
            raise LiveError(422, f"source: participant {preset}/{seed} gives "
                                 f"{participant.n_channels} channels, decoder {decoder_id} "
                                 f"expects {n}")
        resolved = {
            "kind": "simulator", "preset": preset, "seed": int(seed),
            "stream_seed": spec.get("stream_seed", 0),
            "reaction_ticks": spec.get("reaction_ticks"),
            # None: the participant's own visuomotor loop (simulate/behaviour.py), as offline.
            "correction": spec.get("correction"), "integral": spec.get("integral"),
            "programme": bool(spec.get("programme", True) if programme is None else programme),
        }
        reaction = resolved["reaction_ticks"]
        behaviour = participant.online_behaviour()
        info = {**{k: resolved[k] for k in ("kind", "preset", "seed", "programme")},
                "reaction_ticks": participant.lag_samples if reaction is None else reaction,
                **{k: float(getattr(behaviour, k) if resolved[k] is None else resolved[k])
                   for k in ("correction", "integral")}}
        return resolved, info

    # -- hand-matching tasks ----------------------------------------------------------------------
    def condition_params(self, name: str, decoder_id: str, decoder: Decoder,
                         current: LiveParams) -> LiveParams:
        """The parameters of one task condition. ``kf`` and ``mkf`` are reference filters and
        take nothing from the clinician's settings: ``kf`` is the unmodified filter output
        with position control; ``mkf`` the paper's defaults (threshold 0.2, gain 1 on the
        directions the decoder was trained on, 0 elsewhere) with position control.
        ``current`` and ``v<n>`` are stored versions with their own modes (velocity DOFs
        integrate at the loop's top speed)."""
        if name == "current":
            return current
        if name == "kf":
            return LiveParams.kalman(len(decoder.dof_names_), version="kf")
        if name == "mkf":
            thresholds, gains = default_parameters(decoder.cued_)
            return LiveParams.build(thresholds, gains, version="mkf")
        digits = name[1:]
        if name.startswith("v") and digits.isascii() and digits.isdigit() and len(digits) < 19:
            try:
                stored = self.store.params(decoder_id, int(digits))
            except LookupError:
                raise LiveError(422, f"conditions: decoder {decoder_id} has no parameter "
                                     f"version {int(digits)}") from None
            return LiveParams.from_params(stored, top_speed=current.top_speed)
        raise LiveError(422, f"conditions: unknown condition {name!r} (expected 'kf', 'mkf', "
                             "'current' or 'v<version>')")

    def start_task(self, decoder_id: str | None, *, movements: Sequence[str] | None,
                   conditions: Sequence[str], clock: str, source: Mapping[str, Any] | None,
                   seed: int | None, trials: int, duration_s: float, rest_s: float,
                   target: float, window: float = HOLD_WINDOW) -> dict[str, Any]:
        """A hand-matching task on the running loop (``clock="real"``; a loop is started on
        ``source``, default the simulator, when none runs) or on a private loop in simulated
        time (``"virtual"``)."""
        service = self.service
        running = service.running_decoder
        decoder_id = decoder_id or running
        if decoder_id is None:
            raise LiveError(422, "decoder: no live loop is running; say which decoder to use")
        decoder = self.store.decoder_model(decoder_id)
        top_speed = service.top_speed if running == decoder_id else None
        current = LiveParams.from_params(self.store.params(decoder_id),
                                         top_speed=top_speed or DEFAULT_TOP_SPEED)
        params = {c: self.condition_params(c, decoder_id, decoder, current) for c in conditions}
        try:
            config = TaskConfig(
                movements=self._task_movements(movements, decoder), trials=trials,
                duration_s=duration_s, rest_s=rest_s, target=target, window=window,
                conditions=tuple(conditions),
                seed=seed if seed is not None else secrets.randbelow(2**31),
            )
        except ValueError as exc:
            raise LiveError(422, str(exc)) from None
        path = str(self.store.decoder_path(decoder_id))
        spec = source or {"kind": "simulator", "programme": False}
        if clock == "virtual":
            if spec.get("kind") in ("lsl", "lsl-raw"):
                raise LiveError(422, "source: an LSL stream runs in real time; use clock "
                                     "'real'")
            resolved, _ = self.resolve_source(spec, decoder_id, decoder, programme=False)
            return self.virtual.start_task_spec(decoder_id, path, config, params,
                                                clock="virtual", source=resolved)
        if running is None:
            resolved, info = self.resolve_source(spec, decoder_id, decoder, programme=False)
            service.start_spec(decoder_id, path, current, resolved, source_info=info)
        return service.start_task_spec(decoder_id, path, config, params, clock="real")

    def task(self, task_id: str) -> dict[str, Any]:
        """A task's state, wherever it runs."""
        try:
            return self.virtual.task(task_id)
        except LiveError:
            return self.service.task(task_id)

    @staticmethod
    def _task_movements(labels: Sequence[str] | None,
                        decoder: Decoder) -> tuple[tuple[str, tuple[float, ...]], ...]:
        if labels is None:
            items = movements_for(decoder)
        else:
            items = []
            for i, label in enumerate(labels):
                try:
                    items.append((label, movement_target(label)))
                except ValueError as exc:
                    raise LiveError(422, f"movements[{i}]: {exc}") from None
        if not items:
            raise LiveError(422, "movements: none that this decoder's DOFs can show")
        return tuple((label, tuple(float(v) for v in d)) for label, d in items)
