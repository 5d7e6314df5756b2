"""What passes between the loop and its sinks: the per-tick message (:class:`Tick`). The
source's side (:class:`Feedback`, :class:`Source`) is :mod:`handtune.signals.source`,
re-exported here."""

from __future__ import annotations

import dataclasses
import json
from typing import Any, Protocol, runtime_checkable

import numpy as np

from ..signals.source import Feedback, Source, cue_of

__all__ = ["MESSAGE_DECIMALS", "Feedback", "Sink", "Source", "Tick", "cue_of"]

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


@runtime_checkable
class Sink(Protocol):
    """Receives every tick, in the loop thread; must return quickly."""

    def emit(self, tick: Tick) -> None: ...
