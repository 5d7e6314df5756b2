"""handtune.store.audit: the hash-chained, append-only audit log."""

from __future__ import annotations

import sqlite3

import pytest

from handtune.params import patched
from handtune.store import Store
from handtune.store.audit import GENESIS, row_hash, verify_chain
from store_support import decoder_fixture, session_fixture  # noqa: F401 - fixtures


def _bump(store, ident, values):
    for value in values:
        store.update_params(ident, lambda cur, v=value: patched(cur, "wrist_flex",
                                                                 {"threshold": {"pos": v}}, 0),
                            actor="a", source="api")


def test_audit_chain_detects_tampering(tmp_path, decoder):
    store = Store(tmp_path / "data")
    ident = store.add_decoder(decoder, {}, session_id=None)["id"]
    _bump(store, ident, (0.3, 0.4, 0.5))
    assert store.verify_audit()["ok"]
    db = store.data_dir / "handtune.db"
    with sqlite3.connect(db) as raw:
        with pytest.raises(sqlite3.DatabaseError, match="append-only"):
            raw.execute("UPDATE audit SET new = '0.9' WHERE id = 2")
        raw.execute("DROP TRIGGER audit_append_only_update")
        raw.execute("UPDATE audit SET new = '0.9' WHERE id = 2")
    assert store.verify_audit() == {"ok": False, "rows": 2, "first_bad": 2}
    store.close()

    other = tmp_path / "other"
    store = Store(other)
    ident = store.add_decoder(decoder, {}, session_id=None)["id"]
    _bump(store, ident, (0.3, 0.4))
    with sqlite3.connect(other / "handtune.db") as raw:
        raw.execute("DROP TRIGGER audit_append_only_delete")
        raw.execute("DELETE FROM audit WHERE id = 2")  # remove the last row
    assert store.verify_audit()["ok"] is False
    store.close()


def test_rows_filter_by_decoder_time_and_limit(tmp_path, decoder):
    store = Store(tmp_path / "data")
    first, second = (store.add_decoder(decoder, {}, session_id=None)["id"] for _ in range(2))
    _bump(store, first, (0.3, 0.4))
    _bump(store, second, (0.5,))
    assert store.audit_log.rows == store.audit
    rows = store.audit()
    assert [(r["id"], r["decoder"], r["new"]) for r in rows] == [
        (1, first, 0.3), (2, first, 0.4), (3, second, 0.5)]
    assert [r["id"] for r in store.audit(decoder=second)] == [3]
    assert [r["id"] for r in store.audit(since=rows[1]["time"])] == [2, 3]
    assert [r["id"] for r in store.audit(limit=1)] == [1]
    assert store.audit(since="2999-01-01T00:00:00") == []
    with pytest.raises(ValueError):
        store.audit(since="yesterday")
    assert store.verify_audit() == {"ok": True, "rows": 3, "first_bad": None}
    store.close()


def test_verify_chain_of_rows():
    rows, prev = [], GENESIS
    for ident in (1, 2):
        row = {"id": ident, "time": "t", "actor": "a", "source": "api", "decoder": "d",
               "version": ident + 1, "path": "p", "old": "0", "new": "1", "reason": None}
        row["prev_hash"], row["hash"] = prev, row_hash(prev, row)
        prev = row["hash"]
        rows.append(row)
    assert verify_chain(rows) == (True, 2, None)
    assert verify_chain([rows[1], rows[0]]) == (False, 1, 2)  # reordered
    assert verify_chain([{**rows[0], "reason": "edited"}, rows[1]]) == (False, 1, 1)
    assert verify_chain([]) == (True, 0, None)
