"""Accounts: users with a role and a disabled flag, their API tokens and their browser
sessions (docs/security.md, "Accounts").

Passwords arrive here already hashed (:mod:`handtune.passwords`: Argon2id is slow on purpose
and must not run inside a transaction); tokens and session cookies are stored as their sha256
only (:func:`secret_hash`): both are 256-bit random values, for which a fast hash is enough
and lets every request be checked in microseconds. Every change is one transaction that also
chains an audit event (``kind`` ``event``) naming who made it: ``by`` is the keyword arguments
of :meth:`~.audit.AuditLog.event` that say who (``actor``, ``user``, ``source``, ``note``).
"""

from __future__ import annotations

import hashlib
import re
import sqlite3
from collections.abc import Mapping
from typing import Any

from ..errors import Refused
from .audit import AuditLog
from .db import Database, new_id, utc_now
from .errors import NotFound

ROLES = ("viewer", "clinician", "admin")  # each may do what the one before it may, and more
USERNAME = re.compile(r"^[a-z0-9][a-z0-9._@-]{0,63}$")
TOKEN_NAME_MAX = 100

By = Mapping[str, Any]  # actor, user, source, note: who, for the audit event


def secret_hash(secret: str) -> str:
    """sha256 (hex) of a token or session cookie: what the store keeps instead of it."""
    return hashlib.sha256(secret.encode("utf-8", "surrogatepass")).hexdigest()


def check_username(username: object) -> str:
    if not isinstance(username, str) or not USERNAME.match(username):
        raise Refused(422, f"username: {username!r} must be 1-64 lower-case letters, digits or "
                           ". _ @ -, starting with a letter or digit")
    return username


def check_role(role: object) -> str:
    if role not in ROLES:
        raise Refused(422, f"role: expected one of {list(ROLES)}, got {role!r}")
    return str(role)


def _user_row(r: sqlite3.Row) -> dict[str, Any]:
    return {"username": r["username"], "role": r["role"], "disabled": bool(r["disabled"]),
            "password_set": r["password"] is not None, "created": r["created"],
            "updated": r["updated"]}


def _token_row(r: sqlite3.Row) -> dict[str, Any]:
    return {"id": r["id"], "username": r["username"], "name": r["name"],
            "created": r["created"], "last_used": r["last_used"], "revoked": r["revoked"]}


def _session_row(r: sqlite3.Row) -> dict[str, Any]:
    return {key: r[key] for key in ("id", "hash", "username", "token_id", "address",
                                    "created", "last_seen", "ended", "end_reason")}


