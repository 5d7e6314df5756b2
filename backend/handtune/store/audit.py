"""The audit log: one append-only row per changed parameter leaf, in a hash chain, so an
edited, removed or reordered row shows (docs/design.md, "Store").

Each row carries the hash of the previous one; ``meta.audit_head`` records the last row, so
a removed tail shows too. Rows outlive the decoders they describe.

Besides parameter leaves (``kind`` ``param``) the chain holds **events** (``kind`` ``event``,
docs/security.md): sign-in, failed sign-in, sign-out, time-out, token creation and
revocation, account changes, live start and stop, decoder import. Every row names the
signed-in account in ``user`` (None only where no account acted: a failed sign-in, the CLI);
``note`` is what a client said about itself (``X-Handtune-Actor``), never the user.
"""

from __future__ import annotations

import collections
import json
import sqlite3
from collections.abc import Mapping
from typing import Any

from .audit_chain import GENESIS, row_hash, verify_chain
from .db import Database, dumps, normalise_time
from .seals import Seals

SOURCES = ("page", "api", "optimiser", "cli", "system")
KINDS = ("param", "event")


def who(by: Mapping[str, Any] | None) -> dict[str, Any]:
    """The who-fields of an event (keyword arguments of :meth:`AuditLog.event`) from ``by``
    (``actor``, ``user``, ``source``, ``note``); None: the system (no account acted)."""
    if by is None:
        return {"actor": "system", "user": None, "source": "system", "note": None}
    return {"actor": str(by.get("actor") or "system"), "user": by.get("user"),
            "source": str(by.get("source") or "api"), "note": by.get("note")}


class AuditLog:
    """The ``audit`` table and its recorded head, with the keyed :class:`~.seals.Seals` that
    cover its rows, the parameter versions and the decoders (``seals``; made with the default
    key file, ``<data dir>/audit.key`` or ``$HANDTUNE_AUDIT_KEY_FILE``, unless given)."""

    def __init__(self, db: Database, seals: Seals | None = None):
        self.db = db
        self.seals = seals if seals is not None else Seals(db)

    def append(
        self, c: sqlite3.Connection, now: str, actor: str, source: str, decoder: str,
        version: int | None, changes: list[tuple[str, Any, Any]], reason: str | None, *,
        user: str | None = None, note: str | None = None, kind: str = "param",
    ) -> None:
        """Chain one row per ``(path, old, new)`` change, in the caller's transaction ``c``."""
        if kind not in KINDS:
            raise ValueError(f"kind: expected one of {KINDS}, got {kind!r}")
        last = c.execute("SELECT id, hash FROM audit ORDER BY id DESC LIMIT 1").fetchone()
        ident, prev = (last["id"], last["hash"]) if last else (0, GENESIS)
        for path, old, new in changes:
            ident += 1
            row = {
                "id": ident, "time": now, "actor": actor, "source": source, "decoder": decoder,
                "version": version, "path": path, "old": dumps(old), "new": dumps(new),
                "reason": reason, "user": user, "note": note, "kind": kind,
            }
            digest = row_hash(prev, row)
            c.execute(
                'INSERT INTO audit (id, time, actor, source, decoder, version, path, old, new, '
                'reason, "user", note, kind, prev_hash, hash) VALUES (:id, :time, :actor, '
                ':source, :decoder, :version, :path, :old, :new, :reason, :user, :note, :kind, '
                ':prev_hash, :hash)',
                {**row, "prev_hash": prev, "hash": digest},
            )
            self.seals.audit_row(c, {**row, "prev_hash": prev, "hash": digest})
            prev = digest
        c.execute(
            "INSERT OR REPLACE INTO meta (key, value) VALUES ('audit_head', ?)",
            (dumps({"id": ident, "hash": prev}),),
        )

    def event(
        self, c: sqlite3.Connection, now: str, path: str, *, actor: str, user: str | None,
        source: str, reason: str | None = None, new: Any = None, old: Any = None,
        decoder: str = "", version: int | None = None, note: str | None = None,
    ) -> None:
        """Chain one event row (``kind`` ``event``, e.g. ``auth.login``) in the caller's
        transaction ``c``; ``decoder`` is ``""`` for events about no decoder."""
        self.append(c, now, actor, source, decoder, version, [(path, old, new)], reason,
                    user=user, note=note, kind="event")

    def changes_by_version(
        self, c: sqlite3.Connection, decoder: str
    ) -> dict[int, list[dict[str, Any]]]:
        """``{version: [{"path", "old", "new"}, ...]}`` of one decoder, read through ``c``."""
        rows = c.execute(
            "SELECT version, path, old, new FROM audit WHERE decoder = ? AND kind = 'param' "
            "ORDER BY id", (decoder,)
        ).fetchall()
        changes: dict[int, list[dict[str, Any]]] = collections.defaultdict(list)
        for a in rows:
            changes[a["version"]].append(
                {"path": a["path"], "old": json.loads(a["old"]), "new": json.loads(a["new"])}
            )
        return changes

    def rows(
        self, decoder: str | None = None, since: str | None = None, limit: int | None = None,
        kind: str | None = None, user: str | None = None,
    ) -> list[dict[str, Any]]:
        """Audit rows in order; ``since`` is an ISO time (rows at or after it); ``kind``
        ``param`` or ``event``; ``user`` an account."""
        query, args = "SELECT * FROM audit WHERE 1 = 1", []
        if decoder is not None:
            query += " AND decoder = ?"
            args.append(decoder)
        if kind is not None:
            query += " AND kind = ?"
            args.append(kind)
        if user is not None:
            query += ' AND "user" = ?'
            args.append(user)
        if since is not None:
            query += " AND time >= ?"
            args.append(normalise_time(since))
        query += " ORDER BY id"
        if limit is not None:
            query += " LIMIT ?"
            args.append(int(limit))
        with self.db.read() as c:
            rows = c.execute(query, args).fetchall()
        return [
            {**dict(r), "old": json.loads(r["old"]), "new": json.loads(r["new"])} for r in rows
        ]

    def verify(self) -> dict[str, Any]:
        """Check everything the trail vouches for (:meth:`~.seals.Seals.check`: the keyed
        seals, every audit row, parameter version and decoder against its seal, the SHA-256
        chain and that its last row is the recorded head): ``{"ok", "rows", "first_bad"}``,
        ``ok`` false while any problem is unacknowledged, ``rows`` the audit rows the SHA-256
        chain verified (up to the first bad one), ``first_bad`` the first bad audit row."""
        state = self.seals.verify()
        return {"ok": state["ok"], "rows": state["sha256"]["rows"],
                "first_bad": state["first_bad"]}

    def check(self) -> dict[str, Any]:
        """The full report of :meth:`~.seals.Seals.check` (kept as ``seals.state``)."""
        return self.seals.verify()

    def verify_sha256(self) -> dict[str, Any]:
        """The SHA-256 chain alone (the check before keyed seals existed)."""
        with self.db.read() as c:
            rows = c.execute("SELECT * FROM audit ORDER BY id").fetchall()
            head = c.execute("SELECT value FROM meta WHERE key = 'audit_head'").fetchone()
        ok, count, bad = verify_chain(rows)
        if ok and head is not None:
            recorded = json.loads(head[0])
            last = rows[-1] if rows else None
            if last is None or (last["id"], last["hash"]) != (recorded["id"], recorded["hash"]):
                ok, bad = False, (last["id"] if last is not None else 0)
        return {"ok": ok, "rows": count, "first_bad": bad}
