"""Clocks for the live loop: real time on ``time.perf_counter`` and a virtual clock that
jumps to each deadline, so a whole hand-matching task runs in seconds with the same tick code."""

from __future__ import annotations

import threading
import time
from typing import Protocol


class Clock(Protocol):
    def now(self) -> float:
        """Seconds on a monotonic scale."""

    def wait_until(self, deadline: float, stop: threading.Event) -> bool:
        """Block until ``deadline`` (or until ``stop`` is set); return ``stop.is_set()``."""


class RealClock:
    """Monotonic real time. Waiting blocks on the stop event with a timeout: no busy polling,
    and a stop wakes the loop at once."""

    realtime = True

    def now(self) -> float:
        return time.perf_counter()

    def wait_until(self, deadline: float, stop: threading.Event) -> bool:
        remaining = deadline - time.perf_counter()
        if remaining > 0:
            stop.wait(remaining)
        return stop.is_set()


class VirtualClock:
    """Simulated time: waiting moves the clock to the deadline instantly."""

    realtime = False

    YIELD_S = 0.005  # wall time between two yields (the interpreter's switch interval)

    def __init__(self, start: float = 0.0):
        self._t = float(start)
        self._yielded = time.perf_counter()

    def now(self) -> float:
        return self._t

    def wait_until(self, deadline: float, stop: threading.Event) -> bool:
        self._t = max(self._t, float(deadline))
        # Let other threads (a real-time loop) have the interpreter now and then: a yield
        # every tick gave the core away each tick on a busy machine (~0.2 ms a tick).
        now = time.perf_counter()
        if now - self._yielded >= self.YIELD_S:
            time.sleep(0)
            self._yielded = now
        return stop.is_set()

    def advance(self, seconds: float) -> None:
        """Let simulated time pass (e.g. to model a slow tick)."""
        self._t += float(seconds)
