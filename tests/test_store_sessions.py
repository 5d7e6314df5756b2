"""handtune.store.sessions: session files, their rows, mapped arrays and deletion."""

from __future__ import annotations

import numpy as np
import pytest

from handtune.params import patched
from handtune.store import Busy, NotFound, Store
from handtune.store.arrays import is_stored, map_member
from store_support import (
    add_session,
    decoder_fixture,  # noqa: F401 - a fixture
    session_fixture,  # noqa: F401 - a fixture
)


def test_session_row_and_mapped_arrays(tmp_path, session):
    store = Store(tmp_path / "data")
    row = add_session(store, session, tmp_path)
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
    row = add_session(store, session, tmp_path, compressed=True)
    path = store.session_path(row["id"])
    assert is_stored(path)
    np.testing.assert_array_equal(map_member(path, "features")[7], session.features[7])
    assert sorted(p.name for p in store.tmp_dir.iterdir()) == []
    store.close()


def test_not_found_and_delete_cascade(tmp_path, session, decoder):
    store = Store(tmp_path / "data")
    with pytest.raises(NotFound):
        store.get_session("ses-nope")
    with pytest.raises(NotFound):
        store.params("dec-nope")
    srow = add_session(store, session, tmp_path)
    drow = store.add_decoder(decoder, {}, session_id=srow["id"])
    store.update_params(drow["id"], lambda c: patched(c, "thumb_abd", {"mode": "velocity"}, 0),
                        actor="a", source="api")
    assert store.delete_session(srow["id"]) == [drow["id"]]
    assert store.list_decoders() == [] and store.list_sessions() == []
    assert list(store.session_dir.iterdir()) == [] and list(store.decoder_dir.iterdir()) == []
    # The audit log outlives what it describes; the store names the system when no account
    # is given (the API passes the signed-in one).
    assert [(r["path"], r["decoder"], r["actor"]) for r in store.audit()] == [
        ("session.add", "", "system"), ("thumb_abd.mode", drow["id"], "a"),
        ("decoder.delete", drow["id"], "system"), ("session.delete", "", "system")]
    assert store.audit()[-1]["old"]["decoders"] == [drow["id"]]
    store.close()


def test_delete_refuses_while_a_job_works_on_the_session_or_its_decoder(
    tmp_path, session, decoder
):
    store = Store(tmp_path / "data")
    srow = add_session(store, session, tmp_path)
    drow = store.add_decoder(decoder, {}, session_id=srow["id"])
    for subject in (srow["id"], drow["id"]):
        job = store.create_job("optimize", subject)
        with pytest.raises(Busy, match=f"session {srow['id']!r}: optimize job {job['id']}"):
            store.delete_session(srow["id"])
        # nothing went: the check and the delete are one transaction
        assert [s["id"] for s in store.list_sessions()] == [srow["id"]]
        assert [d["id"] for d in store.list_decoders()] == [drow["id"]]
        assert store.session_path(srow["id"]).exists()
        assert store.decoder_path(drow["id"]).exists()
        store.finish_job(job["id"], None)
    assert store.delete_session(srow["id"]) == [drow["id"]]
    with pytest.raises(NotFound):
        store.delete_session(srow["id"])
    store.close()


def test_loaded_sessions_are_cached_and_forgotten_on_delete(tmp_path, session, decoder):
    store = Store(tmp_path / "data", session_cache=1)
    first, second = (add_session(store, session, tmp_path)["id"] for _ in range(2))
    loaded = store.load_session(first)
    assert loaded.n_samples == session.n_samples
    assert store.load_session(first) is loaded
    store.load_session(second)  # pushes the first out of a cache of one
    assert store.load_session(first) is not loaded
    model = store.decoder_model(store.add_decoder(decoder, {}, session_id=first)["id"])
    assert model.dof_names_ == decoder.dof_names_
    store.delete_session(first)
    with pytest.raises(NotFound):
        store.load_session(first)
    assert store.decoders.files() == set() and store.sessions.files() == {
        store.session_path(second).name
    }
    store.close()
