"""handtune.store.audit: the hash-chained, append-only audit log."""

from __future__ import annotations

import json
import os
import sqlite3
import stat
import subprocess
import sys

import pytest

from handtune.errors import Refused
from handtune.params import patched
from handtune.store import KeyLost, Store
from handtune.store.audit import GENESIS, row_hash, verify_chain
from handtune.store.datadir import adopt_new_key
from handtune.store.seal_key import make_key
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


# -- keyed seals (issue 14) -------------------------------------------------------------------


def _store_with_changes(path, decoder, values=(0.3, 0.4, 0.5)):
    store = Store(path)
    ident = store.add_decoder(decoder, {}, session_id=None)["id"]
    _bump(store, ident, values)
    return store, ident


def _problems(store):
    return [p["key"] for p in store.seals.check()["problems"]]


def test_a_rewritten_database_with_a_recomputed_chain_fails(tmp_path, decoder):
    """The attack the plain SHA-256 chain could not see: edit a row, recompute every hash and
    the recorded head. The chain verifies as SHA-256; the keyed seal of the row does not."""
    store, _ = _store_with_changes(tmp_path / "data", decoder)
    db = store.data_dir / "handtune.db"
    store.close()
    with sqlite3.connect(db) as raw:
        raw.row_factory = sqlite3.Row
        raw.execute("DROP TRIGGER audit_append_only_update")
        raw.execute("UPDATE audit SET new = '0.9' WHERE id = 2")
        prev = GENESIS
        for row in raw.execute("SELECT * FROM audit ORDER BY id").fetchall():
            digest = row_hash(prev, row)
            raw.execute("UPDATE audit SET prev_hash = ?, hash = ? WHERE id = ?",
                        (prev, digest, row["id"]))
            prev = digest
        raw.execute("UPDATE meta SET value = ? WHERE key = 'audit_head'",
                    (json.dumps({"id": 3, "hash": prev}),))
    store = Store(tmp_path / "data")
    state = store.seals.state
    assert state["sha256"] == {"ok": True, "rows": 3, "first_bad": None}  # recomputed: passes
    assert state["ok"] is False and state["state"] == "locked"
    # row 2's value and row 3's rewritten hashes differ from what was sealed
    assert [p["key"] for p in state["problems"]] == ["audit:2:edited", "audit:3:edited"]
    assert store.verify_audit() == {"ok": False, "rows": 3, "first_bad": 2}
    store.close()


def test_an_edited_parameter_version_locks_changes_until_acknowledged(tmp_path, decoder):
    store, ident = _store_with_changes(tmp_path / "data", decoder)
    current = store.params(ident)
    store.close()
    with sqlite3.connect(tmp_path / "data" / "handtune.db") as raw:
        dofs = json.loads(raw.execute("SELECT dofs FROM param_versions WHERE decoder_id = ? AND "
                                      "version = 4", (ident,)).fetchone()[0])
        dofs[0]["gain"]["pos"] = 9.0  # what the loop runs, edited behind the store's back
        raw.execute("UPDATE param_versions SET dofs = ? WHERE decoder_id = ? AND version = 4",
                    (json.dumps(dofs), ident))
    store = Store(tmp_path / "data")  # verified at start
    assert store.seals.state["state"] == "locked"
    assert _problems(store) == [f"version:{ident}/4:edited"]
    assert store.verify_audit() == {"ok": False, "rows": 3, "first_bad": None}
    with pytest.raises(Refused) as refused:
        _bump(store, ident, (0.6,))
    assert refused.value.status == 423 and "locked" in str(refused.value)
    assert store.params(ident).version == current.version  # nothing changed
    with pytest.raises(Refused, match="problems changed"):
        store.acknowledge_audit(actor="admin", reason="seen", expect=["audit:1:edited"])
    state = store.acknowledge_audit(actor="admin", reason="the clinic's test edit",
                                    expect=[f"version:{ident}/4:edited"])
    assert state["ok"] and state["problems"] == []  # the version is sealed as it is now
    _bump(store, ident, (0.6,))  # unlocked
    assert store.params(ident).version == 5
    with sqlite3.connect(tmp_path / "data" / "handtune.db") as raw:
        ack = raw.execute("SELECT detail FROM seals WHERE kind = 'acknowledge'").fetchone()[0]
    assert json.loads(ack)["problems"] == [f"version:{ident}/4:edited"]
    assert json.loads(ack)["actor"] == "admin"
    with pytest.raises(Refused, match="nothing to acknowledge") as nothing:
        store.acknowledge_audit(actor="admin", reason="again")
    assert nothing.value.status == 409
    store.close()
    again = Store(tmp_path / "data")  # the acknowledgement holds across restarts
    assert again.seals.state["ok"]
    again.close()


