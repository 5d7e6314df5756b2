"""The audit log: one append-only row per changed parameter leaf, in a hash chain, so an
edited, removed or reordered row shows (docs/design.md, "Store").

Each row carries the hash of the previous one; ``meta.audit_head`` records the last row, so
a removed tail shows too. Rows outlive the decoders they describe.
"""

from __future__ import annotations

import collections
import hashlib
import json
import sqlite3
from collections.abc import Iterable, Mapping
from typing import Any

from .db import Database, dumps, normalise_time

GENESIS = "0" * 64
# The fields a row's hash covers, in this order; ``prev_hash`` and ``hash`` are not part of it.
HASHED_FIELDS = (
    "id", "time", "actor", "source", "decoder", "version", "path", "old", "new", "reason",
)
SOURCES = ("page", "api", "optimiser")


def row_hash(prev_hash: str, row: Mapping[str, Any]) -> str:
    """sha256 (hex) over the previous hash and the row's canonical JSON."""
    fields = [row[name] for name in HASHED_FIELDS]
    text = json.dumps([prev_hash, fields], sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()


def verify_chain(rows: Iterable[Mapping[str, Any]]) -> tuple[bool, int, int | None]:
    """Check rows in id order: each ``prev_hash`` is the previous row's ``hash`` (the first's is
    :data:`GENESIS`) and each ``hash`` matches its content.

    Returns:
        (ok, rows checked, id of the first bad row or None).
    """
    prev = GENESIS
    count = 0
    for row in rows:
        count += 1
        if row["prev_hash"] != prev or row_hash(prev, row) != row["hash"]:
            return False, count, int(row["id"])
        prev = row["hash"]
    return True, count, None


class AuditLog:
    """The ``audit`` table and its recorded head."""

    def __init__(self, db: Database):
        self.db = db

    def append(
        self, c: sqlite3.Connection, now: str, actor: str, source: str, decoder: str,
        version: int, changes: list[tuple[str, Any, Any]], reason: str | None,
    ) -> None:
        """Chain one row per ``(path, old, new)`` change, in the caller's transaction ``c``."""
        last = c.execute("SELECT id, hash FROM audit ORDER BY id DESC LIMIT 1").fetchone()
        ident, prev = (last["id"], last["hash"]) if last else (0, GENESIS)
        for path, old, new in changes:
            ident += 1
            row = {
                "id": ident, "time": now, "actor": actor, "source": source, "decoder": decoder,
                "version": version, "path": path, "old": dumps(old), "new": dumps(new),
                "reason": reason,
            }
            digest = row_hash(prev, row)
            c.execute(
                "INSERT INTO audit (id, time, actor, source, decoder, version, path, old, new, "
                "reason, prev_hash, hash) VALUES (:id, :time, :actor, :source, :decoder, "
                ":version, :path, :old, :new, :reason, :prev_hash, :hash)",
                {**row, "prev_hash": prev, "hash": digest},
            )
            prev = digest
        c.execute(
            "INSERT OR REPLACE INTO meta (key, value) VALUES ('audit_head', ?)",
            (dumps({"id": ident, "hash": prev}),),
        )

    def changes_by_version(
        self, c: sqlite3.Connection, decoder: str
    ) -> dict[int, list[dict[str, Any]]]:
        """``{version: [{"path", "old", "new"}, ...]}`` of one decoder, read through ``c``."""
        rows = c.execute(
            "SELECT version, path, old, new FROM audit WHERE decoder = ? ORDER BY id", (decoder,)
        ).fetchall()
        changes: dict[int, list[dict[str, Any]]] = collections.defaultdict(list)
        for a in rows:
            changes[a["version"]].append(
                {"path": a["path"], "old": json.loads(a["old"]), "new": json.loads(a["new"])}
            )
        return changes

    def rows(
        self, decoder: str | None = None, since: str | None = None, limit: int | None = None
    ) -> list[dict[str, Any]]:
        """Audit rows in order; ``since`` is an ISO time (rows at or after it)."""
        query, args = "SELECT * FROM audit WHERE 1 = 1", []
        if decoder is not None:
            query += " AND decoder = ?"
            args.append(decoder)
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
        """Check the whole chain and that its last row is the recorded head (so a removed
        tail shows too): ``{"ok", "rows", "first_bad"}``."""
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
