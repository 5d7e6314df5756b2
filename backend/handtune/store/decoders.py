"""Decoders: the fitted decoder file of each (``decoder_files/<id>.json``, as trained) and its
row, which names the session it was trained on (docs/design.md, "Store").

The file is written first (temporary name, then rename); its row, parameter version 1 and,
for a training job, that job's result are then inserted in one transaction.
"""

from __future__ import annotations

import collections
import json
import sqlite3
import threading
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from ..decoder import Decoder
from ..files import write_atomic
from ..params import ParamSet, defaults_for
from .audit import who
from .db import Database, dumps, new_id, utc_now
from .errors import NotFound
from .jobs import JobRepository
from .parameters import ParameterRepository

MODEL_CACHE = 8  # fitted decoders kept parsed
_WITH_VERSION = (
    "SELECT d.*, (SELECT MAX(version) FROM param_versions p WHERE p.decoder_id = d.id)"
    " AS params_version FROM decoders d"
)


class DecoderRepository:
    """The ``decoders`` table and ``decoder_files/``, with a small cache of parsed models."""

    def __init__(self, db: Database, parameters: ParameterRepository, jobs: JobRepository):
        self.db = db
        self.parameters = parameters
        self.jobs = jobs
        self._lock = threading.Lock()
        self._models: collections.OrderedDict[str, Decoder] = collections.OrderedDict()

    def add(
        self, decoder: Decoder | None, info: Mapping[str, Any], *, session_id: str | None,
        params: ParamSet | None = None, actor: str = "system", source: str = "api",
        job_id: str | None = None, document: str | None = None,
        reason: str = "trained defaults", event: Mapping[str, Any] | None = None,
    ) -> dict[str, Any]:
        """Store a fitted decoder: its file (temp + rename), then in one transaction its row,
        parameter version 1 (``params`` or the training defaults) and, when ``job_id`` is
        given, that job marked done with result ``{"decoder": id}``.

        ``decoder`` may be None when ``document`` (its JSON) and ``params`` are given: a job
        worker made both, and rebuilding the filter here would only cost the server time.
        ``reason`` is version 1's; ``event`` (keyword arguments of
        :meth:`~.audit.AuditLog.event`, e.g. an import's) is chained in the same transaction
        with this decoder's id and version 1.
        """
        ident = new_id("dec")
        name = f"{ident}.json"
        final = self.db.decoder_dir / name
        if decoder is None:
            if document is None or params is None:
                raise ValueError("add_decoder: without a decoder, give document and params")
            text, names = document, tuple(info["dof_names"])
        else:
            text = document if document is not None else decoder.to_json()
            names = tuple(decoder.dof_names_)
        first = params if params is not None else defaults_for(decoder)
        first = ParamSet(1, first.dofs)
        if first.names != names:
            raise ValueError(f"params: DOFs {first.names} do not match the decoder's {names}")
        try:
            write_atomic(final, lambda f: f.write(text.encode()))
            now = utc_now()
            with self.db.write() as c:
                c.execute(
                    "INSERT INTO decoders (id, session_id, created, file, info) "
                    "VALUES (?, ?, ?, ?, ?)",
                    (ident, session_id, now, name, dumps(dict(info))),
                )
                self.parameters.audit.seals.decoder(c, ident, text.encode())
                self.parameters.insert_version(c, ident, first, now, actor, source, reason)
                if event is not None:
                    self.parameters.audit.event(c, now, decoder=ident, version=1, **event)
                if job_id is not None:
                    self.jobs.finish_in(c, job_id, {"decoder": ident})
        except BaseException:
            final.unlink(missing_ok=True)
            raise
        return self.get(ident)

    def all(self, session_id: str | None = None) -> list[dict[str, Any]]:
        """Oldest first; only those of ``session_id`` when given."""
        query, args = _WITH_VERSION, []
        if session_id is not None:
            query += " WHERE d.session_id = ?"
            args.append(session_id)
        with self.db.read() as c:
            rows = c.execute(query + " ORDER BY d.created, d.id", args).fetchall()
        return [_decoder_row(r) for r in rows]

    def get(self, ident: str) -> dict[str, Any]:
        with self.db.read() as c:
            row = c.execute(_WITH_VERSION + " WHERE d.id = ?", (ident,)).fetchone()
        if row is None:
            raise NotFound("decoder", ident)
        return _decoder_row(row)

    def path(self, ident: str) -> Path:
        with self.db.read() as c:
            row = c.execute("SELECT file FROM decoders WHERE id = ?", (ident,)).fetchone()
        if row is None:
            raise NotFound("decoder", ident)
        return self.db.decoder_dir / row["file"]

    def model(self, ident: str) -> Decoder:
        """The fitted decoder as trained (thresholds/gains of its file; the current ones are
        the parameters' :meth:`~ParameterRepository.get`). Cached; treat it as read-only."""
        with self._lock:
            if ident in self._models:
                self._models.move_to_end(ident)
                return self._models[ident]
        decoder = Decoder.from_json(self.path(ident).read_text())
        with self._lock:
            self._models[ident] = decoder
            while len(self._models) > MODEL_CACHE:
                self._models.popitem(last=False)
        return decoder

    def delete(self, ident: str, *, by: Mapping[str, Any] | None = None,
               reason: str | None = None) -> None:
        """Delete a decoder and its parameter versions (its audit rows stay), with the audit
        event ``decoder.delete`` naming who (``by``: ``actor``, ``user``, ``source``,
        ``note``; None: the system); :class:`Busy` while a job works on it."""
        with self.db.write() as c:
            row = c.execute("SELECT file FROM decoders WHERE id = ?", (ident,)).fetchone()
            if row is None:
                raise NotFound("decoder", ident)
            self.jobs.refuse_if_busy(c, "decoder", ident, [ident])
            self.audit_delete(c, ident, by=by, reason=reason or "delete the decoder")
            c.execute("DELETE FROM decoders WHERE id = ?", (ident,))
            self.parameters.audit.seals.deleted(c, [ident])
        self.remove_files([(ident, row["file"])])

    def audit_delete(self, c: sqlite3.Connection, ident: str, *,
                     by: Mapping[str, Any] | None, reason: str) -> None:
        """The audit event ``decoder.delete`` of decoder ``ident`` (its session and last
        parameter version), in the caller's transaction ``c`` before the row goes."""
        row = c.execute(_WITH_VERSION + " WHERE d.id = ?", (ident,)).fetchone()
        self.parameters.audit.event(
            c, utc_now(), "decoder.delete", decoder=ident, version=row["params_version"],
            reason=reason, old={"decoder": ident, "session": row["session_id"],
                                "params_version": row["params_version"]}, **who(by))

    def count(self) -> int:
        with self.db.read() as c:
            return c.execute("SELECT COUNT(*) FROM decoders").fetchone()[0]

    def files(self) -> set[str]:
        """The stored names in ``decoder_files/`` that have a row."""
        with self.db.read() as c:
            return {r[0] for r in c.execute("SELECT file FROM decoders")}

    def of_session(self, c: sqlite3.Connection, session_id: str) -> list[tuple[str, str]]:
        """``(id, file)`` of a session's decoders, read through the caller's connection."""
        rows = c.execute(
            "SELECT id, file FROM decoders WHERE session_id = ?", (session_id,)
        ).fetchall()
        return [(r["id"], r["file"]) for r in rows]

    def remove_files(self, decoders: list[tuple[str, str]]) -> None:
        """After their rows are deleted: unlink the ``(id, file)`` files, forget the models."""
        for _, name in decoders:
            (self.db.decoder_dir / name).unlink(missing_ok=True)
        with self._lock:
            for ident, _ in decoders:
                self._models.pop(ident, None)


def _decoder_row(row: sqlite3.Row) -> dict[str, Any]:
    info = json.loads(row["info"])
    keys = row.keys()
    version = row["params_version"] if "params_version" in keys else None
    return {
        "id": row["id"], "session": row["session_id"], "created": row["created"], **info,
        "params_version": version,
    }
