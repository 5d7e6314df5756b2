"""handtune.store.parameters: parameter versions, their audit rows, history and listeners."""

from __future__ import annotations

import itertools
import logging
import threading

import numpy as np
import pytest

from handtune.params import ParamsError, patched
from handtune.store import NotFound, StaleVersion, Store
from store_support import (
    add_session,
    decoder_fixture,  # noqa: F401 - a fixture
    session_fixture,  # noqa: F401 - a fixture
)


def test_params_versions_audit_and_history(tmp_path, session, decoder):
    store = Store(tmp_path / "data")
    srow = add_session(store, session, tmp_path)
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
    # The two leaves and the session's add event.
    assert store.verify_audit() == {"ok": True, "rows": 3, "first_bad": None}
    store.close()


def test_concurrent_updates_have_no_gaps_or_lost_updates(tmp_path, session, decoder):
    store = Store(tmp_path / "data")
    drow = store.add_decoder(decoder, {}, session_id=add_session(store, session, tmp_path)["id"])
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


def test_listeners_hear_committed_changes_only_and_cannot_undo_them(tmp_path, decoder, caplog):
    store = Store(tmp_path / "data")
    assert store.param_listeners is store.parameters.listeners
    ident = store.add_decoder(decoder, {}, session_id=None)["id"]
    heard = []

    def broken(decoder_id, params):
        raise RuntimeError("listener on fire")

    store.param_listeners.extend([broken, lambda d, p: heard.append((d, p.version))])
    change = lambda cur: patched(cur, "wrist_pron", {"enabled": False}, 0)
    with caplog.at_level(logging.ERROR, logger="handtune.store.parameters"):
        new, _ = store.update_params(ident, change, actor="a", source="api")
    assert "listener on fire" in caplog.text
    assert heard == [(ident, 2)] and store.params(ident) == new
    store.update_params(ident, change, actor="a", source="api")  # no change: no call
    with pytest.raises(StaleVersion):
        store.update_params(ident, lambda cur: cur, expected_version=1, actor="a",
                            source="api")
    with pytest.raises(ValueError, match="source"):
        store.update_params(ident, change, actor="a", source="telepathy")
    assert heard == [(ident, 2)]
    store.close()


def test_versions_and_history_of_unknown_decoders(tmp_path, decoder):
    store = Store(tmp_path / "data")
    ident = store.add_decoder(decoder, {}, session_id=None)["id"]
    assert store.params(ident, 1) == store.params(ident)
    with pytest.raises(NotFound, match="params version"):
        store.params(ident, 2)
    for call in (store.params, store.history):
        with pytest.raises(NotFound, match="decoder 'dec-nope'"):
            call("dec-nope")
    with pytest.raises(NotFound, match="decoder"):
        store.update_params("dec-nope", lambda cur: cur, actor="a", source="api")
    store.close()
