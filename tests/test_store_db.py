"""handtune.store.db: the data directory, its connection and the sweep of orphan files."""

from __future__ import annotations

import os
import sqlite3
import time

import pytest

from handtune.store import Database


def test_database_makes_the_layout_and_checks_the_schema(tmp_path):
    data = tmp_path / "new" / "data"
    db = Database(data)
    assert db.path == data / "handtune.db"
    assert [p.name for p in (db.session_dir, db.decoder_dir, db.tmp_dir)] == [
        "session_files", "decoder_files", "tmp"]
    assert all(p.is_dir() for p in (db.session_dir, db.decoder_dir, db.tmp_dir))
    first, second = db.tmp_path(".npz"), db.tmp_path(".npz")
    assert first.parent == db.tmp_dir and first.suffix == ".npz" and first != second
    db.close()
    with sqlite3.connect(data / "handtune.db") as raw:
        raw.execute("UPDATE meta SET value = '99' WHERE key = 'schema'")
    with pytest.raises(RuntimeError, match="store schema 99 is not 1"):
        Database(data)


def test_write_commits_or_rolls_back(tmp_path):
    db = Database(tmp_path)
    with db.write() as c:
        c.execute("INSERT INTO meta (key, value) VALUES ('a', '1')")
    with pytest.raises(KeyError), db.write() as c:
        c.execute("INSERT INTO meta (key, value) VALUES ('b', '2')")
        raise KeyError("b")
    with db.read() as c:
        assert dict(c.execute("SELECT key, value FROM meta WHERE key IN ('a', 'b')")) == {
            "a": "1"}
    db.close()


def test_sweep_removes_old_files_without_a_row(tmp_path):
    db = Database(tmp_path)
    kept = db.session_dir / "ses-kept.npz"
    orphan = db.decoder_dir / "dec-000000000000.json"
    partial = db.tmp_dir / "abc.upload"
    folder = db.tmp_dir / "unpacked"
    folder.mkdir()
    (folder / "inner.bin").write_bytes(b"x")
    for path in (kept, orphan, partial):
        path.write_bytes(b"old")
    old = time.time() - 3600
    for path in (kept, orphan, partial, folder):
        os.utime(path, (old, old))
    fresh = db.tmp_dir / "fresh.upload"  # may belong to a live writer: kept
    fresh.write_bytes(b"x")
    removed = db.sweep_orphans({db.session_dir: {kept.name}, db.decoder_dir: set()})
    assert sorted(removed) == sorted([orphan, partial, folder])
    assert kept.exists() and fresh.exists()
    assert not orphan.exists() and not partial.exists() and not folder.exists()
    db.close()
