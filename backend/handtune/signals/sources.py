"""Feature sources of the live loop: a stored session replayed in real time, a simulated
closed-loop participant, and a Lab Streaming Layer inlet.

Each source has ``kind``, ``n_channels``, ``open()``, ``read(feedback) -> (C,) frame | None``
and ``close()``; none opens anything in its constructor. ``read`` never blocks: a source with
nothing new returns None and the safety rules take over.
"""

from __future__ import annotations

import collections
import logging
from collections.abc import Sequence
from typing import Any

import numpy as np

from ..session import DOF_NAMES, RATE_HZ
from .source import Feedback

log = logging.getLogger(__name__)


class SourceError(RuntimeError):
    """A source cannot be opened (no such stream, wrong channel count, ...)."""


def _dof_index(dof_names: Sequence[str]) -> np.ndarray:
    unknown = [d for d in dof_names if d not in DOF_NAMES]
    if unknown:
        raise ValueError(f"dof_names: unknown {unknown} (expected names from {DOF_NAMES})")
    return np.array([DOF_NAMES.index(d) for d in dof_names], dtype=np.intp)


# -- replay ----------------------------------------------------------------------------------
class ReplaySource:
    """A stored session's features, one sample per slot of the loop, looping.

    Indexed by the loop's slot (not by reads), so a dropped slot skips its sample and the
    replay stays in real time. ``cue`` gives the recorded cue as the target shown.

    Args:
        features: (T, C) session features.
        cue: (T, D) the session's cue, or None.
        loop: start again at the end; otherwise the source falls silent.
    """

    kind = "replay"

    def __init__(self, features: np.ndarray, cue: np.ndarray | None = None, *, loop: bool = True):
        features = np.asarray(features, dtype=np.float64)
        if features.ndim != 2 or len(features) == 0:
            raise ValueError(f"replay features: expected shape (T, C), T >= 1, got {features.shape}")
        if cue is not None:
            cue = np.asarray(cue, dtype=np.float64)
            if cue.ndim != 2 or len(cue) != len(features):
                raise ValueError(f"replay cue: expected shape ({len(features)}, D), got {cue.shape}")
        self.features = features
        self.cue_samples = cue
        self.loop = loop
        self.n_channels = features.shape[1]

    @classmethod
    def from_session(cls, session: Any, *, loop: bool = True) -> ReplaySource:
        return cls(session.features, session.kinematics, loop=loop)

    def _index(self, slot: int) -> int | None:
        n = len(self.features)
        if slot >= n and not self.loop:
            return None
        return slot % n

    def open(self) -> None:
        pass

    def read(self, feedback: Feedback) -> np.ndarray | None:
        i = self._index(feedback.slot)
        return None if i is None else self.features[i]

    def cue(self, slot: int) -> np.ndarray | None:
        if self.cue_samples is None:
            return None
        i = self._index(slot)
        return None if i is None else self.cue_samples[i]

    def close(self) -> None:
        pass


# -- simulated participant -------------------------------------------------------------------
def movement_programme(
    movements: Sequence[tuple[str, np.ndarray]],
    *,
    target: float = 0.5,
    hold_s: float = 3.0,
    rest_s: float = 1.5,
    rate_hz: float = RATE_HZ,
) -> np.ndarray:
    """(T, 6) targets that cycle through ``movements`` (label, (6,) direction), each held at
    ``target`` for ``hold_s`` after ``rest_s`` at rest: what a simulator shows by itself."""
    rest, hold = round(rest_s * rate_hz), round(hold_s * rate_hz)
    rows = []
    for _, direction in movements:
        rows.append(np.zeros((rest, len(DOF_NAMES))))
        rows.append(np.repeat(np.asarray(direction, dtype=np.float64)[None] * target, hold, 0))
    return np.concatenate(rows)


