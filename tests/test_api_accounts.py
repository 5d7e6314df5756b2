"""Account management over the API, as the page's Accounts view does it (issue 27 item 3):
the accounts table's sign-in numbers, who signed in when, an account's tokens revoked (some or
all) and its browsers signed out, a password reset, each change audited with the admin and the
reason; and browser sessions surviving a server restart within their idle time-out (item 7)."""

from __future__ import annotations

import sqlite3

import httpx
import pytest

from handtune.api import Settings
from handtune.api.server import serve_in_thread
from handtune.store.datadir import STORE_FILE

PASSWORD = "ann's password 1"


def _settings(data_dir, **kwargs) -> Settings:
    base = {"data_dir": data_dir, "port": 0, "job_executor": "thread", "live": False,
            "frontend_dir": None}
    return Settings(**{**base, **kwargs})


def sign_in(url: str, username: str, password: str) -> httpx.Client:
    client = httpx.Client(base_url=url, headers={"Origin": url}, timeout=60)
    r = client.post("/api/auth/login", json={"username": username, "password": password})
    assert r.status_code == 200, r.text
    return client


def _events(admin: httpx.Client, path: str) -> list[dict]:
    return [r for r in admin.get("/api/audit", params={"kind": "event"}).json()
            if r["path"] == path]


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    data = tmp_path_factory.mktemp("accounts") / "data"
    with serve_in_thread(_settings(data)) as running, \
            httpx.Client(base_url=running.url, headers=running.headers, timeout=60) as admin:
        yield {"url": running.url, "admin": admin}


def test_the_accounts_table_says_who_signed_in_when(env):
    url, admin = env["url"], env["admin"]
    r = admin.post("/api/users", json={"username": "ann", "role": "clinician",
                                       "password": PASSWORD, "reason": "new clinician"})
    assert r.status_code == 201
    row = next(u for u in admin.get("/api/users").json() if u["username"] == "ann")
    assert (row["last_sign_in"], row["open_sessions"], row["tokens"]) == (None, 0, 0)
    first, second = sign_in(url, "ann", PASSWORD), sign_in(url, "ann", PASSWORD)
    made = first.post("/api/auth/tokens", json={"name": "notebook"})
    assert made.status_code == 201
    row = next(u for u in admin.get("/api/users").json() if u["username"] == "ann")
    assert (row["open_sessions"], row["tokens"]) == (2, 1)
    signins = admin.get("/api/users/ann/sign-ins").json()
    assert len(signins) == 2 and row["last_sign_in"] == signins[0]["created"]
    assert signins[0]["created"] >= signins[1]["created"]  # newest first
    assert {(s["with"], s["address"], s["ended"]) for s in signins} == {
        ("password", "127.0.0.1", None)}
    assert "hash" not in signins[0]
    assert admin.get("/api/users/nobody/sign-ins").status_code == 404
    assert admin.get("/api/users/ann/sign-ins", params={"limit": 0}).status_code == 422
    # a clinician may not look
    assert first.get("/api/users/ann/sign-ins").status_code == 403

    # sign ann out everywhere: both browsers at once, each ending audited with the reason
    r = admin.post("/api/users/ann/sign-out", json={"reason": "left the ward"})
    assert r.status_code == 200 and r.json() == {"ended": 2}
    for client in (first, second):
        r = client.get("/api/auth/me")
        assert r.status_code == 401 and "signed out by an administrator" in r.json()["detail"]
    ended = [e for e in _events(admin, "auth.logout") if e["old"].get("account") == "ann"]
    assert len(ended) == 2 and {(e["user"], e["reason"]) for e in ended} == {
        ("admin", "left the ward")}
    signins = admin.get("/api/users/ann/sign-ins").json()
    assert {s["end_reason"] for s in signins} == {"signed out by an administrator"}
    assert next(u for u in admin.get("/api/users").json()
                if u["username"] == "ann")["open_sessions"] == 0


