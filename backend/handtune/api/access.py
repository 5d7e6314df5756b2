"""Who is asking: the principal behind an API token or a browser session, checked in memory on
every request, with the idle time-out (docs/security.md, "Sessions and tokens").

The store is the record (:class:`~handtune.store.UserRepository`); this is its cache for the
event loop, which must never wait for the database. It is reloaded after every change this
server makes (at once: a revoked token is refused by the next request) and whenever another
connection committed (a ``handtune users`` command, another server), which :meth:`maintain`
notices within a second from SQLite's ``data_version``. Last activity is kept here and written
to the store in batches.
"""

from __future__ import annotations

import dataclasses
import logging
import secrets
import threading
import time
from collections.abc import Callable
from datetime import UTC, datetime
from typing import Any

from ..store import UserRepository, secret_hash

log = logging.getLogger(__name__)

RANK = {"viewer": 0, "clinician": 1, "admin": 2}
PERSIST_EVERY_S = 30.0  # last activity of sessions and tokens reaches the store this often
ENDED_KEPT_S = 24 * 3600.0  # how long a browser is told why its session ended
SYSTEM = {"actor": "system", "user": None, "source": "system", "note": None}


@dataclasses.dataclass(frozen=True)
class Principal:
    """A signed-in account as one request presents it.

    Attributes:
        via: ``token`` (bearer header or ``?token=``), ``cookie`` (a token in the
            ``handtune_token`` cookie) or ``session`` (a browser signed in).
        token_id: the API token's id (``via`` token or cookie, or the token a session was
            opened with).
        session_id: the browser session's id (``via`` session).
    """

    username: str
    role: str
    via: str
    token_id: str | None = None
    session_id: str | None = None

    def may(self, role: str) -> bool:
        """Whether this principal has ``role`` or a higher one."""
        return RANK[self.role] >= RANK[role]


@dataclasses.dataclass
class _Session:
    id: str
    username: str
    token_id: str | None
    created: float  # epoch seconds
    last_active: float


def _epoch(text: str) -> float:
    return datetime.fromisoformat(text).timestamp()


def duration(seconds: float) -> str:
    """``"15 min"``, ``"12 h"``, ``"2 s"``: a time-out as people say it."""
    if seconds >= 3600 and seconds % 3600 == 0:
        return f"{seconds / 3600:g} h"
    if seconds >= 60:
        return f"{seconds / 60:g} min"
    return f"{seconds:g} s"


def _iso(moment: float) -> str:
    return datetime.fromtimestamp(moment, UTC).strftime("%Y-%m-%dT%H:%M:%S.%fZ")