def test_an_edited_decoder_file_or_removed_version_is_found(tmp_path, decoder):
    store, ident = _store_with_changes(tmp_path / "data", decoder)
    path = store.decoder_path(ident)
    text = json.loads(path.read_text())
    text["kalman"]["A"][0][0] += 0.5
    path.write_text(json.dumps(text))
    assert _problems(store) == [f"decoder:{ident}:edited"]
    with sqlite3.connect(tmp_path / "data" / "handtune.db") as raw:
        raw.execute("DELETE FROM param_versions WHERE decoder_id = ? AND version = 4", (ident,))
    assert f"version:{ident}/4:removed" in _problems(store)
    store.close()


def test_deleting_through_the_store_is_not_a_problem(tmp_path, decoder):
    store, ident = _store_with_changes(tmp_path / "data", decoder)
    store.delete_decoder(ident)
    state = store.seals.check()
    assert state["ok"], state["problems"]
    # The rows outlive it, and its deletion is one more (naming the system: no account here).
    assert state["versions"] == 0 and state["audit_rows"] == 4
    assert [(r["path"], r["decoder"], r["actor"]) for r in store.audit(kind="event")] == [
        ("decoder.delete", ident, "system")]
    store.close()


def test_the_key_lives_outside_the_database(tmp_path, decoder):
    store, _ = _store_with_changes(tmp_path / "data", decoder)
    key_file = tmp_path / "data" / "audit.key"
    assert stat.S_IMODE(key_file.stat().st_mode) == 0o600
    key = key_file.read_text().strip()
    assert len(bytes.fromhex(key)) == 32
    store.close()
    for name in ("handtune.db", "handtune.db-wal"):
        path = tmp_path / "data" / name
        if path.exists():
            assert key.encode() not in path.read_bytes()
    # Elsewhere, as a clinic may keep it: a store opened with the wrong one is locked, one
    # pointed at a key file that is not there is refused (a sealed database without its key).
    other = tmp_path / "vault" / "audit.key"
    with pytest.raises(KeyLost, match="vault/audit.key is missing"):
        Store(tmp_path / "data", audit_key_file=other)
    make_key(other)
    store = Store(tmp_path / "data", audit_key_file=other)
    assert store.seals.state["state"] == "locked"
    assert [p["key"].split(":")[0] for p in store.seals.state["problems"]] == ["key"]
    store.close()


def test_a_lost_key_refuses_until_a_new_one_is_adopted(tmp_path, decoder):
    store, ident = _store_with_changes(tmp_path / "data", decoder)
    store.close()
    (tmp_path / "data" / "audit.key").unlink()
    with pytest.raises(KeyLost) as refused:  # naming both files and what to do
        Store(tmp_path / "data")
    assert str(tmp_path / "data" / "handtune.db") in str(refused.value)
    assert str(tmp_path / "data" / "audit.key") in str(refused.value)
    assert "handtune audit new-key" in str(refused.value)
    assert not (tmp_path / "data" / "audit.key").exists()  # never silently replaced
    done = adopt_new_key(tmp_path / "data", by={"actor": "cli:ana", "source": "cli"},
                         reason="key lost with the old disk")
    assert done["acknowledged"] == ["key:missing"] and done["state"]["ok"]
    store = Store(tmp_path / "data")
    assert store.seals.state["ok"] and (tmp_path / "data" / "audit.key").exists()
    assert [(e["path"], e["actor"], e["reason"]) for e in store.audit(kind="event")] == [
        ("audit.new_key", "cli:ana", "key lost with the old disk")]
    _bump(store, ident, (0.7,))
    assert store.seals.check()["ok"]
    store.close()


def test_a_store_from_before_seals_is_migrated_once(tmp_path, decoder):
    store, _ = _store_with_changes(tmp_path / "data", decoder)
    store.close()
    with sqlite3.connect(tmp_path / "data" / "handtune.db") as raw:  # as an old handtune left it
        raw.execute("DROP TABLE seals")
        raw.execute("DELETE FROM meta WHERE key = 'seal_head'")
    (tmp_path / "data" / "audit.key").unlink()
    store = Store(tmp_path / "data")
    state = store.seals.state
    assert state["ok"] and state["seals"] == 1 + 3 + 4 + 1  # migration, rows, versions, decoder
    with sqlite3.connect(tmp_path / "data" / "handtune.db") as raw:
        kind, detail = raw.execute("SELECT kind, detail FROM seals WHERE seq = 1").fetchone()
    assert kind == "migration"
    detail = json.loads(detail)
    assert detail["sha256_chain_ok"] is True and detail["audit_rows"] == 3
    store.close()
    store = Store(tmp_path / "data")  # once: a second start adds nothing
    assert store.seals.state["seals"] == 9 and store.seals.state["ok"]
    store.close()


