"""What a data directory must hold before a store opens in it (docs/design.md, "Audit trail",
"A store that must not forget it existed").

A store is its database ``handtune.db`` and, outside it, the audit key that seals it
(:mod:`.seal_key`). The two exist together or not at all:

- neither: a new store, made only by a command that may make one (``handtune serve``, the
  demo); a command that only reads a store refuses (:class:`NoStore`), so run from the wrong
  folder it neither creates ``./sessions`` nor verifies an empty trail;
- a key without its database (:class:`StoreLost`): the store the key sealed was lost or
  moved; opening would start a new, empty trail that verifies as if nothing had existed;
- a sealed database without its key (:class:`KeyLost`): its trail cannot be verified.

Both refuse until an admin says what to do: restore the missing file, or
:func:`replace_lost_store` (``handtune audit new-store``) / :func:`adopt_new_key`
(``handtune audit new-key``), each recorded in the new trail with who and why.
"""

from __future__ import annotations

import os
import sqlite3
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from .db import Database, utc_now
from .errors import StoreError
from .seal_key import default_key_file, key_id, read_key

__all__ = [
    "DATA_DIR_ENV", "DEFAULT_DATA_DIR", "STORE_FILE", "KeyLost", "NoStore", "StoreLost",
    "adopt_new_key", "check_data_dir", "check_key", "open_database", "replace_lost_store",
]

STORE_FILE = "handtune.db"
DATA_DIR_ENV = "HANDTUNE_DATA_DIR"
DEFAULT_DATA_DIR = "sessions"


class NoStore(StoreError):
    """A command that reads a store was pointed at a directory that holds none."""


class StoreLost(StoreError):
    """An audit key without the database it sealed."""


class KeyLost(StoreError):
    """A sealed database without its audit key."""


def _named(path: Path) -> str:
    """``path``, with its absolute form when it is relative (the folder it was run from)."""
    return str(path) if path.is_absolute() else f"{path} ({path.resolve()})"


def check_data_dir(data_dir: str | os.PathLike[str], key_file: str | os.PathLike[str] | None
                   = None, *, create: bool) -> None:
    """Before anything is opened or made in ``data_dir``: refuse a key without its database
    (:class:`StoreLost`) and, unless ``create``, a directory without a store (:class:`NoStore`).
    ``key_file``: None for the default (``$HANDTUNE_AUDIT_KEY_FILE`` or ``DIR/audit.key``)."""
    data_dir = Path(data_dir)
    key = Path(key_file) if key_file is not None else default_key_file(data_dir)
    database = data_dir / STORE_FILE
    if database.exists():
        return
    if key.exists():
        raise StoreLost(
            f"{_named(data_dir)}: the audit key {key} is there but its database {database} is "
            "not: the store it sealed was lost or moved. Restore handtune.db (with "
            "handtune.db-wal, if there was one) from a backup, or start a new store with "
            f"`handtune audit new-store --data-dir {data_dir} --reason TEXT` (the old key is "
            "kept, and the new trail begins by recording the loss)")
    if not create:
        raise NoStore(
            f"{_named(data_dir)}: no handtune store here (no {STORE_FILE}); give the server's "
            f"data directory with --data-dir DIR or ${DATA_DIR_ENV} (`handtune serve` or "
            "`handtune demo` makes a new store)")


def sealed(db: Database) -> bool:
    """Whether the database has seals (a store made before seals has none yet)."""
    with db.read() as c:
        try:
            return c.execute("SELECT 1 FROM seals LIMIT 1").fetchone() is not None
        except sqlite3.OperationalError:  # no seals table
            return False


def check_key(db: Database, key_file: str | os.PathLike[str] | None = None) -> None:
    """After opening: refuse a sealed database whose key file is missing (:class:`KeyLost`)."""
    key = Path(key_file) if key_file is not None else default_key_file(db.data_dir)
    if not key.exists() and sealed(db):
        raise KeyLost(
            f"{_named(db.data_dir)}: the database {db.path} was sealed with an audit key, but "
            f"the key file {key} is missing, so its trail cannot be verified. Restore the key "
            "file (or point --audit-key / $HANDTUNE_AUDIT_KEY_FILE at it), or continue under "
            f"a new key with `handtune audit new-key --data-dir {db.data_dir} --reason TEXT` "
            "(recorded in the trail; what was sealed before is sealed again as it is now)")


