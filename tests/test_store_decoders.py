"""handtune.store.decoders: decoder files, their rows, version 1 of their parameters."""

from __future__ import annotations

import pytest

from handtune.store import Busy, NotFound, Store
from store_support import (
    add_session,
    decoder_fixture,  # noqa: F401 - a fixture
    session_fixture,  # noqa: F401 - a fixture
)


def test_failed_decoder_insert_leaves_no_file(tmp_path, decoder, monkeypatch):
    store = Store(tmp_path / "data")
    job = store.create_job("train", None)

    def broken(*args, **kwargs):
        raise RuntimeError("disk on fire")

    monkeypatch.setattr(store.parameters, "insert_version", broken)
    with pytest.raises(RuntimeError):
        store.add_decoder(decoder, {}, session_id=None, job_id=job["id"])
    assert list(store.decoder_dir.iterdir()) == []
    assert store.list_decoders() == []
    assert store.get_job(job["id"])["state"] == "queued"  # the transaction rolled back
    store.close()


def test_add_decoder_writes_version_one_and_finishes_its_job(tmp_path, session, decoder):
    store = Store(tmp_path / "data")
    srow = add_session(store, session, tmp_path)
    job = store.create_job("train", srow["id"])
    drow = store.add_decoder(decoder, {"origin": "trained"}, session_id=srow["id"],
                             actor="dr who", job_id=job["id"])
    assert drow["session"] == srow["id"] and drow["origin"] == "trained"
    assert drow["params_version"] == 1
    assert store.get_job(job["id"])["state"] == "done"
    assert store.get_job(job["id"])["result"] == {"decoder": drow["id"]}
    (first,) = store.history(drow["id"])
    assert (first["version"], first["actor"], first["reason"]) == (1, "dr who",
                                                                   "trained defaults")
    assert store.decoder_path(drow["id"]).read_text() == decoder.to_json()
    assert store.list_decoders(srow["id"]) == [drow] and store.list_decoders("ses-x") == []
    store.close()


def test_add_decoder_from_a_document_needs_its_params(tmp_path, decoder):
    store = Store(tmp_path / "data")
    with pytest.raises(ValueError, match="give document and params"):
        store.add_decoder(None, {"dof_names": list(decoder.dof_names_)}, session_id=None,
                          document=decoder.to_json())
    params = store.params(store.add_decoder(decoder, {}, session_id=None)["id"])
    row = store.add_decoder(None, {"dof_names": list(decoder.dof_names_)}, session_id=None,
                            document=decoder.to_json(), params=params)
    assert store.params(row["id"]).dofs == params.dofs
    with pytest.raises(ValueError, match="do not match"):
        store.add_decoder(None, {"dof_names": ["a"]}, session_id=None,
                          document=decoder.to_json(), params=params)
    assert len(list(store.decoder_dir.iterdir())) == 2
    store.close()


def test_delete_decoder_refuses_while_busy_then_removes_file_and_model(tmp_path, decoder):
    store = Store(tmp_path / "data")
    ident = store.add_decoder(decoder, {}, session_id=None)["id"]
    model = store.decoder_model(ident)
    assert store.decoder_model(ident) is model  # cached
    job = store.create_job("frontier", ident)
    with pytest.raises(Busy, match=f"decoder {ident!r}: frontier job"):
        store.delete_decoder(ident)
    assert store.get_decoder(ident)["id"] == ident and store.decoder_path(ident).exists()
    store.fail_job(job["id"], "given up")
    path = store.decoder_path(ident)
    store.delete_decoder(ident)
    assert not path.exists()
    for call in (store.get_decoder, store.decoder_model, store.params, store.delete_decoder):
        with pytest.raises(NotFound, match="decoder"):
            call(ident)
    store.close()
