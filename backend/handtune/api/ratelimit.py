"""Failed sign-ins, counted per account name and per client address in a sliding window
(docs/security.md, "Sign-in"): past the limit a sign-in is refused with 429 before the
password is even checked, so guessing costs the attacker the window, not the server a hash."""

from __future__ import annotations

import collections
import math
import threading
import time
from collections.abc import Callable


class LoginLimiter:
    """Args: ``per_user`` and ``per_address`` failures allowed within ``window_s``."""

    def __init__(self, per_user: int, per_address: int, window_s: float,
                 clock: Callable[[], float] = time.monotonic):
        self.limits = {"user": per_user, "address": per_address}
        self.window_s, self.clock = float(window_s), clock
        self._lock = threading.Lock()
        self._failures: dict[tuple[str, str], collections.deque[float]] = {}
        self._refused_since: dict[tuple[str, str], float] = {}

    def _recent(self, key: tuple[str, str], now: float) -> collections.deque[float]:
        times = self._failures.get(key)
        if times is None:
            return collections.deque()
        while times and now - times[0] >= self.window_s:
            times.popleft()
        if not times:
            del self._failures[key]
            self._refused_since.pop(key, None)
        return times

    def blocked(self, username: str, address: str) -> tuple[str, int, bool] | None:
        """None when a sign-in may be tried; else ``(what, retry_after_s, first)``: ``what``
        is ``"user"`` or ``"address"``, and ``first`` whether this is the first refusal of
        this window (the one to audit: a flood of refusals must not flood the audit log)."""
        now = self.clock()
        with self._lock:
            for kind, value in (("user", username), ("address", address)):
                key = (kind, value)
                times = self._recent(key, now)
                if len(times) >= self.limits[kind]:
                    wait = max(1, math.ceil(self.window_s - (now - times[0])))
                    first = key not in self._refused_since
                    self._refused_since.setdefault(key, now)
                    return kind, wait, first
        return None

    def failed(self, username: str, address: str) -> None:
        now = self.clock()
        with self._lock:
            for key in (("user", username), ("address", address)):
                self._recent(key, now)
                self._failures.setdefault(key, collections.deque()).append(now)
            if len(self._failures) > 100_000:  # many names from many addresses: forget the oldest
                oldest = min(self._failures, key=lambda k: self._failures[k][-1])
                self._failures.pop(oldest, None)

    def succeeded(self, username: str) -> None:
        """A correct password clears the account's count (not the address's)."""
        with self._lock:
            self._failures.pop(("user", username), None)
            self._refused_since.pop(("user", username), None)
