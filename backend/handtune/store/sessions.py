"""Sessions: each recording as an uncompressed ``session_files/<id>.npz`` beside its row, which
keeps the summary the sessions list shows (docs/design.md, "Store").

Arrays are mapped from the file (:mod:`.arrays`) rather than held in memory, beyond a small
cache of whole sessions for the live loop.
"""

from __future__ import annotations

import collections
import json
import os
import sqlite3
import threading
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ..session import Session, load_session
from .arrays import is_stored, map_member
from .audit import AuditLog
from .audit import who as _who
from .db import Database, dumps, new_id, utc_now
from .decoders import DecoderRepository
from .errors import NotFound
from .jobs import JobRepository


def session_summary(session: Session) -> dict[str, Any]:
    """The metadata row of a session: what the sessions list shows."""
    meta = session.meta
    participant = meta.get("participant")
    return {
        "participant": participant if isinstance(participant, str) else None,
        "date": str(meta["date"]) if meta.get("date") is not None else None,
        "channels": session.channel_counts(),
        "n_channels": session.n_channels,
        "n_samples": session.n_samples,
        "n_trials": session.n_trials,
        "dof_names": list(session.dof_names),
        "movements": list(dict.fromkeys(session.movements())),
        "rate_hz": session.rate_hz,
        "duration_s": round(session.duration_s, 3),
        "fingerprint": session.fingerprint(),
        "meta": meta,
    }


