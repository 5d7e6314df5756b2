"""What a feature source is (:class:`Source`) and what it may know at each tick
(:class:`Feedback`: the target shown and the hand's last command — what a closed-loop
participant sees). The live loop reads sources; the signal monitor and the recorder wrap them."""

from __future__ import annotations

import dataclasses
from typing import Protocol, runtime_checkable

import numpy as np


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


def cue_of(source: object, slot: int) -> np.ndarray | None:
    """The source's own target for a slot (a replay's recorded cue, a simulator's programme),
    if it has one."""
    cue = getattr(source, "cue", None)
    return None if cue is None else cue(slot)
