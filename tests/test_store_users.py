"""handtune.store.users: accounts, tokens and sessions, each change an audit event in the same
hash chain as the parameter changes; older stores gain the new columns and keep verifying."""

from __future__ import annotations

import sqlite3

import pytest

from handtune.errors import Refused
from handtune.params import patched
from handtune.store import Store, secret_hash
from handtune.store.audit import GENESIS, row_hash
from store_support import decoder_fixture, session_fixture  # noqa: F401 - fixtures

BY = {"actor": "root", "user": "root", "source": "api", "note": None}


def test_accounts_tokens_sessions_and_their_events(tmp_path):
    store = Store(tmp_path / "data")
    users = store.users
    assert users.count() == 0
    users.add("root", "admin", "$argon2id$fake", by=None)  # the first start: not audited
    users.add("ana", "clinician", "$argon2id$ana", by=BY, reason="new clinician")
    assert [u["username"] for u in users.all()] == ["ana", "root"]
    assert users.get("ana") == {**users.get("ana"), "role": "clinician", "disabled": False,
                                "password_set": True}
    assert "password" not in users.get("ana") and users.password_hash("ana") == "$argon2id$ana"
    assert users.password_hash("nobody") is None
    with pytest.raises(Refused, match="already exists"):
        users.add("ana", "viewer", None, by=BY)
    with pytest.raises(Refused, match="username"):
        users.add("Ana Maria", "viewer", None, by=BY)
    with pytest.raises(Refused, match="role"):
        users.add("bo", "superuser", None, by=BY)

    token = users.add_token("ana", "script", secret_hash("secret-1"), by=BY)
    assert users.token_by_hash(secret_hash("secret-1"))["id"] == token["id"]
    session = users.open_session(secret_hash("cookie-1"), "ana", by=BY, token_id=token["id"],
                                 address="10.0.0.7")
    other = users.open_session(secret_hash("cookie-2"), "ana", by=BY, address="10.0.0.8")
    _, tokens, sessions, _ = users.snapshot()
    assert [t["hash"] for t in tokens] == [secret_hash("secret-1")]
    assert {s["id"] for s in sessions} == {session["id"], other["id"]}
    revoked = users.revoke_token(token["id"], by=BY)
    assert revoked["revoked"] is not None
    _, tokens, sessions, ended = users.snapshot(ended_since="")
    assert tokens == [] and [s["id"] for s in sessions] == [other["id"]]  # its session ended
    assert ended == {secret_hash("cookie-1"): "token revoked"}
    with pytest.raises(Refused, match="was revoked"):
        users.revoke_token(token["id"], by=BY)

    users.update("ana", disabled=True, by=BY, reason="left")
    assert users.sessions() == []  # disabling ends every session
    with pytest.raises(Refused, match="last enabled admin"):
        users.update("root", role="viewer", by=BY)
    with pytest.raises(Refused, match="last enabled admin"):
        users.update("root", disabled=True, by=BY)
    assert users.update("root", role="admin", by=BY)["role"] == "admin"  # no change, no event

    events = store.audit(kind="event")
    assert [e["path"] for e in events] == [
        "users.add", "auth.token_created", "auth.login", "auth.login", "auth.token_revoked",
        "users.disabled", "auth.logout"]
    assert all(e["decoder"] == "" and e["user"] == "root" for e in events)
    assert events[0]["new"] == {"username": "ana", "role": "clinician"}
    assert events[0]["reason"] == "new clinician"
    assert events[2]["new"] == {"session": session["id"], "with": "token link",
                                "address": "10.0.0.7"}
    assert (events[5]["old"], events[5]["new"], events[5]["note"]) == (False, True, "account ana")
    assert store.verify_audit() == {"ok": True, "rows": 7, "first_bad": None}
    store.close()


def test_events_and_parameter_rows_share_one_chain(tmp_path, decoder):
    store = Store(tmp_path / "data")
    ident = store.add_decoder(decoder, {}, session_id=None)["id"]
    store.users.add("ana", "clinician", None, by=BY)
    store.update_params(ident, lambda cur: patched(cur, "wrist_flex", {"threshold": {"pos": 0.3}},
                                                   0), actor="ana", user="ana", note="tablet",
                        source="page", reason="drift")
    [event, leaf] = store.audit()
    assert (leaf["kind"], leaf["user"], leaf["note"], leaf["reason"]) == (
        "param", "ana", "tablet", "drift")
    assert leaf["prev_hash"] == event["hash"] and event["prev_hash"] == GENESIS
    history = store.history(ident)
    assert [h["version"] for h in history] == [1, 2] and history[1]["changes"] == [
        {"path": "wrist_flex.threshold.pos", "old": 0.2, "new": 0.3}]
    assert store.audit(kind="param") == [leaf] and store.audit(user="ana") == [leaf]
    db = store.data_dir / "handtune.db"
    with sqlite3.connect(db) as raw:  # who made the change is covered by the hash
        raw.execute("DROP TRIGGER audit_append_only_update")
        raw.execute("UPDATE audit SET \"user\" = 'someone else' WHERE id = 2")
    assert store.verify_audit() == {"ok": False, "rows": 2, "first_bad": 2}
    store.close()


def test_an_older_store_gains_the_columns_and_old_rows_hash_as_before(tmp_path, decoder):
    store = Store(tmp_path / "data")
    ident = store.add_decoder(decoder, {}, session_id=None)["id"]
    store.update_params(ident, lambda cur: patched(cur, "wrist_flex", {"threshold": {"pos": 0.3}},
                                                   0), actor="a", source="api")
    store.close()
    db = tmp_path / "data" / "handtune.db"
    with sqlite3.connect(db) as raw:  # a store written before accounts had no such columns
        raw.execute("DROP TRIGGER audit_append_only_update")
        for column in ("user", "note", "kind"):
            raw.execute(f'ALTER TABLE audit DROP COLUMN "{column}"')
    store = Store(tmp_path / "data")
    [row] = store.audit()
    assert (row["kind"], row["user"], row["note"]) == ("param", None, None)
    # A row without account fields hashes exactly as before they existed ...
    legacy = {k: row[k] for k in ("id", "time", "actor", "source", "decoder", "version", "path",
                                  "reason")}
    legacy.update(old="0.2", new="0.3")
    fields = [legacy[k] for k in ("id", "time", "actor", "source", "decoder", "version", "path",
                                  "old", "new", "reason")]
    import hashlib
    import json

    text = json.dumps([GENESIS, fields], sort_keys=True, separators=(",", ":"))
    assert row_hash(GENESIS, legacy) == hashlib.sha256(text.encode()).hexdigest() == row["hash"]
    # ... and one with them covers them.
    assert row_hash(GENESIS, {**legacy, "user": "a"}) != row["hash"]
    assert row_hash(GENESIS, {**legacy, "kind": "event"}) != row["hash"]
    store.close()
