"""The data directory: sessions, decoders, parameter versions, jobs and the audit log.

Layout of ``data_dir``::

    handtune.db          SQLite (WAL): metadata, parameter versions, jobs, audit
    session_files/       <session id>.npz, uncompressed format 1
    decoder_files/       <decoder id>.json, the portable decoder as trained
    tmp/                 uploads and job outputs before they are renamed into place

A file is always written to a temporary name and renamed, then its row is inserted in one
transaction; a crash between the two leaves an orphan file without a row, which the next
open removes. Arrays are never kept in memory beyond a small cache.
"""

from __future__ import annotations

import collections
import json
import logging
import os
import secrets
import shutil
import threading
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ..decoder import Decoder
from ..files import write_atomic
from ..session import Session, load_session
from . import arrays
from .audit import GENESIS, SOURCES, row_hash, verify_chain
from .db import Database, dumps, normalise_time, utc_now
from .params import ParamSet, defaults_for, diff, params_from_dicts

log = logging.getLogger(__name__)

ORPHAN_AGE_S = 60.0  # files younger than this may belong to another live writer
JOB_STATES = ("queued", "running", "done", "failed")
ParamListener = Callable[[str, ParamSet], None]


class StoreError(Exception):
    """Base of the store's errors."""


class NotFound(StoreError, LookupError):
    def __init__(self, kind: str, ident: str):
        super().__init__(f"{kind} {ident!r} not found")
        self.kind, self.ident = kind, ident


class Busy(StoreError):
    """A job still works on what the caller wants to delete."""


class StaleVersion(StoreError):
    """The caller's parameter version is not the current one."""

    def __init__(self, decoder: str, expected: int, current: int):
        super().__init__(
            f"params of decoder {decoder!r}: version {expected} is stale, current is {current}"
        )
        self.expected, self.current = expected, current


def new_id(prefix: str) -> str:
    return f"{prefix}-{secrets.token_hex(6)}"


