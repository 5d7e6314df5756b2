"""Sinks of the live loop: WebSocket fan-out, an LSL outlet of the commands, the viser hand,
and an in-memory recorder. ``emit`` runs in the loop thread and must return quickly."""

from __future__ import annotations

import asyncio
import dataclasses
import threading
from collections.abc import Sequence
from typing import Any

import numpy as np

from ..evaluate.metrics import HOLD_WINDOW
from .tick import Tick


# -- WebSocket fan-out -----------------------------------------------------------------------
class Subscription:
    """One client's bounded queue of JSON messages, read in its event loop. When the client
    falls behind, the oldest messages are dropped (and counted): a slow client never delays
    the loop or the other clients."""

    def __init__(self, loop: asyncio.AbstractEventLoop, maxsize: int):
        self.loop = loop
        self.queue: asyncio.Queue[str] = asyncio.Queue(maxsize)
        self.dropped = 0

    def _put(self, text: str) -> None:  # in the subscriber's event loop
        if self.queue.full():
            self.queue.get_nowait()
            self.dropped += 1
        self.queue.put_nowait(text)

    async def get(self) -> str:
        return await self.queue.get()


class Broadcaster:
    """Fans each tick out to every subscribed WebSocket client.

    The loop thread serialises a tick once and posts it to each subscriber's event loop with
    one ``call_soon_threadsafe`` per loop; the API's event loop only copies strings to sockets.
    """

    def __init__(self, maxsize: int = 32):
        self.maxsize = maxsize
        self._subs: tuple[Subscription, ...] = ()
        self._lock = threading.Lock()  # serialises (rare) subscribe/unsubscribe only

    def subscribe(self) -> Subscription:
        """Call from within the client's event loop."""
        sub = Subscription(asyncio.get_running_loop(), self.maxsize)
        with self._lock:
            self._subs = (*self._subs, sub)
        return sub

    def unsubscribe(self, sub: Subscription) -> None:
        with self._lock:
            self._subs = tuple(s for s in self._subs if s is not sub)

    @property
    def n_clients(self) -> int:
        return len(self._subs)

    def emit(self, tick: Tick) -> None:
        subs = self._subs
        if not subs:
            return
        self.send_text(tick.to_json(), subs)

    def send_text(self, text: str, subs: Sequence[Subscription] | None = None) -> None:
        by_loop: dict[asyncio.AbstractEventLoop, list[Subscription]] = {}
        for sub in self._subs if subs is None else subs:
            by_loop.setdefault(sub.loop, []).append(sub)
        for loop, group in by_loop.items():
            try:
                loop.call_soon_threadsafe(_deliver, group, text)
            except RuntimeError:  # that event loop has closed: its clients are gone
                for sub in group:
                    self.unsubscribe(sub)


def _deliver(group: list[Subscription], text: str) -> None:
    for sub in group:
        sub._put(text)


# -- LSL outlet of the commands --------------------------------------------------------------
class LslCommandOutlet:
    """Publishes every tick's command (D float32 channels, one per DOF) as an LSL stream.

    Args:
        dof_names: channel labels.
        rate_hz: the loop rate (the stream's nominal rate).
        name, stream_type, source_id: the stream's identity.
    """

    def __init__(
        self,
        dof_names: Sequence[str],
        rate_hz: float,
        *,
        name: str = "handtune-commands",
        stream_type: str = "Control",
        source_id: str = "handtune-live",
    ):
        self.dof_names = tuple(dof_names)
        self.rate_hz = float(rate_hz)
        self.name, self.stream_type, self.source_id = name, stream_type, source_id
        self._outlet: Any = None

    def open(self) -> LslCommandOutlet:
        import pylsl

        info = pylsl.StreamInfo(
            self.name, self.stream_type, len(self.dof_names), self.rate_hz,
            pylsl.cf_float32, self.source_id,
        )
        channels = info.desc().append_child("channels")
        for dof in self.dof_names:
            ch = channels.append_child("channel")
            ch.append_child_value("label", dof)
            ch.append_child_value("unit", "normalized")
        self._outlet = pylsl.StreamOutlet(info)
        return self

    def emit(self, tick: Tick) -> None:
        if self._outlet is not None:
            self._outlet.push_sample(tick.command.tolist())

    def close(self) -> None:
        self._outlet = None  # the outlet is destroyed with its last reference


# -- the viser hand --------------------------------------------------------------------------
class ViewerSink:
    """Shows each tick's command on the viser hand (target hand and feedback spheres too).

    Args:
        viewer: a :class:`handtune.viewer.Viewer` (anything with ``show(values, target,
            window)`` taking DOF-name mappings).
        dof_names: the decoder's DOFs, mapped by name onto the hand's.
        window: half-width of the feedback window (green inside).
    """

    def __init__(self, viewer: Any, dof_names: Sequence[str], window: float = HOLD_WINDOW):
        self.viewer = viewer
        self.dof_names = tuple(dof_names)
        self.window = float(window)

    def emit(self, tick: Tick) -> None:
        names = self.dof_names
        command = dict(zip(names, tick.command.tolist()))
        target = None if tick.target is None else dict(zip(names, tick.target.tolist()))
        self.viewer.show(command, target, self.window)

    def rest(self) -> None:
        """Put the hand at rest without a target (when the loop stops)."""
        self.viewer.show(dict.fromkeys(self.dof_names, 0.0), None, self.window)


# -- recorder --------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True, eq=False)
class Recording:
    """Arrays of recorded ticks: seq (n,), t (n,), raw / output / command / target (n, D)
    (target NaN where none was shown)."""

    seq: np.ndarray
    t: np.ndarray
    raw: np.ndarray
    output: np.ndarray
    command: np.ndarray
    target: np.ndarray


class Recorder:
    """Keeps every tick it is given (for tasks, tests and benchmarks)."""

    def __init__(self) -> None:
        self.ticks: list[Tick] = []

    def emit(self, tick: Tick) -> None:
        self.ticks.append(tick)

    def recording(self) -> Recording:
        ticks = list(self.ticks)
        if not ticks:
            empty = np.zeros((0, 0))
            return Recording(np.zeros(0, int), np.zeros(0), empty, empty, empty, empty)
        nan = np.full(len(ticks[0].command), np.nan)
        return Recording(
            seq=np.array([k.seq for k in ticks]),
            t=np.array([k.t for k in ticks]),
            raw=np.stack([k.raw for k in ticks]),
            output=np.stack([k.output for k in ticks]),
            command=np.stack([k.command for k in ticks]),
            target=np.stack([nan if k.target is None else k.target for k in ticks]),
        )