def test_a_legacy_chain_broken_before_the_migration_stays_reported(tmp_path, decoder):
    store, _ = _store_with_changes(tmp_path / "data", decoder)
    store.close()
    with sqlite3.connect(tmp_path / "data" / "handtune.db") as raw:
        raw.execute("DROP TABLE seals")
        raw.execute("DELETE FROM meta WHERE key = 'seal_head'")
        raw.execute("DROP TRIGGER audit_append_only_update")
        raw.execute("UPDATE audit SET reason = 'edited' WHERE id = 1")
    store = Store(tmp_path / "data")
    assert _problems(store) == ["sha256:1"] and store.verify_audit()["first_bad"] == 1
    store.close()


def test_an_exported_head_catches_a_cut_off_tail(tmp_path, decoder):
    store, ident = _store_with_changes(tmp_path / "data", decoder)
    _bump(store, ident, (0.6,))
    head = store.audit_head()
    assert head["format"] == "handtune-audit-head" and store.seals.contains(head)
    store.close()
    with sqlite3.connect(tmp_path / "data" / "handtune.db") as raw:
        # roll the last change back completely, head records included
        raw.execute("DROP TRIGGER seals_append_only_delete")
        raw.execute("DROP TRIGGER audit_append_only_delete")
        last = raw.execute("SELECT MAX(seq) FROM seals").fetchone()[0]
        raw.execute("DELETE FROM seals WHERE seq >= ?", (last - 1,))
        raw.execute("DELETE FROM audit WHERE id = 4")
        raw.execute("DELETE FROM param_versions WHERE version = 5")
        seq, mac = raw.execute("SELECT seq, mac FROM seals ORDER BY seq DESC LIMIT 1").fetchone()
        raw.execute("UPDATE meta SET value = ? WHERE key = 'seal_head'",
                    (json.dumps({"seq": seq, "mac": mac}),))
        row = raw.execute("SELECT id, hash FROM audit ORDER BY id DESC LIMIT 1").fetchone()
        raw.execute("UPDATE meta SET value = ? WHERE key = 'audit_head'",
                    (json.dumps({"id": row[0], "hash": row[1]}),))
    store = Store(tmp_path / "data")
    assert store.seals.state["ok"]  # consistent in itself ...
    assert not store.seals.contains(head)  # ... but the head kept outside is gone
    store.close()


def test_seals_are_append_only(tmp_path, decoder):
    store, _ = _store_with_changes(tmp_path / "data", decoder)
    with sqlite3.connect(tmp_path / "data" / "handtune.db") as raw:
        with pytest.raises(sqlite3.DatabaseError, match="append-only"):
            raw.execute("UPDATE seals SET digest = 'x' WHERE seq = 2")
        with pytest.raises(sqlite3.DatabaseError, match="append-only"):
            raw.execute("DELETE FROM seals WHERE seq = 2")
        raw.execute("DROP TRIGGER seals_append_only_update")
        raw.execute("UPDATE seals SET detail = '{\"x\": 1}' WHERE seq = 2")
    assert _problems(store) == ["seal:2:mac"]
    state = store.acknowledge_audit(actor="admin", reason="a test")
    assert state["ok"] and state["acknowledged"] == 1  # still there, acknowledged
    with sqlite3.connect(tmp_path / "data" / "handtune.db") as raw:
        raw.execute("UPDATE seals SET detail = '{\"x\": 2}' WHERE seq = 3")
    assert _problems(store) == ["seal:3:mac"]  # a new one is not
    store.close()


def _cli(*args, env=None):
    return subprocess.run([sys.executable, "-m", "handtune.cli", *args], capture_output=True,
                          text=True, env={**os.environ, **(env or {})}, timeout=120,
                          check=False)


def test_cli_audit_verify_and_head(tmp_path, decoder):
    store, ident = _store_with_changes(tmp_path / "data", decoder)
    store.close()
    data = str(tmp_path / "data")
    head = _cli("audit", "head", "--data-dir", data, "-o", str(tmp_path / "head.json"))
    assert head.returncode == 0, head.stderr
    kept = json.loads((tmp_path / "head.json").read_text())
    assert kept["audit_rows"] == 3 and kept["versions"] == 4 and len(kept["mac"]) == 64
    ok = _cli("audit", "verify", "--data-dir", data, "--head", str(tmp_path / "head.json"))
    assert ok.returncode == 0, ok.stdout + ok.stderr
    assert "verified" in ok.stdout and "still in the chain" in ok.stdout
    with sqlite3.connect(tmp_path / "data" / "handtune.db") as raw:
        raw.execute("UPDATE param_versions SET reason = 'x' WHERE version = 2")
    bad = _cli("audit", "verify", "--data-dir", data, "--json")
    assert bad.returncode == 1
    report = json.loads(bad.stdout)
    assert [p["key"] for p in report["problems"]] == [f"version:{ident}/2:edited"]
    missing = _cli("audit", "verify", "--data-dir", str(tmp_path / "nowhere"))
    assert missing.returncode == 2 and "no handtune store" in missing.stderr