def session_summary(session: Session) -> dict[str, Any]:
    """The metadata row of a session: what the sessions list shows."""
    meta = session.meta
    return {
        "participant": meta.get("participant") if isinstance(meta.get("participant"), str) else None,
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


class Store:
    """Everything the server keeps, in ``data_dir``.

    Thread-safe: one connection behind a lock; parameter updates are one immediate transaction
    each. ``param_listeners`` are called as ``listener(decoder_id, params)`` after every
    committed parameter change (the live loop picks the change up on its next tick).
    """

    def __init__(self, data_dir: str | os.PathLike[str], *, session_cache: int = 2):
        self.data_dir = Path(data_dir)
        self.session_dir = self.data_dir / "session_files"
        self.decoder_dir = self.data_dir / "decoder_files"
        self.tmp_dir = self.data_dir / "tmp"
        for d in (self.data_dir, self.session_dir, self.decoder_dir, self.tmp_dir):
            d.mkdir(parents=True, exist_ok=True)
        self.db = Database(self.data_dir / "handtune.db")
        self.owner = f"{os.getpid()}:{secrets.token_hex(4)}"
        self.param_listeners: list[ParamListener] = []
        self._cache_lock = threading.Lock()
        self._sessions: collections.OrderedDict[str, Session] = collections.OrderedDict()
        self._decoders: collections.OrderedDict[str, Decoder] = collections.OrderedDict()
        self._session_cache = session_cache
        self._params_cache: dict[str, ParamSet] = {}
        self.interrupted = self._fail_interrupted_jobs()
        self._sweep_orphans()

    def close(self) -> None:
        """Mark this server's unfinished jobs failed and close the database."""
        with self.db.write() as c:
            c.execute(
                "UPDATE jobs SET state = 'failed', message = 'interrupted by a shutdown', "
                "updated = ? WHERE owner = ? AND state IN ('queued', 'running')",
                (utc_now(), self.owner),
            )
        self.db.close()

    # -- recovery --------------------------------------------------------------------------
    def _fail_interrupted_jobs(self) -> int:
        """Jobs left queued or running by a server that is gone are marked failed."""
        with self.db.write() as c:
            rows = c.execute(
                "SELECT id, owner FROM jobs WHERE state IN ('queued', 'running')"
            ).fetchall()
            gone = [r["id"] for r in rows if not _owner_alive(r["owner"])]
            for ident in gone:
                c.execute(
                    "UPDATE jobs SET state = 'failed', message = 'interrupted by a restart', "
                    "updated = ? WHERE id = ?",
                    (utc_now(), ident),
                )
        return len(gone)

    def _sweep_orphans(self) -> None:
        with self.db.read() as c:
            sessions = {r[0] for r in c.execute("SELECT file FROM sessions")}
            decoders = {r[0] for r in c.execute("SELECT file FROM decoders")}
        now = time.time()
        for folder, known in (
            (self.session_dir, sessions), (self.decoder_dir, decoders), (self.tmp_dir, set())
        ):
            for path in folder.iterdir():
                if path.name in known:
                    continue
                try:
                    if now - path.stat().st_mtime > ORPHAN_AGE_S:
                        if path.is_dir():
                            shutil.rmtree(path)
                        else:
                            path.unlink()
                        log.warning("removed orphan file %s", path)
                except FileNotFoundError:
                    pass

    def tmp_path(self, suffix: str) -> Path:
        """A fresh name in ``tmp/`` for an upload or a job's output."""
        return self.tmp_dir / f"{secrets.token_hex(8)}{suffix}"

    def counts(self) -> dict[str, int]:
        """Numbers of sessions, decoders and unfinished jobs."""
        with self.db.read() as c:
            return {
                "sessions": c.execute("SELECT COUNT(*) FROM sessions").fetchone()[0],
                "decoders": c.execute("SELECT COUNT(*) FROM decoders").fetchone()[0],
                "jobs_running": c.execute(
                    "SELECT COUNT(*) FROM jobs WHERE state IN ('queued', 'running')"
                ).fetchone()[0],
            }

    # -- sessions --------------------------------------------------------------------------
    def add_session(
        self, tmp_file: Path, summary: Mapping[str, Any], *, original_name: str | None,
        source: str, session: Session | None = None,
    ) -> dict[str, Any]:
        """Move a validated session file into place and insert its row.

        ``tmp_file`` must be in this store's data directory (a rename); a compressed file is
        rewritten uncompressed from ``session`` so that it can be mapped.
        """
        ident = new_id("ses")
        name = f"{ident}.npz"
        final = self.session_dir / name
        try:
            if arrays.is_stored(tmp_file):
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
        except BaseException:
            final.unlink(missing_ok=True)
            raise
        return self.get_session(ident)

    def list_sessions(self) -> list[dict[str, Any]]:
        with self.db.read() as c:
            rows = c.execute("SELECT * FROM sessions ORDER BY created, id").fetchall()
        return [_session_row(r) for r in rows]

    def get_session(self, ident: str) -> dict[str, Any]:
        with self.db.read() as c:
            row = c.execute("SELECT * FROM sessions WHERE id = ?", (ident,)).fetchone()
        if row is None:
            raise NotFound("session", ident)
        return _session_row(row)

    def session_path(self, ident: str) -> Path:
        with self.db.read() as c:
            row = c.execute("SELECT file FROM sessions WHERE id = ?", (ident,)).fetchone()
        if row is None:
            raise NotFound("session", ident)
        return self.session_dir / row["file"]

    def load_session(self, ident: str) -> Session:
        """The whole session (validated); the last ``session_cache`` loaded are kept."""
        with self._cache_lock:
            if ident in self._sessions:
                self._sessions.move_to_end(ident)
                return self._sessions[ident]
        session = load_session(self.session_path(ident))
        if self._session_cache > 0:
            with self._cache_lock:
                self._sessions[ident] = session
                while len(self._sessions) > self._session_cache:
                    self._sessions.popitem(last=False)
        return session

    def session_arrays(self, ident: str) -> dict[str, Any]:
        """Read-only memory maps of ``features`` (T, C) and ``kinematics`` (T, D) and the small
        arrays loaded: ``trial_bounds`` (N, 2), ``rate_hz``, ``channel_kinds``,
        ``channel_names`` (or None), ``dof_names``."""
        path = self.session_path(ident)
        out: dict[str, Any] = {
            key: arrays.map_member(path, key) for key in ("features", "kinematics")
        }
        out["trial_bounds"] = np.array(arrays.map_member(path, "trial_bounds"))
        out["rate_hz"] = float(arrays.map_member(path, "rate_hz"))
        for key in ("channel_kinds", "channel_names", "dof_names"):
            try:
                out[key] = [str(v) for v in arrays.map_member(path, key)]
            except KeyError:
                out[key] = None
        return out

    def delete_session(self, ident: str) -> list[str]:
        """Delete a session and its decoders (their audit rows stay). Returns the decoder ids."""
        with self.db.write() as c:
            row = c.execute("SELECT file FROM sessions WHERE id = ?", (ident,)).fetchone()
            if row is None:
                raise NotFound("session", ident)
            decoders = c.execute(
                "SELECT id, file FROM decoders WHERE session_id = ?", (ident,)
            ).fetchall()
            self._refuse_if_busy(c, "session", ident, [ident, *(d["id"] for d in decoders)])
            c.execute("DELETE FROM sessions WHERE id = ?", (ident,))
        (self.session_dir / row["file"]).unlink(missing_ok=True)
        for d in decoders:
            (self.decoder_dir / d["file"]).unlink(missing_ok=True)
        with self._cache_lock:
            self._sessions.pop(ident, None)
            for d in decoders:
                self._decoders.pop(d["id"], None)
        return [d["id"] for d in decoders]

    @staticmethod
    def _refuse_if_busy(c: Any, kind: str, ident: str, subjects: list[str]) -> None:
        marks = ", ".join("?" * len(subjects))
        job = c.execute(
            f"SELECT id, kind FROM jobs WHERE state IN ('queued', 'running') "
            f"AND subject IN ({marks}) LIMIT 1", subjects,
        ).fetchone()
        if job is not None:
            raise Busy(f"{kind} {ident!r}: {job['kind']} job {job['id']} is still working on "
                       "it; wait for it to finish")

    # -- decoders --------------------------------------------------------------------------
    def add_decoder(
        self, decoder: Decoder | None, info: Mapping[str, Any], *, session_id: str | None,
        params: ParamSet | None = None, actor: str = "system", source: str = "api",
        job_id: str | None = None, document: str | None = None,
    ) -> dict[str, Any]:
        """Store a fitted decoder: its file (temp + rename), then in one transaction its row,
        parameter version 1 (``params`` or the training defaults) and, when ``job_id`` is
        given, that job marked done with result ``{"decoder": id}``.

        ``decoder`` may be None when ``document`` (its JSON) and ``params`` are given: a job
        worker made both, and rebuilding the filter here would only cost the server time.
        """
        ident = new_id("dec")
        name = f"{ident}.json"
        final = self.decoder_dir / name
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
                self._insert_version(c, ident, first, now, actor, source, "trained defaults")
                if job_id is not None:
                    _finish_job(c, job_id, {"decoder": ident})
        except BaseException:
            final.unlink(missing_ok=True)
            raise
        return self.get_decoder(ident)

    def list_decoders(self, session_id: str | None = None) -> list[dict[str, Any]]:
        query = "SELECT d.*, (SELECT MAX(version) FROM param_versions p WHERE p.decoder_id = d.id)"
        query += " AS params_version FROM decoders d"
        args: tuple[Any, ...] = ()
        if session_id is not None:
            query += " WHERE d.session_id = ?"
            args = (session_id,)
        with self.db.read() as c:
            rows = c.execute(query + " ORDER BY d.created, d.id", args).fetchall()
        return [_decoder_row(r) for r in rows]

    def get_decoder(self, ident: str) -> dict[str, Any]:
        with self.db.read() as c:
            row = c.execute(
                "SELECT d.*, (SELECT MAX(version) FROM param_versions p WHERE p.decoder_id = d.id)"
                " AS params_version FROM decoders d WHERE d.id = ?",
                (ident,),
            ).fetchone()
        if row is None:
            raise NotFound("decoder", ident)
        return _decoder_row(row)

    def decoder_path(self, ident: str) -> Path:
        with self.db.read() as c:
            row = c.execute("SELECT file FROM decoders WHERE id = ?", (ident,)).fetchone()
        if row is None:
            raise NotFound("decoder", ident)
        return self.decoder_dir / row["file"]

    def decoder_model(self, ident: str) -> Decoder:
        """The fitted decoder as trained (thresholds/gains of its file; the current ones are
        :meth:`params`). Cached; treat it as read-only."""
        with self._cache_lock:
            if ident in self._decoders:
                self._decoders.move_to_end(ident)
                return self._decoders[ident]
        decoder = Decoder.from_json(self.decoder_path(ident).read_text())
        with self._cache_lock:
            self._decoders[ident] = decoder
            while len(self._decoders) > 8:
                self._decoders.popitem(last=False)
        return decoder

    def delete_decoder(self, ident: str) -> None:
        with self.db.write() as c:
            row = c.execute("SELECT file FROM decoders WHERE id = ?", (ident,)).fetchone()
            if row is None:
                raise NotFound("decoder", ident)
            self._refuse_if_busy(c, "decoder", ident, [ident])
            c.execute("DELETE FROM decoders WHERE id = ?", (ident,))
        (self.decoder_dir / row["file"]).unlink(missing_ok=True)
        with self._cache_lock:
            self._decoders.pop(ident, None)

    # -- parameters ------------------------------------------------------------------------
    def params(self, decoder_id: str, version: int | None = None) -> ParamSet:
        """The current parameters (or a given version)."""
        with self.db.read() as c:
            return self._read_params(c, decoder_id, version)

    def _read_params(self, c: Any, decoder_id: str, version: int | None) -> ParamSet:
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
            exists = c.execute("SELECT 1 FROM decoders WHERE id = ?", (decoder_id,)).fetchone()
            if exists is None:
                raise NotFound("decoder", decoder_id)
            raise NotFound("params version", f"{decoder_id} v{version}")
        # A (decoder, version) row never changes (append-only), so its parsed form is kept.
        cached = self._params_cache.get(decoder_id)
        if cached is not None and cached.version == row["version"]:
            return cached
        dofs = json.loads(row["dofs"])
        params = params_from_dicts(row["version"], dofs, [d["name"] for d in dofs])
        if version is None:
            self._params_cache[decoder_id] = params
        return params

    def update_params(
        self, decoder_id: str, change: Callable[[ParamSet], ParamSet], *,
        expected_version: int | None = None, actor: str, source: str, reason: str | None = None,
    ) -> tuple[ParamSet, list[tuple[str, Any, Any]]]:
        """Read-modify-write of the current parameters in one immediate transaction.

        ``change(current)`` returns the new set (its version is ignored). When nothing differs,
        no version and no audit row are written. Every changed leaf gets an audit row.

        Returns:
            (the resulting current set, the list of (path, old, new) changes).

        Raises:
            NotFound, StaleVersion (``expected_version`` given and not current), ParamsError.
        """
        if source not in SOURCES:
            raise ValueError(f"source: expected one of {SOURCES}, got {source!r}")
        with self.db.write() as c:
            current = self._read_params(c, decoder_id, None)
            if expected_version is not None and expected_version != current.version:
                raise StaleVersion(decoder_id, expected_version, current.version)
            proposed = change(current)
            if proposed.names != current.names:
                raise ValueError("params: the DOFs of a decoder cannot change")
            changes = diff(current, proposed)
            if not changes:
                return current, []
            new = ParamSet(current.version + 1, proposed.dofs)
            now = utc_now()
            self._insert_version(c, decoder_id, new, now, actor, source, reason)
            self._append_audit(c, now, actor, source, decoder_id, new.version, changes, reason)
        self._params_cache[decoder_id] = new
        for listener in list(self.param_listeners):
            try:
                listener(decoder_id, new)
            except Exception:  # a broken listener must not undo a committed change
                log.exception("parameter listener %r failed", listener)
        return new, changes

    def _insert_version(
        self, c: Any, decoder_id: str, params: ParamSet, now: str, actor: str, source: str,
        reason: str | None,
    ) -> None:
        c.execute(
            "INSERT INTO param_versions (decoder_id, version, created, actor, source, reason, dofs)"
            " VALUES (?, ?, ?, ?, ?, ?, ?)",
            (decoder_id, params.version, now, actor, source, reason,
             dumps([d.to_dict() for d in params.dofs])),
        )

    def history(self, decoder_id: str) -> list[dict[str, Any]]:
        """Every parameter version, oldest first, with who made it and what changed."""
        self.get_decoder(decoder_id)
        with self.db.read() as c:
            versions = c.execute(
                "SELECT * FROM param_versions WHERE decoder_id = ? ORDER BY version", (decoder_id,)
            ).fetchall()
            audit = c.execute(
                "SELECT version, path, old, new FROM audit WHERE decoder = ? ORDER BY id",
                (decoder_id,),
            ).fetchall()
        changes: dict[int, list[dict[str, Any]]] = collections.defaultdict(list)
        for a in audit:
            changes[a["version"]].append(
                {"path": a["path"], "old": json.loads(a["old"]), "new": json.loads(a["new"])}
            )
        return [
            {
                "version": v["version"], "created": v["created"], "actor": v["actor"],
                "source": v["source"], "reason": v["reason"],
                "changes": changes.get(v["version"], []), "dofs": json.loads(v["dofs"]),
            }
            for v in versions
        ]

    # -- audit -----------------------------------------------------------------------------
    def _append_audit(
        self, c: Any, now: str, actor: str, source: str, decoder: str, version: int,
        changes: list[tuple[str, Any, Any]], reason: str | None,
    ) -> None:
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

    def audit(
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

    def verify_audit(self) -> dict[str, Any]:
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

    # -- jobs ------------------------------------------------------------------------------
    def create_job(
        self, kind: str, subject: str | None, request: Mapping[str, Any] | None = None
    ) -> dict[str, Any]:
        ident, now = new_id("job"), utc_now()
        with self.db.write() as c:
            c.execute(
                "INSERT INTO jobs (id, kind, state, subject, request, owner, created, updated) "
                "VALUES (?, ?, 'queued', ?, ?, ?, ?, ?)",
                (ident, kind, subject, dumps(dict(request or {})), self.owner, now, now),
            )
        return self.get_job(ident)

    def update_job(
        self, ident: str, *, state: str | None = None, progress: float | None = None,
        message: str | None = None, result: Any = None,
    ) -> None:
        """Set any of state, progress (0..1), message and result of an unfinished job."""
        sets, args = ["updated = ?"], [utc_now()]
        if state is not None:
            if state not in JOB_STATES:
                raise ValueError(f"state: {state!r} is not one of {JOB_STATES}")
            sets.append("state = ?")
            args.append(state)
        if progress is not None:
            sets.append("progress = ?")
            args.append(min(max(float(progress), 0.0), 1.0))
        if message is not None:
            sets.append("message = ?")
            args.append(message)
        if result is not None:
            sets.append("result = ?")
            args.append(dumps(result))
        with self.db.write() as c:
            c.execute(
                f"UPDATE jobs SET {', '.join(sets)} WHERE id = ? AND state IN ('queued', 'running')",
                (*args, ident),
            )

    def finish_job(self, ident: str, result: Any) -> None:
        with self.db.write() as c:
            _finish_job(c, ident, result)

    def fail_job(self, ident: str, message: str) -> None:
        self.update_job(ident, state="failed", message=message)

    def get_job(self, ident: str) -> dict[str, Any]:
        with self.db.read() as c:
            row = c.execute("SELECT * FROM jobs WHERE id = ?", (ident,)).fetchone()
        if row is None:
            raise NotFound("job", ident)
        return _job_row(row)

    def list_jobs(
        self, subject: str | None = None, kind: str | None = None, state: str | None = None,
        limit: int = 100,
    ) -> list[dict[str, Any]]:
        """Newest first."""
        query, args = "SELECT * FROM jobs WHERE 1 = 1", []
        for column, value in (("subject", subject), ("kind", kind), ("state", state)):
            if value is not None:
                query += f" AND {column} = ?"
                args.append(value)
        query += " ORDER BY created DESC, id DESC LIMIT ?"
        args.append(int(limit))
        with self.db.read() as c:
            return [_job_row(r) for r in c.execute(query, args).fetchall()]


# -- rows -----------------------------------------------------------------------------------
def _finish_job(c: Any, ident: str, result: Any) -> None:
    c.execute(
        "UPDATE jobs SET state = 'done', progress = 1, message = 'done', result = ?, updated = ? "
        "WHERE id = ?",
        (dumps(result), utc_now(), ident),
    )


def _session_row(row: Any) -> dict[str, Any]:
    info = json.loads(row["info"])
    return {"id": row["id"], "created": row["created"], **info}


def _decoder_row(row: Any) -> dict[str, Any]:
    info = json.loads(row["info"])
    keys = row.keys()
    version = row["params_version"] if "params_version" in keys else None
    return {
        "id": row["id"], "session": row["session_id"], "created": row["created"], **info,
        "params_version": version,
    }


def _job_row(row: Any) -> dict[str, Any]:
    return {
        "id": row["id"], "kind": row["kind"], "state": row["state"],
        "progress": row["progress"], "message": row["message"],
        "result": json.loads(row["result"]) if row["result"] is not None else None,
        "subject": row["subject"], "request": json.loads(row["request"]),
        "created": row["created"], "updated": row["updated"],
    }


def _owner_alive(owner: str) -> bool:
    """Whether the server process that owns a job still runs (another process, not us: our
    own earlier instances in this process are gone when a new store opens)."""
    try:
        pid = int(owner.split(":", 1)[0])
    except ValueError:
        return False
    if pid == os.getpid():
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True