class SessionRepository:
    """The ``sessions`` table and ``session_files/``; the last ``cache`` loaded sessions are
    kept whole."""

    def __init__(
        self, db: Database, decoders: DecoderRepository, jobs: JobRepository, *, cache: int = 2,
        audit: AuditLog | None = None,
    ):
        self.db = db
        self.decoders = decoders
        self.jobs = jobs
        self.audit = audit
        self._cache_size = cache
        self._lock = threading.Lock()
        self._loaded: collections.OrderedDict[str, Session] = collections.OrderedDict()

    def add(
        self, tmp_file: Path, summary: Mapping[str, Any], *, original_name: str | None,
        source: str, session: Session | None = None, by: Mapping[str, Any] | None = None,
        reason: str | None = None,
    ) -> dict[str, Any]:
        """Move a validated session file into place and insert its row, with the audit event
        ``session.add`` (the id, source, file, participant, trials and fingerprint) naming who
        stored it: ``by`` (``actor``, ``user``, ``source``, ``note``; None: the system, e.g.
        the first start's demo).

        ``tmp_file`` must be in this store's data directory (a rename); a compressed file is
        rewritten uncompressed from ``session`` so that it can be mapped.
        """
        ident = new_id("ses")
        name = f"{ident}.npz"
        final = self.db.session_dir / name
        try:
            if is_stored(tmp_file):
                with open(tmp_file, "rb+") as f:
                    os.fsync(f.fileno())
                os.replace(tmp_file, final)
            else:
                if session is None:
                    session = load_session(tmp_file)
                session.save(final)
                tmp_file.unlink(missing_ok=True)
            info = {**summary, "file": original_name, "source": source,
                    "size_bytes": final.stat().st_size}
            created = utc_now()
            with self.db.write() as c:
                c.execute(
                    "INSERT INTO sessions (id, created, file, participant, date, info) "
                    "VALUES (?, ?, ?, ?, ?, ?)",
                    (ident, created, name, info.get("participant"), info.get("date"), dumps(info)),
                )
                if self.audit is not None:
                    self.audit.event(
                        c, created, "session.add", reason=reason or f"a {source} session",
                        new={"session": ident, "source": source, "file": original_name,
                             "participant": info.get("participant"),
                             "n_trials": info.get("n_trials"),
                             "fingerprint": info.get("fingerprint")}, **_who(by))
        except BaseException:
            final.unlink(missing_ok=True)
            raise
        return self.get(ident)

    def all(self) -> list[dict[str, Any]]:
        """Oldest first."""
        with self.db.read() as c:
            rows = c.execute("SELECT * FROM sessions ORDER BY created, id").fetchall()
        return [_session_row(r) for r in rows]

    def get(self, ident: str) -> dict[str, Any]:
        with self.db.read() as c:
            row = c.execute("SELECT * FROM sessions WHERE id = ?", (ident,)).fetchone()
        if row is None:
            raise NotFound("session", ident)
        return _session_row(row)

    def path(self, ident: str) -> Path:
        with self.db.read() as c:
            row = c.execute("SELECT file FROM sessions WHERE id = ?", (ident,)).fetchone()
        if row is None:
            raise NotFound("session", ident)
        return self.db.session_dir / row["file"]

    def load(self, ident: str) -> Session:
        """The whole session (validated); the last ``cache`` loaded are kept."""
        with self._lock:
            if ident in self._loaded:
                self._loaded.move_to_end(ident)
                return self._loaded[ident]
        session = load_session(self.path(ident))
        if self._cache_size > 0:
            with self._lock:
                self._loaded[ident] = session
                while len(self._loaded) > self._cache_size:
                    self._loaded.popitem(last=False)
        return session

    def arrays(self, ident: str) -> dict[str, Any]:
        """Read-only memory maps of ``features`` (T, C) and ``kinematics`` (T, D) and the small
        arrays loaded: ``trial_bounds`` (N, 2), ``rate_hz``, ``channel_kinds``,
        ``channel_names`` (or None), ``dof_names``."""
        path = self.path(ident)
        out: dict[str, Any] = {key: map_member(path, key) for key in ("features", "kinematics")}
        out["trial_bounds"] = np.array(map_member(path, "trial_bounds"))
        out["rate_hz"] = float(map_member(path, "rate_hz"))
        for key in ("channel_kinds", "channel_names", "dof_names"):
            try:
                out[key] = [str(v) for v in map_member(path, key)]
            except KeyError:
                out[key] = None
        return out

    def delete(self, ident: str, *, by: Mapping[str, Any] | None = None,
               reason: str | None = None) -> list[str]:
        """Delete a session and its decoders (their audit rows stay) in one transaction, with
        the audit events ``session.delete`` and one ``decoder.delete`` per decoder naming who
        (``by``, as for :meth:`add`); :class:`Busy` while a job works on any of them. Returns
        the decoder ids."""
        with self.db.write() as c:
            row = c.execute("SELECT file, participant FROM sessions WHERE id = ?",
                            (ident,)).fetchone()
            if row is None:
                raise NotFound("session", ident)
            decoders = self.decoders.of_session(c, ident)
            self.jobs.refuse_if_busy(c, "session", ident, [ident, *(d for d, _ in decoders)])
            for decoder, _ in decoders:  # before the cascade: their last versions are named
                self.decoders.audit_delete(c, decoder, by=by,
                                           reason=reason or f"deleted with session {ident}")
            c.execute("DELETE FROM sessions WHERE id = ?", (ident,))  # cascades to decoders
            self.decoders.parameters.audit.seals.deleted(c, [d for d, _ in decoders])
            if self.audit is not None:
                self.audit.event(c, utc_now(), "session.delete",
                                 reason=reason or "delete the session",
                                 old={"session": ident, "participant": row["participant"],
                                      "decoders": [d for d, _ in decoders]}, **_who(by))
        (self.db.session_dir / row["file"]).unlink(missing_ok=True)
        # a recorded session's raw signals (handtune.signals.record_bridge.raw_path)
        (self.db.data_dir / "raw_files" / f"{ident}.npz").unlink(missing_ok=True)
        self.decoders.remove_files(decoders)
        with self._lock:
            self._loaded.pop(ident, None)
        return [d for d, _ in decoders]

    def update(self, ident: str, changes: Mapping[str, str | None], *,
               by: Mapping[str, Any], reason: str | None = None) -> dict[str, Any]:
        """Set a session's ``participant`` and / or ``notes`` (:data:`EDITABLE`; None or ""
        clears) in one transaction with one audit event per changed field
        (``session.<id>.participant``, ``session.<id>.notes``; ``by``: the keyword arguments
        naming who, e.g. ``{"actor", "user", "source", "note"}``). Returns the row."""
        unknown = set(changes) - set(EDITABLE)
        if unknown:
            raise ValueError(f"session: only {EDITABLE} can change, not {sorted(unknown)}")
        with self.db.write() as c:
            row = c.execute("SELECT * FROM sessions WHERE id = ?", (ident,)).fetchone()
            if row is None:
                raise NotFound("session", ident)
            info = json.loads(row["info"])
            changed = []
            for key, value in changes.items():
                value = value.strip() if isinstance(value, str) else value
                value = value or None
                if info.get(key) != value:
                    changed.append((key, info.get(key), value))
                    info[key] = value
            if changed:
                c.execute("UPDATE sessions SET participant = ?, info = ? WHERE id = ?",
                          (info.get("participant"), dumps(info), ident))
                if self.audit is not None:
                    now = utc_now()
                    for key, old, new in changed:
                        self.audit.event(c, now, f"session.{ident}.{key}", old=old, new=new,
                                         reason=reason or f"edit the session's {key}",
                                         **_who(by))
        return self.get(ident)

    def count(self) -> int:
        with self.db.read() as c:
            return c.execute("SELECT COUNT(*) FROM sessions").fetchone()[0]

    def files(self) -> set[str]:
        """The stored names in ``session_files/`` that have a row."""
        with self.db.read() as c:
            return {r[0] for r in c.execute("SELECT file FROM sessions")}


def _session_row(row: sqlite3.Row) -> dict[str, Any]:
    info = json.loads(row["info"])
    return {"id": row["id"], "created": row["created"], "notes": None, **info}


EDITABLE = ("participant", "notes")