def open_database(data_dir: str | os.PathLike[str], key_file: str | os.PathLike[str] | None
                  = None, *, create: bool, need_key: bool = True) -> Database:
    """The checked :class:`~.db.Database` of ``data_dir``: :func:`check_data_dir`, then
    (``need_key``) :func:`check_key`; closed again when refused."""
    check_data_dir(data_dir, key_file, create=create)
    db = Database(data_dir)
    if need_key:
        try:
            check_key(db, key_file)
        except BaseException:
            db.close()
            raise
    return db


def replace_lost_store(data_dir: str | os.PathLike[str],
                       key_file: str | os.PathLike[str] | None = None, *,
                       by: Mapping[str, Any], reason: str) -> dict[str, Any]:
    """An admin's answer to :class:`StoreLost`: the old key is kept as
    ``<key>.lost-<UTC time>`` (a database found later verifies with it), a new store is made
    with a new key, and its first audit row is the event ``audit.new_store`` naming the lost
    store's key id, who (``by``: actor, user, source, note) and why. Returns
    ``{"retired_key", "old_key_id", "key_id"}``."""
    from .audit import AuditLog
    from .seals import Seals

    data_dir = Path(data_dir)
    key = Path(key_file) if key_file is not None else default_key_file(data_dir)
    if (data_dir / STORE_FILE).exists():
        raise StoreError(f"{_named(data_dir)}: {data_dir / STORE_FILE} is there: no store was "
                         "lost (`handtune audit verify` checks it)")
    old = read_key(key)
    if old is None:
        raise StoreError(f"{_named(data_dir)}: no audit key {key}: nothing was lost here "
                         "(`handtune serve` makes a new store)")
    retired = key.with_name(f"{key.name}.lost-{utc_now().replace(':', '')}")
    os.replace(key, retired)
    db = Database(data_dir)
    try:
        audit = AuditLog(db, Seals(db, key))  # a new key and its first seal
        with db.write() as c:
            audit.event(c, utc_now(), "audit.new_store", reason=reason,
                        old={"key_id": key_id(old), "key_file": str(retired)},
                        new={"key_id": audit.seals.key_id}, **_who(by))
        return {"retired_key": str(retired), "old_key_id": key_id(old),
                "key_id": audit.seals.key_id}
    finally:
        db.close()


def adopt_new_key(data_dir: str | os.PathLike[str], key_file: str | os.PathLike[str] | None
                  = None, *, by: Mapping[str, Any], reason: str) -> dict[str, Any]:
    """An admin's answer to :class:`KeyLost`: acknowledge the trail's problems (the missing
    key among them) under a new key (:meth:`~.seals.Seals.acknowledge`: everything is sealed
    again as it is now) and record the event ``audit.new_key`` with the problems, who and
    why. Returns ``{"acknowledged": [problem keys], "key_id", "state"}``."""
    from .audit import AuditLog
    from .seals import Seals

    key = Path(key_file) if key_file is not None else default_key_file(Path(data_dir))
    db = open_database(data_dir, key, create=False, need_key=False)
    try:
        if key.exists():
            raise StoreError(f"{_named(db.data_dir)}: the audit key {key} is there: nothing to "
                             "replace (`handtune audit verify` checks it)")
        if not sealed(db):
            raise StoreError(f"{_named(db.data_dir)}: the store has no seals yet: its first "
                             "start makes a key (`handtune serve`)")
        audit = AuditLog(db, Seals(db, key))
        problems = [p["key"] for p in audit.seals.check()["problems"]]
        audit.seals.acknowledge(actor=str(by.get("actor")), reason=reason, expect=problems)
        with db.write() as c:
            audit.event(c, utc_now(), "audit.new_key", reason=reason,
                        new={"key_id": audit.seals.key_id, "acknowledged": problems},
                        **_who(by))
        return {"acknowledged": problems, "key_id": audit.seals.key_id,
                "state": audit.seals.verify()}
    finally:
        db.close()


def _who(by: Mapping[str, Any]) -> dict[str, Any]:
    return {"actor": str(by.get("actor") or "system"), "user": by.get("user"),
            "source": str(by.get("source") or "cli"), "note": by.get("note")}