def test_an_accounts_tokens_are_revoked_some_or_all_and_audited(env):
    url, admin = env["url"], env["admin"]
    admin.post("/api/users", json={"username": "bob", "role": "viewer", "password": PASSWORD})
    bob = sign_in(url, "bob", PASSWORD)
    made = [bob.post("/api/auth/tokens", json={"name": f"script {i}"}).json() for i in range(3)]
    tokens = admin.get("/api/users/bob/tokens").json()
    assert [t["name"] for t in tokens] == ["script 0", "script 1", "script 2"]
    assert all(t["revoked"] is None for t in tokens) and "token" not in tokens[0]

    def works(token: str) -> int:
        return httpx.get(f"{url}/api/auth/me", headers={"Authorization": f"Bearer {token}"}
                         ).status_code

    assert [works(m["token"]) for m in made] == [200, 200, 200]
    r = admin.post("/api/users/bob/tokens/revoke", json={"ids": [made[1]["id"]],
                                                        "reason": "laptop lost"})
    assert r.status_code == 200 and [t["id"] for t in r.json()] == [made[1]["id"]]
    assert [works(m["token"]) for m in made] == [200, 401, 200]  # refused at once
    # again: 409, nothing revoked; another account's token: 404
    r = admin.post("/api/users/bob/tokens/revoke", json={"ids": [made[0]["id"], made[1]["id"]]})
    assert r.status_code == 409
    assert works(made[0]["token"]) == 200
    other = admin.post("/api/auth/tokens", json={"name": "admin's"}).json()
    r = admin.post("/api/users/bob/tokens/revoke", json={"ids": [other["id"]]})
    assert r.status_code == 404
    # every unrevoked one
    r = admin.post("/api/users/bob/tokens/revoke", json={"reason": "account review"})
    assert sorted(t["id"] for t in r.json()) == sorted([made[0]["id"], made[2]["id"]])
    assert [works(m["token"]) for m in made] == [401, 401, 401]
    assert bob.get("/api/auth/me").status_code == 200  # his browser was signed in by password
    rows = [e for e in _events(admin, "auth.token_revoked") if e["old"]["owner"] == "bob"]
    assert sorted((e["old"]["name"], e["reason"], e["user"]) for e in rows) == [
        ("script 0", "account review", "admin"), ("script 1", "laptop lost", "admin"),
        ("script 2", "account review", "admin")]
    assert all(e["note"] == "account bob" for e in rows)
    assert admin.get("/api/audit/verify").json()["ok"] is True


def test_an_admin_resets_a_password_and_the_accounts_browsers_sign_out(env):
    url, admin = env["url"], env["admin"]
    admin.post("/api/users", json={"username": "cy", "role": "clinician", "password": PASSWORD})
    cy = sign_in(url, "cy", PASSWORD)
    r = admin.patch("/api/users/cy", json={"password": "a new one 2024", "reason": "forgotten"})
    assert r.status_code == 200
    r = cy.get("/api/auth/me")
    assert r.status_code == 401 and "password changed" in r.json()["detail"]
    sign_in(url, "cy", "a new one 2024")
    [row] = [e for e in _events(admin, "users.password") if e["note"] == "account cy"]
    assert (row["user"], row["reason"], row["new"]) == ("admin", "forgotten", "changed")


def test_sessions_survive_a_restart_within_their_idle_time_out(tmp_path):
    data = tmp_path / "data"
    with serve_in_thread(_settings(data, session_idle_s=600.0)) as running:
        admin = httpx.Client(base_url=running.url, headers=running.headers, timeout=60)
        for name in ("dee", "eve"):
            admin.post("/api/users", json={"username": name, "role": "viewer",
                                           "password": PASSWORD})
        cookies = {name: dict(sign_in(running.url, name, PASSWORD).cookies)
                   for name in ("dee", "eve")}
    # eve's last activity an hour ago, dee's now: only dee is still within the time-out
    db = sqlite3.connect(data / STORE_FILE)
    with db:
        db.execute("UPDATE auth_sessions SET last_seen = '2000-01-01T00:00:00.000000Z' "
                   "WHERE username = 'eve'")
    db.close()
    with serve_in_thread(_settings(data, session_idle_s=600.0)) as running:
        dee = httpx.Client(base_url=running.url, cookies=cookies["dee"], timeout=60)
        r = dee.get("/api/auth/me")
        assert r.status_code == 200 and r.json()["username"] == "dee"
        assert r.json()["via"] == "session" and r.json()["idle_left_s"] > 590
        eve = httpx.Client(base_url=running.url, cookies=cookies["eve"], timeout=60)
        r = eve.get("/api/auth/me")
        assert r.status_code == 401 and "10 min without activity" in r.json()["detail"]
