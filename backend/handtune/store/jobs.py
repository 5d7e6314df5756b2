"""Jobs: a row per background task (train, optimise, simulate, ...) with its state, progress
and result, owned by the server process that runs it (docs/design.md, "Store").

A job left queued or running by a server that is gone is marked failed when the next store
opens; a server marks its own unfinished jobs failed when it closes.
"""

from __future__ import annotations

import json
import os
import sqlite3
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from ..errors import Refused
from .db import Database, dumps, new_id, utc_now
from .errors import Busy, NotFound

JOB_STATES = ("queued", "running", "done", "failed")
_UNFINISHED = "state IN ('queued', 'running')"


class JobRepository:
    """The ``jobs`` table; ``owner`` ("pid:instance") marks the jobs this store creates."""

    def __init__(self, db: Database, owner: str):
        self.db = db
        self.owner = owner
        # At most this many of this store's jobs queued or running at once (the server's
        # settings.max_queued_jobs); one more is refused with 429. None: no cap.
        self.max_unfinished: int | None = None
        # Other users of stored sessions and decoders (the live loop): each is called with the
        # ids a delete would remove and returns why one of them cannot go, or None.
        self.busy_checks: list[Callable[[Sequence[str]], str | None]] = []

    def create(
        self, kind: str, subject: str | None, request: Mapping[str, Any] | None = None
    ) -> dict[str, Any]:
        ident, now = new_id("job"), utc_now()
        with self.db.write() as c:
            if self.max_unfinished is not None:
                n = c.execute(f"SELECT COUNT(*) FROM jobs WHERE owner = ? AND {_UNFINISHED}",
                              (self.owner,)).fetchone()[0]
                if n >= self.max_unfinished:
                    raise Refused(429, f"jobs: {n} jobs are queued or running, the most this "
                                       "server takes (settings.max_queued_jobs); try again "
                                       "when one has finished")
            c.execute(
                "INSERT INTO jobs (id, kind, state, subject, request, owner, created, updated) "
                "VALUES (?, ?, 'queued', ?, ?, ?, ?, ?)",
                (ident, kind, subject, dumps(dict(request or {})), self.owner, now, now),
            )
        return self.get(ident)

    def update(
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
                f"UPDATE jobs SET {', '.join(sets)} WHERE id = ? AND {_UNFINISHED}",
                (*args, ident),
            )

    def finish(self, ident: str, result: Any) -> None:
        with self.db.write() as c:
            self.finish_in(c, ident, result)

    def finish_in(self, c: sqlite3.Connection, ident: str, result: Any) -> None:
        """Mark a job done with ``result``, in the caller's transaction ``c``."""
        c.execute(
            "UPDATE jobs SET state = 'done', progress = 1, message = 'done', result = ?, "
            "updated = ? WHERE id = ?",
            (dumps(result), utc_now(), ident),
        )

    def fail(self, ident: str, message: str) -> None:
        self.update(ident, state="failed", message=message)

    def get(self, ident: str) -> dict[str, Any]:
        with self.db.read() as c:
            row = c.execute("SELECT * FROM jobs WHERE id = ?", (ident,)).fetchone()
        if row is None:
            raise NotFound("job", ident)
        return _job_row(row)

    def all(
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

    def count_unfinished(self) -> int:
        with self.db.read() as c:
            return c.execute(f"SELECT COUNT(*) FROM jobs WHERE {_UNFINISHED}").fetchone()[0]

    def refuse_if_busy(
        self, c: sqlite3.Connection, kind: str, ident: str, subjects: Sequence[str]
    ) -> None:
        """Raise :class:`Busy` when an unfinished job works on any of ``subjects``; read
        through ``c`` so that a delete checks and deletes in one transaction."""
        marks = ", ".join("?" * len(subjects))
        job = c.execute(
            f"SELECT id, kind FROM jobs WHERE {_UNFINISHED} AND subject IN ({marks}) LIMIT 1",
            list(subjects),
        ).fetchone()
        if job is not None:
            raise Busy(f"{kind} {ident!r}: {job['kind']} job {job['id']} is still working on "
                       "it; wait for it to finish")
        for check in list(self.busy_checks):
            reason = check(subjects)
            if reason is not None:
                raise Busy(f"{kind} {ident!r}: {reason}")

    # -- recovery --------------------------------------------------------------------------
    def fail_interrupted(self) -> int:
        """Mark failed the jobs left queued or running by a server that is gone; their count."""
        with self.db.write() as c:
            rows = c.execute(f"SELECT id, owner FROM jobs WHERE {_UNFINISHED}").fetchall()
            gone = [r["id"] for r in rows if not _owner_alive(r["owner"])]
            for ident in gone:
                c.execute(
                    "UPDATE jobs SET state = 'failed', message = 'interrupted by a restart', "
                    "updated = ? WHERE id = ?",
                    (utc_now(), ident),
                )
        return len(gone)

    def fail_own(self) -> None:
        """Mark failed this store's unfinished jobs (on a shutdown)."""
        with self.db.write() as c:
            c.execute(
                "UPDATE jobs SET state = 'failed', message = 'interrupted by a shutdown', "
                f"updated = ? WHERE owner = ? AND {_UNFINISHED}",
                (utc_now(), self.owner),
            )


def _job_row(row: sqlite3.Row) -> dict[str, Any]:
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