class UserRepository:
    """The ``users``, ``api_tokens`` and ``auth_sessions`` tables."""

    def __init__(self, db: Database, audit: AuditLog):
        self.db = db
        self.audit = audit

    # -- users ------------------------------------------------------------------------------
    def count(self) -> int:
        with self.db.read() as c:
            return c.execute("SELECT COUNT(*) FROM users").fetchone()[0]

    def all(self) -> list[dict[str, Any]]:
        """Every account (never its password hash), by name."""
        with self.db.read() as c:
            rows = c.execute("SELECT * FROM users ORDER BY username").fetchall()
        return [_user_row(r) for r in rows]

    def overview(self) -> list[dict[str, Any]]:
        """Every account with its ``last_sign_in`` (None: never), ``open_sessions`` and
        ``tokens`` (unrevoked), by name: the page's accounts table."""
        with self.db.read() as c:
            rows = c.execute(
                "SELECT u.*, (SELECT MAX(created) FROM auth_sessions s WHERE s.username = "
                "u.username) AS last_sign_in, (SELECT COUNT(*) FROM auth_sessions s WHERE "
                "s.username = u.username AND s.ended IS NULL) AS open_sessions, (SELECT "
                "COUNT(*) FROM api_tokens t WHERE t.username = u.username AND t.revoked IS "
                "NULL) AS tokens FROM users u ORDER BY u.username").fetchall()
        return [{**_user_row(r), "last_sign_in": r["last_sign_in"],
                 "open_sessions": r["open_sessions"], "tokens": r["tokens"]} for r in rows]

    def sign_ins(self, username: str, limit: int = 50) -> list[dict[str, Any]]:
        """An account's browser sessions, newest first: when it signed in, ``with`` what
        (``password`` or ``token link``), from where, when it was last active, and when and
        why it ended (None: still open). Never the cookie's hash."""
        self.get(username)  # 404 for an unknown account
        with self.db.read() as c:
            rows = c.execute("SELECT * FROM auth_sessions WHERE username = ? ORDER BY created "
                             "DESC, id DESC LIMIT ?", (username, int(limit))).fetchall()
        return [{**{k: v for k, v in _session_row(r).items() if k != "hash"},
                 "with": "token link" if r["token_id"] else "password"} for r in rows]

    def revoke_tokens(self, username: str, ids: list[str] | None, *, by: By,
                      reason: str | None = None) -> list[dict[str, Any]]:
        """Revoke an account's tokens (``ids``; None: every unrevoked one), each audited as
        ``auth.token_revoked``, and end the sessions opened with them; one transaction. A
        token of another account, unknown or revoked already: 404 / 409, nothing revoked."""
        self.get(username)
        now = utc_now()
        with self.db.write() as c:
            rows = c.execute("SELECT * FROM api_tokens WHERE username = ? ORDER BY created, id",
                             (username,)).fetchall()
            mine = {r["id"]: r for r in rows}
            if ids is None:
                chosen = [r for r in rows if r["revoked"] is None]
            else:
                chosen = []
                for ident in dict.fromkeys(ids):
                    if ident not in mine:
                        raise NotFound("token", ident)
                    if mine[ident]["revoked"] is not None:
                        raise Refused(409, f"token {ident!r} was revoked at "
                                           f"{mine[ident]['revoked']}")
                    chosen.append(mine[ident])
            for r in chosen:
                c.execute("UPDATE api_tokens SET revoked = ? WHERE id = ?", (now, r["id"]))
                self.audit.event(c, now, "auth.token_revoked", reason=reason,
                                 old={"id": r["id"], "name": r["name"], "owner": username},
                                 **{**by, "note": _join(by.get("note"), f"account {username}")})
                for s in c.execute("SELECT id FROM auth_sessions WHERE token_id = ? AND ended "
                                   "IS NULL", (r["id"],)).fetchall():
                    self._end(c, now, s["id"], "token revoked")
        return [self.token(r["id"]) for r in chosen]

    def end_sessions(self, username: str, *, by: By, reason: str | None = None,
                     keep: str | None = None) -> int:
        """Sign an account out everywhere (its open sessions but ``keep``), each audited as
        ``auth.logout``; returns how many ended."""
        self.get(username)
        now = utc_now()
        with self.db.write() as c:
            before = c.execute("SELECT COUNT(*) FROM auth_sessions WHERE username = ? AND ended "
                               "IS NULL AND id IS NOT ?", (username, keep)).fetchone()[0]
            self._end_sessions(c, now, username, "signed out by an administrator", by,
                               keep=keep, audit_reason=reason)
        return before

    def get(self, username: str) -> dict[str, Any]:
        with self.db.read() as c:
            row = c.execute("SELECT * FROM users WHERE username = ?", (username,)).fetchone()
        if row is None:
            raise NotFound("user", username)
        return _user_row(row)

    def password_hash(self, username: str) -> str | None:
        """The stored Argon2id hash; None for an unknown account or one without a password."""
        with self.db.read() as c:
            row = c.execute("SELECT password FROM users WHERE username = ?",
                            (username,)).fetchone()
        return None if row is None else row["password"]

    def add(self, username: str, role: str, password_hash: str | None, *, by: By | None,
            reason: str | None = None) -> dict[str, Any]:
        """A new account (409 when the name is taken); ``by`` None: not audited (the first
        start's ``admin``, which the server log reports)."""
        check_username(username)
        check_role(role)
        now = utc_now()
        with self.db.write() as c:
            if c.execute("SELECT 1 FROM users WHERE username = ?", (username,)).fetchone():
                raise Refused(409, f"user {username!r} already exists")
            c.execute("INSERT INTO users (username, role, password, disabled, created, updated) "
                      "VALUES (?, ?, ?, 0, ?, ?)", (username, role, password_hash, now, now))
            if by is not None:
                self.audit.event(c, now, "users.add", new={"username": username, "role": role},
                                 reason=reason, **by)
        return self.get(username)

    def update(self, username: str, *, by: By, role: str | None = None,
               disabled: bool | None = None, password_hash: str | None = None,
               reason: str | None = None, keep_session: str | None = None) -> dict[str, Any]:
        """Change role, disabled flag or password. Disabling, or a new password, ends the
        account's browser sessions (all but ``keep_session``, the caller's own); disabling
        makes its tokens useless while it stays disabled. The last enabled admin can be
        neither demoted nor disabled (409)."""
        if role is not None:
            check_role(role)
        now = utc_now()
        with self.db.write() as c:
            row = c.execute("SELECT * FROM users WHERE username = ?", (username,)).fetchone()
            if row is None:
                raise NotFound("user", username)
            old = {"role": row["role"], "disabled": bool(row["disabled"])}
            new = {"role": role if role is not None else row["role"],
                   "disabled": bool(disabled) if disabled is not None else old["disabled"]}
            was_admin = old["role"] == "admin" and not old["disabled"]
            if was_admin and (new["role"] != "admin" or new["disabled"]):
                others = c.execute("SELECT COUNT(*) FROM users WHERE role = 'admin' AND "
                                   "disabled = 0 AND username != ?", (username,)).fetchone()[0]
                if not others:
                    raise Refused(409, f"user {username!r} is the last enabled admin: make "
                                       "another admin first")
            changes = []
            for key in ("role", "disabled"):
                if new[key] != old[key]:
                    changes.append((f"users.{key}", old[key], new[key]))
            if password_hash is not None:
                changes.append(("users.password", None, "changed"))
            if not changes:
                return _user_row(row)
            c.execute("UPDATE users SET role = ?, disabled = ?, password = COALESCE(?, password),"
                      " updated = ? WHERE username = ?",
                      (new["role"], int(new["disabled"]), password_hash, now, username))
            for path, before, after in changes:
                self.audit.event(c, now, path, old=before, new=after, reason=reason,
                                 **{**by, "note": _join(by.get("note"), f"account {username}")})
            if new["disabled"] and not old["disabled"]:
                self._end_sessions(c, now, username, "account disabled", by)
            elif password_hash is not None:
                self._end_sessions(c, now, username, "password changed", by, keep=keep_session)
        return self.get(username)

    # -- API tokens ---------------------------------------------------------------------------
    def add_token(self, username: str, name: str, token_hash: str, *, by: By | None,
                  reason: str | None = None) -> dict[str, Any]:
        """Record a token (only its hash); ``by`` None: not audited (the first start's
        printed token, which the server log reports)."""
        if not isinstance(name, str) or not name.strip() or len(name) > TOKEN_NAME_MAX:
            raise Refused(422, f"name: 1-{TOKEN_NAME_MAX} characters")
        ident, now = new_id("tok"), utc_now()
        with self.db.write() as c:
            if c.execute("SELECT 1 FROM users WHERE username = ?", (username,)).fetchone() is None:
                raise NotFound("user", username)
            c.execute("INSERT INTO api_tokens (id, username, name, hash, created) "
                      "VALUES (?, ?, ?, ?, ?)", (ident, username, name.strip(), token_hash, now))
            if by is not None:
                self.audit.event(c, now, "auth.token_created", reason=reason,
                                 new={"id": ident, "name": name.strip(), "owner": username}, **by)
        return self.token(ident)

    def token(self, ident: str) -> dict[str, Any]:
        with self.db.read() as c:
            row = c.execute("SELECT * FROM api_tokens WHERE id = ?", (ident,)).fetchone()
        if row is None:
            raise NotFound("token", ident)
        return _token_row(row)

    def token_by_hash(self, token_hash: str) -> dict[str, Any] | None:
        with self.db.read() as c:
            row = c.execute("SELECT * FROM api_tokens WHERE hash = ?", (token_hash,)).fetchone()
        return None if row is None else _token_row(row)

    def tokens(self, username: str | None = None) -> list[dict[str, Any]]:
        """Tokens (never their value or hash), oldest first; only ``username``'s when given."""
        query, args = "SELECT * FROM api_tokens", []
        if username is not None:
            query += " WHERE username = ?"
            args.append(username)
        with self.db.read() as c:
            rows = c.execute(query + " ORDER BY created, id", args).fetchall()
        return [_token_row(r) for r in rows]

    def revoke_token(self, ident: str, *, by: By, reason: str | None = None) -> dict[str, Any]:
        """Revoke a token (404 when unknown, 409 when revoked already) and end the browser
        sessions opened with it."""
        now = utc_now()
        with self.db.write() as c:
            row = c.execute("SELECT * FROM api_tokens WHERE id = ?", (ident,)).fetchone()
            if row is None:
                raise NotFound("token", ident)
            if row["revoked"] is not None:
                raise Refused(409, f"token {ident!r} was revoked at {row['revoked']}")
            c.execute("UPDATE api_tokens SET revoked = ? WHERE id = ?", (now, ident))
            self.audit.event(c, now, "auth.token_revoked", reason=reason,
                             old={"id": ident, "name": row["name"], "owner": row["username"]},
                             **by)
            for s in c.execute("SELECT id FROM auth_sessions WHERE token_id = ? AND ended IS "
                               "NULL", (ident,)).fetchall():
                self._end(c, now, s["id"], "token revoked")
        return self.token(ident)

    # -- browser sessions ---------------------------------------------------------------------
    def open_session(self, session_hash: str, username: str, *, by: By,
                     token_id: str | None = None, address: str | None = None,
                     reason: str | None = None) -> dict[str, Any]:
        """A signed-in browser (audited as ``auth.login``)."""
        ident, now = new_id("ses"), utc_now()
        with self.db.write() as c:
            c.execute("INSERT INTO auth_sessions (id, hash, username, token_id, address, created,"
                      " last_seen) VALUES (?, ?, ?, ?, ?, ?, ?)",
                      (ident, session_hash, username, token_id, address, now, now))
            how = "token link" if token_id else "password"
            self.audit.event(c, now, "auth.login", reason=reason,
                             new={"session": ident, "with": how, "address": address}, **by)
            row = c.execute("SELECT * FROM auth_sessions WHERE id = ?", (ident,)).fetchone()
        return _session_row(row)

    def end_session(self, ident: str, reason: str, *, by: By,
                    path: str = "auth.logout") -> bool:
        """End an open session (audited as ``path``: ``auth.logout`` or ``auth.timeout``);
        False when it had ended already."""
        now = utc_now()
        with self.db.write() as c:
            row = c.execute("SELECT * FROM auth_sessions WHERE id = ?", (ident,)).fetchone()
            if row is None or row["ended"] is not None:
                return False
            self._end(c, now, ident, reason)
            self.audit.event(c, now, path, reason=reason,
                             old={"session": ident, "since": row["created"]}, **by)
        return True

    def sessions(self, *, open_only: bool = True) -> list[dict[str, Any]]:
        query = "SELECT * FROM auth_sessions"
        if open_only:
            query += " WHERE ended IS NULL"
        with self.db.read() as c:
            return [_session_row(r) for r in c.execute(query + " ORDER BY created").fetchall()]

    def touch(self, sessions: Mapping[str, str], tokens: Mapping[str, str]) -> None:
        """Record when sessions were last active and tokens last used (``{id: time}``); not
        audited (it changes nothing anyone relies on)."""
        if not sessions and not tokens:
            return
        with self.db.write() as c:
            c.executemany("UPDATE auth_sessions SET last_seen = MAX(last_seen, ?) WHERE id = ?",
                          [(t, i) for i, t in sessions.items()])
            c.executemany("UPDATE api_tokens SET last_used = ? WHERE id = ?",
                          [(t, i) for i, t in tokens.items()])

    def record(self, path: str, *, by: By, reason: str | None = None, new: Any = None,
               old: Any = None) -> None:
        """An audit event of its own transaction (e.g. a failed sign-in)."""
        with self.db.write() as c:
            self.audit.event(c, utc_now(), path, reason=reason, new=new, old=old, **by)

    def data_version(self) -> int:
        """SQLite's ``data_version``: changes when another connection (a CLI, another server)
        commits, so a cache of accounts knows to reload."""
        with self.db.read() as c:
            return c.execute("PRAGMA data_version").fetchone()[0]

    def snapshot(self, ended_since: str | None = None
                 ) -> tuple[list[dict], list[dict], list[dict], dict[str, str]]:
        """Accounts, unrevoked tokens (with their hashes), open sessions, and ``{hash: why}``
        of the sessions ended since ``ended_since`` (so that a browser is told why), for a
        cache."""
        with self.db.read() as c:
            users = [_user_row(r) for r in c.execute("SELECT * FROM users")]
            tokens = [{**_token_row(r), "hash": r["hash"]} for r in c.execute(
                "SELECT * FROM api_tokens WHERE revoked IS NULL")]
            sessions = [_session_row(r) for r in c.execute(
                "SELECT * FROM auth_sessions WHERE ended IS NULL")]
            ended = {r["hash"]: r["end_reason"] for r in c.execute(
                "SELECT hash, end_reason FROM auth_sessions WHERE ended >= ?",
                (ended_since or "",))} if ended_since is not None else {}
        return users, tokens, sessions, ended

    # -- inside a transaction -----------------------------------------------------------------
    def _end(self, c: sqlite3.Connection, now: str, ident: str, reason: str) -> None:
        c.execute("UPDATE auth_sessions SET ended = ?, end_reason = ? WHERE id = ? AND ended IS "
                  "NULL", (now, reason, ident))

    def _end_sessions(self, c: sqlite3.Connection, now: str, username: str, reason: str,
                      by: By, keep: str | None = None, audit_reason: str | None = None) -> None:
        rows = c.execute("SELECT id FROM auth_sessions WHERE username = ? AND ended IS NULL",
                         (username,)).fetchall()
        for r in rows:
            if r["id"] != keep:
                self._end(c, now, r["id"], reason)
                self.audit.event(c, now, "auth.logout", reason=audit_reason or reason,
                                 old={"session": r["id"], "account": username}, **by)


def _join(*parts: str | None) -> str | None:
    text = "; ".join(p for p in parts if p)
    return text or None