class SimulatorSource:
    """A simulated participant (:class:`handtune.simulate.Participant`) in closed loop.

    The participant sees the target and the hand ``reaction`` ticks late and acts on what
    they see through their visuomotor loop, :class:`handtune.simulate.behaviour.Controller`
    (docs/simulator.md): a planned movement toward the target scaled by the gain they have
    learned the hand to have, then an integral-like correction of what the hand still misses
    (harder while the hand does not move at all), with the drift, motor noise and
    co-activation of a person holding a position. ``intent`` (clipped to [-1.5, 1.5]) drives
    the participant's feature stream. Without a director's target, the participant follows
    its own ``programme``.

    A participant without a behaviour model (no ``online_behaviour``) keeps the plain loop:
    with seen target T and seen command c,

        intent = T + correction * (T - c) + e,    e += integral * dt * (T - c)

    (``e`` restarts when the target moves; :meth:`Behaviour.proportional`).

    Args:
        participant: the simulated participant.
        dof_names: the decoder's DOFs (targets and commands arrive in this order).
        seed: noise seed of the feature stream (and of the behaviour's noise).
        reaction: ticks of perception delay; default the participant's reaction lag.
        correction, integral: feedback gains (integral per second, both per unit of the gain
            the participant believes the hand has); default the behaviour's (plain loop: 0.3
            and 0).
        programme: (T, 6) targets to cycle through when no director sets one; None -> rest.
        behaviour: a :class:`handtune.simulate.behaviour.Behaviour`; default the
            participant's ``online_behaviour()``.
        mimic: the hand shows the cue (a recording, the signal check): the participant
            mimics the target as in a training session (:class:`handtune.simulate.mimic.
            CueFollower`, the training session's feature stream), and a participant of
            stream ``seed`` records session ``seed`` of ``simulate_session``. Otherwise
            (the task, the Live view) they act on what the hand does.
    """

    kind = "simulator"

    def __init__(
        self,
        participant: Any,
        dof_names: Sequence[str],
        *,
        seed: int = 0,
        reaction: int | None = None,
        correction: float | None = None,
        integral: float | None = None,
        programme: np.ndarray | None = None,
        behaviour: Any = None,
        mimic: bool = False,
    ):
        from ..simulate.behaviour import Behaviour  # the simulator only when one is built

        self.participant = participant
        self.dof_names = tuple(dof_names)
        self._index = _dof_index(self.dof_names)
        self.seed = int(seed)
        self.dt = 1.0 / float(participant.rate_hz)
        own = getattr(participant, "online_behaviour", None)
        if behaviour is None:
            behaviour = own() if own is not None else Behaviour.proportional()
        changes = {k: float(v) for k, v in (("correction", correction), ("integral", integral))
                   if v is not None}
        self.behaviour = behaviour.replace(**changes) if changes else behaviour
        self._lag = None if reaction is None else int(reaction)  # a mimic's, when given
        if reaction is None:
            reaction_s = self.behaviour.reaction_s
            reaction = (participant.lag_samples if reaction_s is None
                        else round(reaction_s * float(participant.rate_hz)))
        self.reaction = int(reaction)
        if self.reaction < 0:
            raise ValueError(f"reaction: expected >= 0 ticks, got {reaction}")
        self.correction = float(self.behaviour.correction)
        self.integral = float(self.behaviour.integral)
        self.programme = None if programme is None else np.asarray(programme, dtype=np.float64)
        self.n_channels = int(participant.n_channels)
        self.mimic = bool(mimic)
        self.controller: Any = None  # the participant's visuomotor loop, once open
        self._stream: Any = None

    def open(self) -> None:
        from ..simulate.behaviour import Controller

        b, d = self.behaviour, len(self.dof_names)
        self._full = np.zeros(len(DOF_NAMES))
        self._moved_key = b""
        if self.mimic:
            from ..simulate.mimic import CueFollower

            self._stream = self.participant.stream(seed=self.seed)
            self.controller = CueFollower(self.participant, seed=self.seed,
                                          rate_hz=float(self.participant.rate_hz),
                                          lag=self._lag)
            return
        if b.wobble == 1.0 and b.involuntary == 1.0:
            self._stream = self.participant.stream(seed=self.seed)
        else:
            self._stream = self.participant.stream(seed=self.seed, wobble=b.wobble,
                                                   involuntary=b.involuntary)
        if hasattr(self.participant, "controller"):
            self.controller = self.participant.controller(
                d, seed=self.seed, behaviour=b, reaction=self.reaction)
        else:
            self.controller = Controller(b, d, self.reaction, self.participant.rate_hz,
                                         np.random.default_rng(self.seed))

    def cue(self, slot: int) -> np.ndarray | None:
        if self.programme is None:
            return None
        return self.programme[slot % len(self.programme)][self._index]

    def read(self, feedback: Feedback) -> np.ndarray | None:
        if self._stream is None:
            raise SourceError("simulator: read before open")
        d = len(self.dof_names)
        target = np.zeros(d) if feedback.target is None else np.asarray(feedback.target, float)
        full = self._full
        if self.mimic:  # the cue in the participant's DOF order -> the six DOFs' intent
            full[:] = 0.0
            full[self._index] = target
            return self._stream.step(self.controller.step(full))
        intent = self.controller.step(target, np.asarray(feedback.command, float))
        full[self._index] = intent
        moved_share = self.behaviour.involuntary_moved
        if moved_share is not None:  # the DOFs being moved: voluntary drive, not tone
            moved = self.controller.target != 0
            key = moved.tobytes()
            if key != self._moved_key:
                share = np.full(len(DOF_NAMES), self.behaviour.involuntary)
                share[self._index[moved]] = moved_share
                self._stream.set_involuntary(share)
                self._moved_key = key
        return self._stream.step(full)

    def close(self) -> None:
        self._stream = None


