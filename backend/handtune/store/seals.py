"""Seals: a keyed (HMAC-SHA256) chain over everything the audit trail vouches for, so that a
rewritten database fails verification even when its SHA-256 audit chain was recomputed
(docs/design.md, "Audit trail").

Each seal names one thing and the SHA-256 digest of its stored content:

- ``audit``: an audit row (all its fields, its SHA-256 ``prev_hash`` and ``hash``);
- ``version``: a parameter version's whole document (decoder, version, time, who, why and
  every DOF's values, as stored): what the live loop runs;
- ``decoder``: a decoder's row and the SHA-256 of its file (the filter the loop runs);
- ``deleted``: a decoder deleted through the store (its versions may then be gone);
- ``key``: the key's id (the first seal, and a new key after an acknowledgement);
- ``migration``: a store whose audit rows predate seals, sealed as found (with whether its
  SHA-256 chain verified then);
- ``acknowledge``: an admin's acknowledgement of the problems listed in it.

A seal's ``mac`` is HMAC-SHA256 under the key in the key file (``audit.key`` beside the
database, mode 0600; ``HANDTUNE_AUDIT_KEY_FILE`` or the server setting put it elsewhere) over
the previous seal's mac and its own fields, so seals can be neither edited, reordered nor
forged without the key. The database never holds the key.

:meth:`Seals.check` verifies the seal chain, that every audit row, parameter version and
decoder matches its latest seal, that nothing sealed has gone without a ``deleted`` seal, and
the audit table's own SHA-256 chain. Problems an admin acknowledged stay acknowledged; new
ones make the store *locked*: parameter changes are refused (423) until acknowledged.

This module holds :class:`Seals` (the table, writing seals, acknowledging) and re-exports the
rest, one concept each: the key file (:mod:`.seal_key`), what a seal covers and its MAC
(:mod:`.seal_digests`) and the verification (:mod:`.seal_check`).
"""

from __future__ import annotations

import hmac
import logging
import os
import sqlite3
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from ..errors import Refused
from .audit_chain import verify_chain
from .db import Database, dumps, utc_now
from .seal_check import check_seals
from .seal_digests import (
    AUDIT_FIELDS,
    GENESIS,
    audit_digest,
    canonical,
    decoder_digest,
    seal_mac,
    sha256,
    version_digest,
)
from .seal_key import KEY_ENV, KEY_FILE, default_key_file, key_id, make_key, read_key

__all__ = [
    "AUDIT_FIELDS", "GENESIS", "KEY_ENV", "KEY_FILE", "KINDS", "SCHEMA", "Seals", "audit_digest",
    "canonical", "decoder_digest", "default_key_file", "key_id", "sha256", "version_digest",
]

log = logging.getLogger(__name__)

KINDS = ("key", "migration", "audit", "version", "decoder", "deleted", "acknowledge")

SCHEMA = """
CREATE TABLE IF NOT EXISTS seals (
    seq    INTEGER PRIMARY KEY,
    time   TEXT NOT NULL,
    kind   TEXT NOT NULL,
    ref    TEXT NOT NULL,       -- audit row id, '<decoder>/<version>', decoder id, ''
    digest TEXT NOT NULL,       -- sha256 (hex) of what ref names, canonical JSON
    detail TEXT NOT NULL,       -- JSON
    prev   TEXT NOT NULL,       -- the previous seal's mac (64 zeros for the first)
    mac    TEXT NOT NULL        -- HMAC-SHA256 (hex) under the key file's key
);
CREATE INDEX IF NOT EXISTS seals_ref ON seals(kind, ref);
CREATE TRIGGER IF NOT EXISTS seals_append_only_update BEFORE UPDATE ON seals
BEGIN SELECT RAISE(ABORT, 'seals are append-only'); END;
CREATE TRIGGER IF NOT EXISTS seals_append_only_delete BEFORE DELETE ON seals
BEGIN SELECT RAISE(ABORT, 'seals are append-only'); END;
"""


