"""handtune.store: sessions and decoders on disk, parameter versions, audit chain, jobs."""

from __future__ import annotations

import itertools
import os
import sqlite3
import threading
import time

import numpy as np
import pytest

from handtune.decoder import Decoder
from handtune.session import load_session
from handtune.simulate import simulate_session
from handtune.store import (
    NotFound,
    ParamsError,
    StaleVersion,
    Store,
    patched,
    session_summary,
)
from handtune.store.arrays import is_stored, map_member


@pytest.fixture(scope="module")
def session():
    return simulate_session("amputee-emg", seed=1, trials=2, hold_s=1.0)


@pytest.fixture(scope="module")
def decoder(session):
    return Decoder(channels=16).fit(session, np.arange(0, session.n_trials, 2))


def _add_session(store, session, tmp_path, compressed=False):
    path = tmp_path / f"in-{time.perf_counter_ns()}.npz"
    if compressed:
        np.savez_compressed(path, features=session.features, kinematics=session.kinematics,
                            rate_hz=session.rate_hz, trial_bounds=session.trial_bounds,
                            channel_kinds=np.asarray(session.channel_kinds),
                            dof_names=np.asarray(session.dof_names))
    else:
        session.save(path)
    tmp = store.tmp_path(".npz")
    os.replace(path, tmp)
    return store.add_session(tmp, session_summary(session), original_name="in.npz",
                             source="upload", session=load_session(tmp))


def test_session_row_and_mapped_arrays(tmp_path, session):
    store = Store(tmp_path / "data")
    row = _add_session(store, session, tmp_path)
    assert row["channels"] == {"neural": 192, "emg": 528}
    assert row["n_trials"] == session.n_trials == 26
    assert row["duration_s"] == pytest.approx(session.duration_s)
    assert row["participant"] == "sim-amputee-emg-1" and row["file"] == "in.npz"
    assert store.list_sessions() == [row]
    arrays = store.session_arrays(row["id"])
    assert isinstance(arrays["features"], np.memmap)
    np.testing.assert_array_equal(arrays["features"][100:105], session.features[100:105])
    np.testing.assert_array_equal(arrays["kinematics"], session.kinematics)
    np.testing.assert_array_equal(arrays["trial_bounds"], session.trial_bounds)
    assert arrays["rate_hz"] == 30.0 and arrays["dof_names"] == list(session.dof_names)
    store.close()


def test_compressed_upload_is_stored_uncompressed(tmp_path, session):
    store = Store(tmp_path / "data")
    row = _add_session(store, session, tmp_path, compressed=True)
    path = store.session_path(row["id"])
    assert is_stored(path)
    np.testing.assert_array_equal(map_member(path, "features")[7], session.features[7])
    assert sorted(p.name for p in store.tmp_dir.iterdir()) == []
    store.close()


def test_params_versions_audit_and_history(tmp_path, session, decoder):
    store = Store(tmp_path / "data")
    srow = _add_session(store, session, tmp_path)
    drow = store.add_decoder(decoder, {"origin": "trained"}, session_id=srow["id"])
    first = store.params(drow["id"])
    assert first.version == 1
    assert [d.threshold.pos for d in first.dofs] == [0.2] * 6
    _, gains, _, _ = first.arrays()
    np.testing.assert_array_equal(gains, np.where(decoder.cued_, 1.0, 0.0))

    new, changes = store.update_params(
        drow["id"], lambda cur: patched(cur, "index_flex", {"threshold": {"neg": 0.35},
                                                            "enabled": False}, 0),
        actor="dr who", source="page", reason="too jumpy")
    assert new.version == 2
    assert changes == [("index_flex.threshold.neg", 0.2, 0.35),
                       ("index_flex.enabled", True, False)]
    _, gains2, enabled2, _ = new.arrays()
    assert not enabled2[2] and np.all(gains2[2] == 0.0)
    same, none = store.update_params(drow["id"], lambda cur: cur, actor="x", source="api")
    assert same.version == 2 and none == []  # nothing changed: no version, no audit row
    with pytest.raises(StaleVersion):
        store.update_params(drow["id"], lambda cur: cur, expected_version=1, actor="x",
                            source="api")
    with pytest.raises(ParamsError, match="gain.pos: must be <= 10.0"):
        store.update_params(drow["id"], lambda cur: patched(cur, "thumb_flex",
                                                            {"gain": {"pos": 11}}, 0),
                            actor="x", source="api")
    rows = store.audit(decoder=drow["id"])
    assert [(r["path"], r["old"], r["new"], r["actor"], r["source"], r["version"])
            for r in rows] == [("index_flex.threshold.neg", 0.2, 0.35, "dr who", "page", 2),
                               ("index_flex.enabled", True, False, "dr who", "page", 2)]
    history = store.history(drow["id"])
    assert [h["version"] for h in history] == [1, 2]
    assert history[1]["reason"] == "too jumpy" and len(history[1]["changes"]) == 2
    assert store.verify_audit() == {"ok": True, "rows": 2, "first_bad": None}
    store.close()


