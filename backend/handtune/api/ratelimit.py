"""Failed sign-ins, counted per account name and per client address in a sliding window
(docs/security.md, "Sign-in"): past the limit a sign-in is refused with 429 before the
password is even checked, so guessing costs the attacker the window, not the server a hash.

An attempt is counted when it begins, before the Argon2 work, in one step with the check
(:meth:`LoginLimiter.begin`): 200 sign-ins sent at once reach the password check at most
``per_user`` times for one account (issue 30: the count used to come after the hash, so every
one of them passed the check before the first failure was known). A right password takes its
attempt back."""

from __future__ import annotations

import collections
import dataclasses
import math
import threading
import time
from collections.abc import Callable

KINDS = ("user", "address")
MAX_KEYS = 100_000  # names and addresses remembered at once (memory stays bounded)


@dataclasses.dataclass(frozen=True)
class Blocked:
    """A refused sign-in: ``what`` is ``"user"`` or ``"address"``; ``first`` whether this is
    the first refusal of this window (the one to audit: a flood of refusals must not flood
    the audit log)."""

    what: str
    retry_after_s: int
    first: bool


class Attempt:
    """A sign-in that may check its password: counted as a failure from the start, until
    :meth:`succeeded` or :meth:`release` takes it back."""

    def __init__(self, limiter: LoginLimiter, username: str, address: str, at: float):
        self._limiter, self.username, self.address, self._at = limiter, username, address, at
        self._open = True

    def failed(self) -> None:
        """The password was wrong: the attempt stays counted."""
        self._open = False

    def succeeded(self) -> None:
        """The password was right: the attempt is taken back and the account's count cleared
        (not the address's)."""
        if self._open:
            self._open = False
            self._limiter._take_back(self, kinds=("address",))
            self._limiter.succeeded(self.username)

    def release(self) -> None:
        """The answer did not depend on the password being wrong (e.g. a disabled account
        with the right one): the attempt is taken back, nothing else changes."""
        if self._open:
            self._open = False
            self._limiter._take_back(self, kinds=KINDS)


class LoginLimiter:
    """Args: ``per_user`` and ``per_address`` failures allowed within ``window_s``."""

    def __init__(self, per_user: int, per_address: int, window_s: float,
                 clock: Callable[[], float] = time.monotonic):
        self.limits = {"user": per_user, "address": per_address}
        self.window_s, self.clock = float(window_s), clock
        self._lock = threading.Lock()
        # least recently failed first (an LRU), so that forgetting the oldest is O(1)
        self._failures: collections.OrderedDict[tuple[str, str], collections.deque[float]] = \
            collections.OrderedDict()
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

    def _blocked(self, username: str, address: str, now: float) -> Blocked | None:
        for kind, value in zip(KINDS, (username, address), strict=True):
            key = (kind, value)
            times = self._recent(key, now)
            if len(times) >= self.limits[kind]:
                wait = max(1, math.ceil(self.window_s - (now - times[0])))
                first = key not in self._refused_since
                self._refused_since.setdefault(key, now)
                return Blocked(kind, wait, first)
        return None

    def _count(self, username: str, address: str, now: float) -> None:
        for key in zip(KINDS, (username, address), strict=True):
            self._recent(key, now)
            self._failures.setdefault(key, collections.deque()).append(now)
            self._failures.move_to_end(key)
        while len(self._failures) > MAX_KEYS:  # many names from many addresses: forget the oldest
            oldest, _ = self._failures.popitem(last=False)
            self._refused_since.pop(oldest, None)

    def begin(self, username: str, address: str) -> Attempt | Blocked:
        """Check and count in one step: a :class:`Blocked` when the account or the address
        is over its limit, else an :class:`Attempt`, already counted as a failure (call its
        ``failed``, ``succeeded`` or ``release`` once the password is checked)."""
        now = self.clock()
        with self._lock:
            blocked = self._blocked(username, address, now)
            if blocked is not None:
                return blocked
            self._count(username, address, now)
        return Attempt(self, username, address, now)

    def _take_back(self, attempt: Attempt, kinds: tuple[str, ...]) -> None:
        with self._lock:
            for kind in kinds:
                value = attempt.username if kind == "user" else attempt.address
                times = self._failures.get((kind, value))
                if times is None:
                    continue
                try:
                    times.remove(attempt._at)  # an equal time of another attempt is as good
                except ValueError:
                    continue  # already out of the window
                if not times:
                    del self._failures[(kind, value)]
                    self._refused_since.pop((kind, value), None)

    def blocked(self, username: str, address: str) -> tuple[str, int, bool] | None:
        """None when a sign-in may be tried; else ``(what, retry_after_s, first)`` (see
        :class:`Blocked`). Checks without counting: a sign-in uses :meth:`begin`."""
        with self._lock:
            found = self._blocked(username, address, self.clock())
        return None if found is None else (found.what, found.retry_after_s, found.first)

    def failed(self, username: str, address: str) -> None:
        """Count a failure that was not begun with :meth:`begin`."""
        with self._lock:
            self._count(username, address, self.clock())

    def succeeded(self, username: str) -> None:
        """A correct password clears the account's count (not the address's)."""
        with self._lock:
            self._failures.pop(("user", username), None)
            self._refused_since.pop(("user", username), None)