# -- Lab Streaming Layer ---------------------------------------------------------------------
class LslSource:
    """Feature frames from an LSL stream, resolved by ``name`` or ``type``.

    Each read takes what arrived; frames queue (every frame steps the filter once) but a
    backlog beyond ``max_backlog`` is dropped, oldest first, and counted, so latency stays
    bounded when the sender runs faster than the loop.

    Args:
        n_channels: the decoder's C; a stream with another channel count is refused.
        name, stream_type: exactly one, the LSL stream's name or type.
        timeout_s: how long :meth:`open` waits for the stream.
    """

    kind = "lsl"

    def __init__(
        self,
        n_channels: int,
        *,
        name: str | None = None,
        stream_type: str | None = None,
        timeout_s: float = 1.0,
        max_backlog: int = 3,
    ):
        if (name is None) == (stream_type is None):
            raise ValueError("lsl source: give exactly one of name or type")
        self.n_channels = int(n_channels)
        self.name = name
        self.stream_type = stream_type
        self.timeout_s = float(timeout_s)
        self.max_backlog = int(max_backlog)
        self.dropped_frames = 0
        self._inlet: Any = None
        self._pending: collections.deque[np.ndarray] = collections.deque()

    def open(self) -> None:
        import pylsl  # imported here: the live package works without liblsl

        prop, value = ("name", self.name) if self.name is not None else ("type", self.stream_type)
        streams = pylsl.resolve_byprop(prop, value, 1, self.timeout_s)
        if not streams:
            raise SourceError(f"no LSL stream with {prop} {value!r} found within "
                              f"{self.timeout_s:g} s")
        info = streams[0]
        if info.channel_count() != self.n_channels:
            raise SourceError(
                f"LSL stream {info.name()!r} has {info.channel_count()} channels, the decoder "
                f"expects {self.n_channels}"
            )
        inlet = pylsl.StreamInlet(info, max_buflen=2, recover=True)
        inlet.open_stream(self.timeout_s)
        self._inlet = inlet
        self.stream_name = info.name()

    def read(self, feedback: Feedback) -> np.ndarray | None:
        if self._inlet is None:
            raise SourceError("lsl: read before open")
        samples, _ = self._inlet.pull_chunk(timeout=0.0)
        for sample in samples:
            self._pending.append(np.asarray(sample, dtype=np.float64))
        while len(self._pending) > self.max_backlog:
            self._pending.popleft()
            self.dropped_frames += 1
        return self._pending.popleft() if self._pending else None

    def close(self) -> None:
        inlet, self._inlet = self._inlet, None
        if inlet is not None:
            try:
                inlet.close_stream()
            except Exception:  # the sender may already be gone
                log.debug("lsl close_stream failed", exc_info=True)
