"""Parameter versions: every change of a decoder's thresholds, gains, modes or switches is a
new immutable version, with one audit row per changed leaf (docs/design.md, "Store").

Version 1 is written with the decoder (:meth:`ParameterRepository.insert_version` in the
decoder's transaction); each later one by :meth:`ParameterRepository.update`, a
read-modify-write in one immediate transaction, so concurrent changes neither skip a version
nor lose an update.
"""

from __future__ import annotations

import json
import logging
import sqlite3
from collections.abc import Callable, Collection
from typing import Any

from ..params import ParamSet, diff, params_from_dicts, require_inputs
from .audit import SOURCES, AuditLog
from .db import Database, dumps, utc_now
from .errors import NotFound, StaleVersion

log = logging.getLogger(__name__)

ParamListener = Callable[[str, ParamSet], None]


class ParameterRepository:
    """The ``param_versions`` table. ``listeners`` are called as ``listener(decoder_id,
    params)`` after every committed change (the live loop picks it up on its next tick)."""

    def __init__(self, db: Database, audit: AuditLog):
        self.db = db
        self.audit = audit
        self.listeners: list[ParamListener] = []
        self._current: dict[str, ParamSet] = {}  # parsed current set per decoder

    def get(self, decoder_id: str, version: int | None = None) -> ParamSet:
        """The current parameters (or a given version)."""
        with self.db.read() as c:
            return self.read(c, decoder_id, version)

    def read(self, c: sqlite3.Connection, decoder_id: str, version: int | None) -> ParamSet:
        """:meth:`get` through the caller's connection ``c`` (inside its transaction)."""
        if version is None:
            row = c.execute(
                "SELECT version, dofs FROM param_versions WHERE decoder_id = ? "
                "ORDER BY version DESC LIMIT 1",
                (decoder_id,),
            ).fetchone()
        else:
            row = c.execute(
                "SELECT version, dofs FROM param_versions WHERE decoder_id = ? AND version = ?",
                (decoder_id, version),
            ).fetchone()
        if row is None:
            _require_decoder(c, decoder_id)
            raise NotFound("params version", f"{decoder_id} v{version}")
        # A (decoder, version) row never changes (append-only), so its parsed form is kept.
        cached = self._current.get(decoder_id)
        if cached is not None and cached.version == row["version"]:
            return cached
        dofs = json.loads(row["dofs"])
        params = params_from_dicts(row["version"], dofs, [d["name"] for d in dofs])
        if version is None:
            self._current[decoder_id] = params
        return params

    def update(
        self, decoder_id: str, change: Callable[[ParamSet], ParamSet], *,
        expected_version: int | None = None, actor: str, source: str, reason: str | None = None,
        user: str | None = None, note: str | None = None,
        provided: Collection[str] | None = None,
    ) -> tuple[ParamSet, list[tuple[str, Any, Any]]]:
        """Read-modify-write of the current parameters in one immediate transaction.

        ``change(current)`` returns the new set (its version is ignored). When nothing differs,
        no version and no audit row are written. Every changed leaf gets an audit row naming
        the signed-in account ``user`` and the client's ``note`` (docs/security.md).
        ``provided``: the inputs the decoder gives its output stages (its stepper's); a set
        that switches on a stage reading another is refused (ParamsError at its field).

        Returns:
            (the resulting current set, the list of (path, old, new) changes).

        Raises:
            NotFound, StaleVersion (``expected_version`` given and not current), ParamsError,
            Refused (423) while the audit trail failed verification and no admin has
            acknowledged it (docs/design.md, "Audit trail").
        """
        if source not in SOURCES:
            raise ValueError(f"source: expected one of {SOURCES}, got {source!r}")
        self.audit.seals.guard()  # 423 while the audit trail has unacknowledged problems
        with self.db.write() as c:
            current = self.read(c, decoder_id, None)
            if expected_version is not None and expected_version != current.version:
                raise StaleVersion(decoder_id, expected_version, current.version)
            proposed = change(current)
            if provided is not None:
                require_inputs(proposed, provided)
            if proposed.names != current.names:
                raise ValueError("params: the DOFs of a decoder cannot change")
            changes = diff(current, proposed)
            if not changes:
                return current, []
            new = ParamSet(current.version + 1, proposed.dofs)
            now = utc_now()
            self.insert_version(c, decoder_id, new, now, actor, source, reason)
            self.audit.append(c, now, actor, source, decoder_id, new.version, changes, reason,
                              user=user, note=note)
        self._current[decoder_id] = new
        for listener in list(self.listeners):
            try:
                listener(decoder_id, new)
            except Exception:  # a broken listener must not undo a committed change
                log.exception("parameter listener %r failed", listener)
        return new, changes

    def insert_version(
        self, c: sqlite3.Connection, decoder_id: str, params: ParamSet, now: str, actor: str,
        source: str, reason: str | None,
    ) -> None:
        """Insert ``params`` as version ``params.version``, in the caller's transaction ``c``."""
        c.execute(
            "INSERT INTO param_versions (decoder_id, version, created, actor, source, reason, dofs)"
            " VALUES (?, ?, ?, ?, ?, ?, ?)",
            (decoder_id, params.version, now, actor, source, reason,
             dumps([d.to_dict() for d in params.dofs])),
        )
        self.audit.seals.version(c, decoder_id, params.version)  # the whole document, keyed

    def history(self, decoder_id: str) -> list[dict[str, Any]]:
        """Every parameter version, oldest first, with who made it and what changed."""
        with self.db.read() as c:
            _require_decoder(c, decoder_id)
            versions = c.execute(
                "SELECT * FROM param_versions WHERE decoder_id = ? ORDER BY version", (decoder_id,)
            ).fetchall()
            changes = self.audit.changes_by_version(c, decoder_id)
        return [
            {
                "version": v["version"], "created": v["created"], "actor": v["actor"],
                "source": v["source"], "reason": v["reason"],
                "changes": changes.get(v["version"], []), "dofs": json.loads(v["dofs"]),
            }
            for v in versions
        ]


def _require_decoder(c: sqlite3.Connection, decoder_id: str) -> None:
    if c.execute("SELECT 1 FROM decoders WHERE id = ?", (decoder_id,)).fetchone() is None:
        raise NotFound("decoder", decoder_id)