class AccessControl:
    """The accounts, tokens and sessions the per-request check needs, and the idle rules.

    Args:
        users: the store's accounts.
        idle_s: a session ends after this long without activity.
        max_s: and this long after it began, whatever the activity.
        clock: wall-clock seconds (tests pass their own).
    """

    def __init__(self, users: UserRepository, *, idle_s: float, max_s: float,
                 clock: Callable[[], float] = time.time):
        self.users = users
        self.idle_s, self.max_s, self.clock = float(idle_s), float(max_s), clock
        self._lock = threading.Lock()
        self._accounts: dict[str, dict[str, Any]] = {}
        self._tokens: dict[str, dict[str, Any]] = {}  # sha256 -> token row
        self._sessions: dict[str, _Session] = {}  # sha256 -> session
        self._by_session_id: dict[str, str] = {}  # session id -> sha256
        self._ended: dict[str, str] = {}  # sha256 -> why the session ended (recent ones)
        self._token_used: dict[str, float] = {}
        self._persisted: dict[str, float] = {}
        self._version: int | None = None
        self._last_persist = 0.0

    # -- loading ---------------------------------------------------------------------------
    def load(self) -> None:
        """Read accounts, tokens and open sessions from the store (blocking: call it in a
        thread); the activity known here is kept where it is newer."""
        version = self.users.data_version()
        users, tokens, sessions, ended = self.users.snapshot(
            ended_since=_iso(self.clock() - ENDED_KEPT_S))
        with self._lock:
            self._ended = ended
            known = {s.id: s.last_active for s in self._sessions.values()}
            self._accounts = {u["username"]: u for u in users}
            self._tokens = {t["hash"]: t for t in tokens}
            self._sessions = {}
            for s in sessions:
                last = max(_epoch(s["last_seen"]), known.get(s["id"], 0.0))
                self._sessions[s["hash"]] = _Session(s["id"], s["username"], s["token_id"],
                                                     _epoch(s["created"]), last)
            self._by_session_id = {s.id: h for h, s in self._sessions.items()}
            self._version = version

    def maintain(self) -> None:
        """Once a second, in a thread: reload when another connection changed the store, end
        sessions that timed out (audited ``auth.timeout``), and now and then record the last
        activity of sessions and tokens."""
        if self.users.data_version() != self._version:
            self.load()
        self.expire()
        now = self.clock()
        if now - self._last_persist >= PERSIST_EVERY_S:
            self.persist()

    def persist(self) -> None:
        """Write the last activity of sessions and the last use of tokens that changed."""
        self._last_persist = self.clock()
        with self._lock:
            sessions = {s.id: s.last_active for s in self._sessions.values()
                        if self._persisted.get(s.id) != s.last_active}
            tokens = dict(self._token_used)
            self._token_used.clear()
        try:
            self.users.touch({i: _iso(t) for i, t in sessions.items()},
                             {i: _iso(t) for i, t in tokens.items()})
        except Exception:  # activity is a convenience; never let it break the maintenance
            log.exception("could not record session activity")
            return
        with self._lock:
            self._persisted.update(sessions)

    # -- the per-request checks (event loop: memory only) ----------------------------------
    def account(self, username: str) -> dict[str, Any] | None:
        return self._accounts.get(username)

    def by_token(self, token: str, via: str = "token") -> Principal | None:
        """The principal of an API token (None: unknown, revoked, or its account is disabled
        or gone)."""
        row = self._tokens.get(secret_hash(token))
        if row is None:
            return None
        account = self._accounts.get(row["username"])
        if account is None or account["disabled"]:
            return None
        self._token_used[row["id"]] = self.clock()
        return Principal(row["username"], account["role"], via, token_id=row["id"])

    def by_session(self, cookie: str, idle_hint: float | None = None
                   ) -> tuple[Principal | None, str]:
        """The principal of a session cookie, or None and why not.

        ``idle_hint`` is the page's own count of seconds since the person last touched it
        (``X-Handtune-Idle``, sent with the page's background polls): the request then counts
        as activity of that moment, so polling never keeps an idle session open. Without it
        the request itself is the activity. A session idle for longer than ``idle_s``, or
        older than ``max_s``, is refused even if this request is active."""
        key = secret_hash(cookie)
        now = self.clock()
        with self._lock:
            session = self._sessions.get(key)
            if session is None:
                why = self._ended.get(key)
                return None, (f"the session ended ({why}); sign in again" if why else
                              "signed out (the session ended or is unknown); sign in again")
            account = self._accounts.get(session.username)
            if account is None or account["disabled"]:
                return None, f"account {session.username!r} is disabled"
            if now - session.created > self.max_s:
                return None, (f"signed out: sessions last at most {duration(self.max_s)}; "
                              "sign in again")
            if now - session.last_active > self.idle_s:
                return None, (f"signed out after {duration(self.idle_s)} without activity; "
                              "sign in again")
            if idle_hint is None:
                session.last_active = now
            else:
                session.last_active = max(session.last_active, now - max(0.0, idle_hint))
            if now - session.last_active > self.idle_s:
                return None, (f"signed out after {duration(self.idle_s)} without activity; "
                              "sign in again")
            return Principal(session.username, account["role"], "session",
                             token_id=session.token_id, session_id=session.id), ""

    def still_valid(self, principal: Principal) -> bool:
        """Whether ``principal`` would still be let in (a WebSocket asks every second)."""
        account = self._accounts.get(principal.username)
        if account is None or account["disabled"] or account["role"] != principal.role:
            return False
        if principal.session_id is not None:
            with self._lock:
                key = self._by_session_id.get(principal.session_id)
                session = self._sessions.get(key) if key else None
                if session is None:
                    return False
                now = self.clock()
                return (now - session.last_active <= self.idle_s
                        and now - session.created <= self.max_s)
        if principal.token_id is not None:
            return any(t["id"] == principal.token_id for t in self._tokens.values())
        return True

    def idle_left(self, principal: Principal) -> float | None:
        """Seconds until the session signs out when nothing happens (None: not a session)."""
        if principal.session_id is None:
            return None
        with self._lock:
            key = self._by_session_id.get(principal.session_id)
            session = self._sessions.get(key) if key else None
            if session is None:
                return 0.0
            now = self.clock()
            return max(0.0, min(session.last_active + self.idle_s, session.created + self.max_s)
                       - now)

    # -- changes (blocking: call in a thread) ------------------------------------------------
    def open_session(self, username: str, *, by: dict[str, Any], token_id: str | None = None,
                     address: str | None = None, reason: str | None = None) -> str:
        """Sign a browser in: a new session (audited ``auth.login``); returns the cookie."""
        cookie = secrets.token_urlsafe(32)
        self.users.open_session(secret_hash(cookie), username, by=by, token_id=token_id,
                                address=address, reason=reason)
        self.load()
        return cookie

    def end_session(self, principal: Principal, reason: str, *, by: dict[str, Any]) -> bool:
        ended = principal.session_id is not None and self.users.end_session(
            principal.session_id, reason, by=by)
        self.load()
        return ended

    def expire(self) -> list[str]:
        """End the sessions past their idle or maximum time (audited ``auth.timeout``, by the
        system, naming the account); returns their ids."""
        now = self.clock()
        with self._lock:
            due = [(s, "idle" if now - s.last_active > self.idle_s else "maximum length")
                   for s in self._sessions.values()
                   if now - s.last_active > self.idle_s or now - s.created > self.max_s]
        for session, why in due:
            reason = (f"signed out after {duration(self.idle_s)} without activity"
                      if why == "idle" else
                      f"signed out after {duration(self.max_s)} (maximum length)")
            try:
                self.users.end_session(session.id, reason, path="auth.timeout",
                                       by={**SYSTEM, "user": session.username})
            except Exception:
                log.exception("could not end session %s", session.id)
        if due:
            self.load()
        return [s.id for s, _ in due]


# Where the middleware leaves the request's principal (None: none presented, a public path).
PRINCIPAL = "handtune.principal"


def principal_of(scope: dict[str, Any]) -> Principal | None:
    return scope.get(PRINCIPAL)
