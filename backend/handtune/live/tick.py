"""What passes between the loop, its sources and its sinks: the per-tick message and the
feedback a (closed-loop) source sees."""

from __future__ import annotations

import dataclasses
import json
from typing import Any, Protocol, runtime_checkable

import numpy as np

MESSAGE_DECIMALS = 6  # the stream's float precision; keeps a 6-DOF message near 400 bytes


def _frozen(array: np.ndarray | None) -> np.ndarray | None:
    if array is None:
        return None
    array = np.array(array, dtype=np.float64)
    array.flags.writeable = False
    return array


@dataclasses.dataclass(frozen=True, eq=False)
class Tick:
    """One tick of the loop, as every sink and the WebSocket see it.

    Attributes:
        t: scheduled time of the tick, seconds since the loop started.
        seq: 0, 1, 2, ... for the ticks that ran (a dropped slot shows as a step in ``t``).
        raw: (D,) filter state.
        output: (D,) after thresholds and gains.
        command: (D,) after position/velocity control and the safety rules.
        target: (D,) the target shown to the participant, or None.
    """

    t: float
    seq: int
    raw: np.ndarray
    output: np.ndarray
    command: np.ndarray
    target: np.ndarray | None = None

    def __post_init__(self) -> None:
        for name in ("raw", "output", "command", "target"):
            object.__setattr__(self, name, _frozen(getattr(self, name)))

    def to_dict(self) -> dict[str, Any]:
        """``{t, seq, raw: [D], output: [D], command: [D], target: [D] | null}``."""
        r = MESSAGE_DECIMALS

        def values(a: np.ndarray) -> list[float]:
            return np.round(a, r).tolist()

        return {
            "t": round(self.t, r),
            "seq": self.seq,
            "raw": values(self.raw),
            "output": values(self.output),
            "command": values(self.command),
            "target": None if self.target is None else values(self.target),
        }

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), separators=(",", ":"))


@dataclasses.dataclass(frozen=True, eq=False)
class Feedback:
    """What a source may know at the start of a tick: the target being shown and the command
    the hand showed after the previous tick (what a closed-loop participant sees)."""

    seq: int
    slot: int  # index of the scheduled slot (seq plus dropped slots)
    t: float
    target: np.ndarray | None
    command: np.ndarray


@runtime_checkable
class Source(Protocol):
    """A feature source. ``read`` returns a (C,) frame or None when nothing arrived."""

    kind: str
    n_channels: int

    def open(self) -> None: ...

    def read(self, feedback: Feedback) -> np.ndarray | None: ...

    def close(self) -> None: ...


@runtime_checkable
class Sink(Protocol):
    """Receives every tick, in the loop thread; must return quickly."""

    def emit(self, tick: Tick) -> None: ...


def cue_of(source: object, slot: int) -> np.ndarray | None:
    """The source's own target for a slot (a replay's recorded cue, a simulator's programme),
    if it has one."""
    cue = getattr(source, "cue", None)
    return None if cue is None else cue(slot)
