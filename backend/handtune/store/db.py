"""The data directory and its one SQLite connection, shared by the repositories
(docs/design.md, "Store").

Layout of ``data_dir``::

    handtune.db          SQLite (WAL): metadata, parameter versions, jobs, audit
    session_files/       <session id>.npz, uncompressed format 1
    decoder_files/       <decoder id>.json, the portable decoder as trained
    tmp/                 uploads and job outputs before they are renamed into place

One connection is shared by the server's threads behind a lock. WAL mode lets other processes
(a second server, a CLI) read while one writes; every write is one ``BEGIN IMMEDIATE``
transaction, so a read-modify-write (a parameter PATCH) is atomic across threads and
processes. A repository method that must join a caller's transaction takes its connection
``c`` as the first argument instead of opening its own.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import secrets
import shutil
import sqlite3
import threading
import time
from collections.abc import Iterator, Mapping
from collections.abc import Set as AbstractSet
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from .schema import ADDED_COLUMNS, SCHEMA, SCHEMA_VERSION

try:
    import fcntl
except ImportError:  # pragma: no cover - not POSIX
    fcntl = None  # type: ignore[assignment]

log = logging.getLogger(__name__)

BUSY_TIMEOUT_MS = 10_000
ORPHAN_AGE_S = 60.0  # files of no known owner younger than this may belong to a live writer
INSTANCE_DIR = "instances"  # <instance>.lock: held (flock) by each open Database


def utc_now() -> str:
    """ISO 8601 UTC with microseconds and a ``Z``; sorts as text in time order."""
    return datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%S.%fZ")


def normalise_time(text: str) -> str:
    """Any ISO 8601 time (naive = UTC) in the stored form; ValueError when malformed."""
    moment = datetime.fromisoformat(text.strip())
    if moment.tzinfo is None:
        moment = moment.replace(tzinfo=UTC)
    return moment.astimezone(UTC).strftime("%Y-%m-%dT%H:%M:%S.%fZ")


def dumps(value: Any) -> str:
    return json.dumps(value, separators=(",", ":"), allow_nan=False)


def new_id(prefix: str) -> str:
    """A fresh row id such as ``ses-0123456789ab``."""
    return f"{prefix}-{secrets.token_hex(6)}"


def add_missing_columns(conn: sqlite3.Connection) -> list[str]:
    """Add the :data:`~.schema.ADDED_COLUMNS` an older store lacks; returns ``table.column``
    of each one added."""
    added = []
    for table, column, declaration in ADDED_COLUMNS:
        present = {row[1] for row in conn.execute(f"PRAGMA table_info({table})")}
        if column not in present:
            conn.execute(f'ALTER TABLE {table} ADD COLUMN "{column}" {declaration}')
            added.append(f"{table}.{column}")
    return added


class Database:
    """``data_dir`` (created when missing) and its connection: ``read()`` and ``write()``
    context managers under one lock."""

    def __init__(self, data_dir: str | os.PathLike[str]):
        self.data_dir = Path(data_dir)
        self.session_dir = self.data_dir / "session_files"
        self.decoder_dir = self.data_dir / "decoder_files"
        self.tmp_dir = self.data_dir / "tmp"
        self.instance_dir = self.data_dir / INSTANCE_DIR
        for d in (self.data_dir, self.session_dir, self.decoder_dir, self.tmp_dir,
                  self.instance_dir):
            d.mkdir(parents=True, exist_ok=True)
        # This open store's lock: a live one holds it, so a restart tells the temporary files
        # of a dead server (removed at once) from those of a live one (left alone).
        self.instance, self._instance_fd = _hold_instance_lock(self.instance_dir)
        self.path = self.data_dir / "handtune.db"
        self._lock = threading.RLock()
        self._conn = sqlite3.connect(
            self.path, isolation_level=None, check_same_thread=False,
            timeout=BUSY_TIMEOUT_MS / 1000,
        )
        self._conn.row_factory = sqlite3.Row
        conn = self._conn
        conn.execute(f"PRAGMA busy_timeout = {BUSY_TIMEOUT_MS}")
        mode = conn.execute("PRAGMA journal_mode = WAL").fetchone()[0]
        if str(mode).lower() != "wal":
            raise RuntimeError(f"{self.path}: SQLite refused WAL mode (got {mode})")
        # NORMAL in WAL mode: a commit survives a crash of the server; only a power cut can lose
        # the last transactions, never corrupt the database.
        conn.execute("PRAGMA synchronous = NORMAL")
        conn.execute("PRAGMA foreign_keys = ON")
        # executescript commits on its own, so it runs outside write()'s transaction.
        with self._lock:
            conn.executescript(SCHEMA)
            add_missing_columns(conn)
            row = conn.execute("SELECT value FROM meta WHERE key = 'schema'").fetchone()
            if row is None:
                conn.execute(
                    "INSERT OR IGNORE INTO meta (key, value) VALUES ('schema', ?)",
                    (str(SCHEMA_VERSION),),
                )
            elif int(row[0]) != SCHEMA_VERSION:
                raise RuntimeError(
                    f"{self.path}: store schema {row[0]} is not {SCHEMA_VERSION} "
                    "(a newer handtune?)"
                )

    def close(self) -> None:
        with self._lock:
            self._conn.close()
            if self._instance_fd is not None:
                (self.instance_dir / f"{self.instance}.lock").unlink(missing_ok=True)
                os.close(self._instance_fd)
                self._instance_fd = None

    def instance_alive(self, instance: str) -> bool:
        """Whether the store ``instance`` (8 hex digits) is open in a live process: its lock
        file exists and is locked. Without ``fcntl`` (not POSIX) every instance counts as
        alive."""
        if instance == self.instance:
            return self._instance_fd is not None
        if fcntl is None:
            return True
        path = self.instance_dir / f"{instance}.lock"
        try:
            fd = os.open(path, os.O_RDWR)
        except FileNotFoundError:
            return False
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            return True
        finally:
            os.close(fd)
        return False

    @contextlib.contextmanager
    def read(self) -> Iterator[sqlite3.Connection]:
        with self._lock:
            yield self._conn

    @contextlib.contextmanager
    def write(self) -> Iterator[sqlite3.Connection]:
        """One immediate transaction: committed on success, rolled back on any exception."""
        with self._lock:
            conn = self._conn
            conn.execute("BEGIN IMMEDIATE")
            try:
                yield conn
                conn.execute("COMMIT")
            except BaseException:
                # SQLite has rolled back already after some errors (a full disk): never let
                # a failing ROLLBACK hide the error that caused it.
                if conn.in_transaction:
                    try:
                        conn.execute("ROLLBACK")
                    except sqlite3.Error:
                        log.exception("%s: rollback failed", self.path)
                raise

    def tmp_path(self, suffix: str) -> Path:
        """A fresh name in ``tmp/`` for an upload or a job's output: ``<instance>-<16 hex>``
        and ``suffix``, so that a restart knows whose it is."""
        return self.tmp_dir / f"{self.instance}-{secrets.token_hex(8)}{suffix}"

    def sweep_orphans(self, known: Mapping[Path, AbstractSet[str]]) -> list[Path]:
        """Remove what a crash left: every entry of ``tmp/`` and of each folder of ``known``
        whose name is not in that folder's set, unless younger than :data:`ORPHAN_AGE_S`.

        A file is always written to a temporary name and renamed, then its row is inserted;
        a crash between the two leaves a file without a row. A temporary file named after a
        store instance (:meth:`tmp_path`) whose lock is free belongs to a dead server and goes
        at once, whatever its age; one of a live instance stays. Returns the removed paths.
        """
        removed = []
        now = time.time()
        dead: dict[str, bool] = {}
        for lock in self.instance_dir.glob("*.lock"):
            instance = lock.stem
            if instance != self.instance and not self.instance_alive(instance):
                dead[instance] = True
                lock.unlink(missing_ok=True)
        for folder, names in {self.tmp_dir: frozenset(), **known}.items():
            for path in folder.iterdir():
                if path.name in names:
                    continue
                owner = _instance_of(path.name) if folder == self.tmp_dir else None
                if owner is not None and (owner == self.instance
                                          or (owner not in dead and self.instance_alive(owner))):
                    continue  # a live store's temporary file
                try:
                    if owner is not None or now - path.stat().st_mtime > ORPHAN_AGE_S:
                        if path.is_dir():
                            shutil.rmtree(path)
                        else:
                            path.unlink()
                        log.warning("removed orphan file %s", path)
                        removed.append(path)
                except FileNotFoundError:
                    pass
        return removed


def _instance_of(name: str) -> str | None:
    """The store instance a temporary name starts with (``<8 hex>-``), or None."""
    head, sep, _ = name.partition("-")
    if sep and len(head) == 8 and all(ch in "0123456789abcdef" for ch in head):
        return head
    return None


def _hold_instance_lock(folder: Path) -> tuple[str, int | None]:
    """A new instance id and the descriptor of its lock file, locked (``flock``, released
    when the process ends however it ends)."""
    while True:
        instance = secrets.token_hex(4)
        path = folder / f"{instance}.lock"
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_EXCL, 0o600)
        except FileExistsError:
            continue
        if fcntl is None:
            return instance, fd
        fcntl.flock(fd, fcntl.LOCK_EX)
        try:
            same = os.fstat(fd).st_ino == os.stat(path).st_ino
        except FileNotFoundError:
            same = False
        if same:  # not removed by a sweep between the open and the lock
            os.write(fd, f"{os.getpid()}\n".encode())
            return instance, fd
        os.close(fd)