class Seals:
    """The ``seals`` table of one database and the key that signs it.

    Opening it makes the table, and on a store without seals the key (when absent) and the
    first seals: a ``key`` seal on a new store, or a ``migration`` seal followed by one seal
    per existing audit row, version and decoder on a store made before seals existed.
    """

    def __init__(self, db: Database, key_file: str | os.PathLike[str] | None = None):
        self.db = db
        self.key_file = Path(key_file) if key_file is not None else default_key_file(
            db.data_dir)
        self.state: dict[str, Any] | None = None  # the last check (Store sets it at start)
        with db.read() as c:
            c.executescript(SCHEMA)
        self._key = read_key(self.key_file)
        with db.write() as c:
            if c.execute("SELECT 1 FROM seals LIMIT 1").fetchone() is None:
                if self._key is None:
                    self._key = make_key(self.key_file)
                self._begin(c)

    @property
    def key_id(self) -> str | None:
        return None if self._key is None else key_id(self._key)

    # -- writing ----------------------------------------------------------------------------
    def seal(self, c: sqlite3.Connection, kind: str, ref: str, digest: str,
             detail: Mapping[str, Any] | None = None, *, now: str | None = None) -> None:
        """Append one seal in the caller's transaction ``c``. Without the key (its file is
        missing) nothing is sealed: the store is locked until an admin acknowledges."""
        if kind not in KINDS:
            raise ValueError(f"kind: expected one of {KINDS}, got {kind!r}")
        if self._key is None:
            return
        last = c.execute("SELECT seq, mac FROM seals ORDER BY seq DESC LIMIT 1").fetchone()
        seq, prev = (last["seq"] + 1, last["mac"]) if last else (1, GENESIS)
        time = now or utc_now()
        text = canonical(dict(detail or {}))
        mac = self._mac(prev, seq, time, kind, ref, digest, text)
        c.execute("INSERT INTO seals (seq, time, kind, ref, digest, detail, prev, mac) "
                  "VALUES (?, ?, ?, ?, ?, ?, ?, ?)", (seq, time, kind, ref, digest, text, prev, mac))
        c.execute("INSERT OR REPLACE INTO meta (key, value) VALUES ('seal_head', ?)",
                  (dumps({"seq": seq, "mac": mac}),))

    def audit_row(self, c: sqlite3.Connection, row: Mapping[str, Any]) -> None:
        self.seal(c, "audit", str(row["id"]), audit_digest(row), now=row["time"])

    def version(self, c: sqlite3.Connection, decoder_id: str, version: int) -> None:
        row = c.execute("SELECT * FROM param_versions WHERE decoder_id = ? AND version = ?",
                        (decoder_id, version)).fetchone()
        self.seal(c, "version", f"{decoder_id}/{version}", version_digest(row), now=row["created"])

    def decoder(self, c: sqlite3.Connection, decoder_id: str, file_bytes: bytes) -> None:
        row = c.execute("SELECT * FROM decoders WHERE id = ?", (decoder_id,)).fetchone()
        self.seal(c, "decoder", decoder_id, decoder_digest(row, file_bytes), now=row["created"])

    def deleted(self, c: sqlite3.Connection, decoder_ids: list[str]) -> None:
        for ident in decoder_ids:
            self.seal(c, "deleted", ident, sha256(ident))

    def _mac(self, prev: str, seq: int, time: str, kind: str, ref: str, digest: str,
             detail: str, key: bytes | None = None) -> str:
        return seal_mac(key or self._key, prev, seq, time, kind, ref, digest, detail)

    def _begin(self, c: sqlite3.Connection) -> None:
        """The first seals of a store (inside ``c``): see the class docstring."""
        rows = c.execute("SELECT * FROM audit ORDER BY id").fetchall()
        versions = c.execute("SELECT COUNT(*) FROM param_versions").fetchone()[0]
        decoders = c.execute("SELECT COUNT(*) FROM decoders").fetchone()[0]
        if not rows and not versions and not decoders:
            self.seal(c, "key", "", sha256(self.key_id), {"key_id": self.key_id,
                                                          "reason": "a new store"})
            return
        ok_sha, _, bad = verify_chain(rows)
        last = rows[-1] if rows else None
        detail = {"key_id": self.key_id, "audit_rows": len(rows), "versions": versions,
                  "decoders": decoders, "sha256_chain_ok": ok_sha, "sha256_first_bad": bad,
                  "sha256_head": None if last is None else {"id": last["id"],
                                                            "hash": last["hash"]},
                  "reason": "a store made before keyed seals: sealed as found"}
        self.seal(c, "migration", "", sha256(detail), detail)
        self._seal_everything(c)
        log.warning("audit: migrated to keyed seals (%d audit rows, %d versions, %d decoders; "
                    "SHA-256 chain %s)", len(rows), versions, decoders,
                    "verified" if ok_sha else f"broken at row {bad}")

    def _seal_everything(self, c: sqlite3.Connection, only: set[tuple[str, str]] | None = None,
                         ) -> int:
        """Seal every audit row, version and decoder as stored (or only the ``(kind, ref)`` in
        ``only``); the number of seals written."""
        n = 0
        for row in c.execute("SELECT * FROM audit ORDER BY id").fetchall():
            if only is None or ("audit", str(row["id"])) in only:
                self.audit_row(c, row)
                n += 1
        for row in c.execute("SELECT * FROM param_versions ORDER BY created, decoder_id, "
                             "version").fetchall():
            ref = f"{row['decoder_id']}/{row['version']}"
            if only is None or ("version", ref) in only:
                self.seal(c, "version", ref, version_digest(row), now=row["created"])
                n += 1
        for row in c.execute("SELECT * FROM decoders ORDER BY created, id").fetchall():
            if only is None or ("decoder", row["id"]) in only:
                self.seal(c, "decoder", row["id"], decoder_digest(row, self._file(row)))
                n += 1
        return n

    def _file(self, row: Mapping[str, Any]) -> bytes | None:
        try:
            return (self.db.decoder_dir / row["file"]).read_bytes()
        except OSError:
            return None

    # -- checking ---------------------------------------------------------------------------
    def check(self) -> dict[str, Any]:
        """Verify everything (see the module docstring; :func:`~.seal_check.check_seals`); the
        report:

        ``{"ok", "state": "ok" | "locked", "checked", "seals", "audit_rows", "versions",
        "decoders", "head": {"seq", "time", "mac"}, "key": {"file", "id"}, "problems":
        [{"key", "what"}], "acknowledged", "first_bad", "sha256": {"ok", "rows",
        "first_bad"}}``; ``problems`` are the unacknowledged ones, ``first_bad`` the first
        audit row among them.
        """
        return check_seals(self.db, self._key, self.key_file, self._file)

    def verify(self) -> dict[str, Any]:
        """:meth:`check`, kept as :attr:`state`."""
        self.state = self.check()
        return self.state

    def guard(self, what: str = "parameters") -> None:
        """Refuse a change (423) while the last check found unacknowledged problems."""
        state = self.state
        if state is not None and not state["ok"]:
            first = state["problems"][0]["what"] if state["problems"] else "problems"
            raise Refused(423, (
                f"{what}: locked, the audit trail failed verification ({len(state['problems'])} "
                f"problem(s), e.g. {first}); an admin must review GET /api/audit/status and "
                "POST /api/audit/acknowledge before parameters can change"))

    def acknowledge(self, *, actor: str, reason: str,
                    expect: list[str] | None = None) -> dict[str, Any]:
        """Record an admin's acknowledgement of the current problems (an ``acknowledge`` seal
        listing them, after a new ``key`` seal when the key was missing or replaced, and fresh
        seals of what differs from its seal), then check again.

        Raises:
            Refused: 409 when there is nothing to acknowledge, or the problems are not the
                ``expect`` ed ones (they changed since the admin looked).
        """
        state = self.check()
        keys = [p["key"] for p in state["problems"]]
        if not keys:
            raise Refused(409, "audit: the audit trail verifies; there is nothing to acknowledge")
        if expect is not None and sorted(expect) != sorted(keys):
            raise Refused(409, f"audit: the problems changed since they were read: now "
                               f"{sorted(keys)}; read GET /api/audit/status again")
        with self.db.write() as c:
            if any(k.startswith("key:") for k in keys):
                if self._key is None:
                    self._key = make_key(self.key_file)
                self.seal(c, "key", "", sha256(self.key_id),
                          {"key_id": self.key_id, "reason": "a new key, acknowledged by "
                           f"{actor}"})
            stale = {(k.split(":")[0], k.split(":", 1)[1].rsplit(":", 1)[0]) for k in keys
                     if k.rsplit(":", 1)[1] in ("edited", "unsealed")}
            if any(k.startswith("key:") for k in keys):
                stale = None  # seal everything again under the new key
            resealed = self._seal_everything(c, stale)
            self.seal(c, "acknowledge", "", sha256(keys),
                      {"actor": actor, "reason": reason, "problems": keys,
                       "resealed": resealed})
        log.warning("audit: %d problem(s) acknowledged by %s: %s", len(keys), actor, reason)
        return self.verify()

    def head(self) -> dict[str, Any]:
        """The chain's head, to keep elsewhere (print, a ledger): a later :meth:`contains`
        tells whether the chain still holds it (nothing after it was cut off or rewritten)."""
        with self.db.read() as c:
            row = c.execute("SELECT seq, time, kind, mac FROM seals ORDER BY seq DESC LIMIT 1"
                            ).fetchone()
            counts = {name: c.execute(f"SELECT COUNT(*) FROM {table}").fetchone()[0]
                      for name, table in (("audit_rows", "audit"), ("versions", "param_versions"),
                                          ("decoders", "decoders"))}
        return {"format": "handtune-audit-head", "data_dir": str(self.db.data_dir.resolve()),
                "seq": None if row is None else row["seq"],
                "time": None if row is None else row["time"],
                "mac": None if row is None else row["mac"], "key_id": self.key_id,
                "exported": utc_now(), **counts}

    def contains(self, head: Mapping[str, Any]) -> bool:
        """Whether seal ``head["seq"]`` is still there with ``head["mac"]``."""
        with self.db.read() as c:
            row = c.execute("SELECT mac FROM seals WHERE seq = ?", (head.get("seq"),)).fetchone()
        return row is not None and hmac.compare_digest(str(row["mac"]), str(head.get("mac")))