def test_concurrent_updates_have_no_gaps_or_lost_updates(tmp_path, session, decoder):
    store = Store(tmp_path / "data")
    drow = store.add_decoder(decoder, {}, session_id=_add_session(store, session, tmp_path)["id"])
    ident = drow["id"]
    values = [round(0.001 * (i + 1), 3) for i in range(60)]

    def bump(value: float) -> None:
        # each thread moves its own value into thumb_flex.threshold.pos
        store.update_params(ident, lambda cur: patched(cur, "thumb_flex",
                                                       {"threshold": {"pos": value}}, 0),
                            actor="t", source="api")

    threads = [threading.Thread(target=bump, args=(v,)) for v in values]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    versions = [h["version"] for h in store.history(ident)]
    assert versions == list(range(1, 62))
    rows = store.audit(decoder=ident)
    assert len(rows) == 60
    # The chain of old -> new values is unbroken: every change saw the previous one.
    assert rows[0]["old"] == 0.2
    assert all(a["new"] == b["old"] for a, b in itertools.pairwise(rows))
    assert sorted(r["new"] for r in rows) == values
    store.close()


def test_audit_chain_detects_tampering(tmp_path, session, decoder):
    store = Store(tmp_path / "data")
    ident = store.add_decoder(decoder, {}, session_id=None)["id"]
    for value in (0.3, 0.4, 0.5):
        store.update_params(ident, lambda cur, v=value: patched(cur, "wrist_flex",
                                                                 {"threshold": {"pos": v}}, 0),
                            actor="a", source="api")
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
    for value in (0.3, 0.4):
        store.update_params(ident, lambda cur, v=value: patched(cur, "wrist_flex",
                                                                 {"threshold": {"pos": v}}, 0),
                            actor="a", source="api")
    with sqlite3.connect(other / "handtune.db") as raw:
        raw.execute("DROP TRIGGER audit_append_only_delete")
        raw.execute("DELETE FROM audit WHERE id = 2")  # remove the last row
    assert store.verify_audit()["ok"] is False
    store.close()


def test_restart_fails_interrupted_jobs_and_sweeps_orphans(tmp_path, decoder):
    data = tmp_path / "data"
    store = Store(data)
    queued = store.create_job("train", None)
    running = store.create_job("optimize", None)
    store.update_job(running["id"], state="running", progress=0.4, message="searching")
    done = store.create_job("train", None)
    store.finish_job(done["id"], {"decoder": "dec-x"})
    orphan = store.decoder_dir / "dec-000000000000.json"
    orphan.write_text(decoder.to_json())
    partial = store.tmp_dir / "abc.upload"
    partial.write_bytes(b"half an upload")
    old = time.time() - 3600
    for path in (orphan, partial):
        os.utime(path, (old, old))
    fresh = store.tmp_dir / "fresh.upload"  # may belong to a live writer: kept
    fresh.write_bytes(b"x")
    store.db.close()  # a crash: no close(), the jobs stay queued / running

    again = Store(data)
    assert again.interrupted == 2
    for job in (queued, running):
        row = again.get_job(job["id"])
        assert row["state"] == "failed" and row["message"] == "interrupted by a restart"
    assert again.get_job(done["id"])["state"] == "done"
    assert not orphan.exists() and not partial.exists() and fresh.exists()
    again.close()


def test_failed_decoder_insert_leaves_no_file(tmp_path, decoder, monkeypatch):
    store = Store(tmp_path / "data")
    job = store.create_job("train", None)

    def broken(*args, **kwargs):
        raise RuntimeError("disk on fire")

    monkeypatch.setattr(store, "_insert_version", broken)
    with pytest.raises(RuntimeError):
        store.add_decoder(decoder, {}, session_id=None, job_id=job["id"])
    assert list(store.decoder_dir.iterdir()) == []
    assert store.list_decoders() == []
    assert store.get_job(job["id"])["state"] == "queued"  # the transaction rolled back
    store.close()


def test_not_found_and_delete_cascade(tmp_path, session, decoder):
    store = Store(tmp_path / "data")
    with pytest.raises(NotFound):
        store.get_session("ses-nope")
    with pytest.raises(NotFound):
        store.params("dec-nope")
    srow = _add_session(store, session, tmp_path)
    drow = store.add_decoder(decoder, {}, session_id=srow["id"])
    store.update_params(drow["id"], lambda c: patched(c, "thumb_abd", {"mode": "velocity"}, 0),
                        actor="a", source="api")
    assert store.delete_session(srow["id"]) == [drow["id"]]
    assert store.list_decoders() == [] and store.list_sessions() == []
    assert list(store.session_dir.iterdir()) == [] and list(store.decoder_dir.iterdir()) == []
    assert len(store.audit()) == 1  # the audit log outlives what it describes
    store.close()
