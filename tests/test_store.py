"""handtune.store.store: the Store, its repositories over one database, recovery on open."""

from __future__ import annotations

import os
import time

import pytest

from handtune.store import (
    AuditLog,
    DecoderRepository,
    JobRepository,
    ParameterRepository,
    SessionRepository,
    Store,
)
from store_support import (
    add_session,
    decoder_fixture,  # noqa: F401 - a fixture
    session_fixture,  # noqa: F401 - a fixture
)

FLAT = {
    "sessions": {"add_session": "add", "list_sessions": "all", "get_session": "get",
                 "session_path": "path", "load_session": "load", "session_arrays": "arrays",
                 "delete_session": "delete"},
    "decoders": {"add_decoder": "add", "list_decoders": "all", "get_decoder": "get",
                 "decoder_path": "path", "decoder_model": "model", "delete_decoder": "delete"},
    # update_params is the store's own: it checks the decoder's stage inputs, then updates.
    "parameters": {"params": "get", "history": "history"},
    "audit_log": {"audit": "rows", "verify_audit": "verify"},
    "jobs": {"create_job": "create", "update_job": "update", "finish_job": "finish",
             "fail_job": "fail", "get_job": "get", "list_jobs": "all"},
}


def test_repositories_share_one_database_and_are_the_flat_methods(tmp_path):
    store = Store(tmp_path / "data")
    kinds = {"sessions": SessionRepository, "decoders": DecoderRepository,
             "parameters": ParameterRepository, "audit_log": AuditLog, "jobs": JobRepository}
    for name, kind in kinds.items():
        repository = getattr(store, name)
        assert isinstance(repository, kind) and repository.db is store.db
        for flat, method in FLAT[name].items():
            assert getattr(store, flat) == getattr(repository, method), flat
    assert store.jobs.owner == store.owner
    assert (store.data_dir, store.session_dir, store.decoder_dir, store.tmp_dir) == (
        store.db.data_dir, store.db.session_dir, store.db.decoder_dir, store.db.tmp_dir)
    assert store.tmp_path(".x").parent == store.tmp_dir
    store.close()


def test_counts(tmp_path, session, decoder):
    store = Store(tmp_path / "data")
    assert store.counts() == {"sessions": 0, "decoders": 0, "jobs_running": 0}
    srow = add_session(store, session, tmp_path)
    store.add_decoder(decoder, {}, session_id=srow["id"])
    store.add_decoder(decoder, {}, session_id=None)
    store.finish_job(store.create_job("train", None)["id"], None)
    store.create_job("train", None)
    assert store.counts() == {"sessions": 1, "decoders": 2, "jobs_running": 1}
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


def test_reopen_keeps_stored_files_and_rows(tmp_path, session, decoder):
    data = tmp_path / "data"
    store = Store(data)
    srow = add_session(store, session, tmp_path)
    drow = store.add_decoder(decoder, {}, session_id=srow["id"])
    files = [store.session_path(srow["id"]), store.decoder_path(drow["id"])]
    old = time.time() - 3600
    for path in files:
        os.utime(path, (old, old))  # old enough to be swept, were they orphans
    store.close()
    again = Store(data)
    assert again.get_session(srow["id"]) == srow and again.get_decoder(drow["id"]) == drow
    assert all(path.exists() for path in files)
    with pytest.raises(ValueError, match="source"):
        again.update_params(drow["id"], lambda cur: cur, actor="a", source="nowhere")
    again.close()
