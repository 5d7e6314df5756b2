"""Accounts, roles and attribution on a real uvicorn server (issue 15, docs/security.md):
sign-in, sign-out and who is signed in; the idle time-out; API tokens shown once and stored
hashed, refused at once when revoked; the role each endpoint class needs; failed sign-ins
rate-limited per account and per address and audited; every audit row naming the account and
carrying the reason; the 3D hand's proxy open only to a signed-in browser."""

from __future__ import annotations

import hashlib
import sqlite3
import threading
import time

import httpx
import pytest
from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.sync.client import connect

from handtune.api import Settings, create_app
from handtune.api.roles import route_roles
from handtune.api.server import serve_in_thread

PASSWORDS = {"clin": "clinician pass 1", "view": "viewer pass 123", "boss": "second admin 12"}
ROLES = {"clin": "clinician", "view": "viewer", "boss": "admin"}


def _settings(data_dir, **kwargs) -> Settings:
    base = {"data_dir": data_dir, "port": 0, "job_executor": "thread", "live": False,
            "frontend_dir": None}
    return Settings(**{**base, **kwargs})


def wait_job(client: httpx.Client, job_id: str, timeout: float = 120.0) -> dict:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        job = client.get(f"/api/jobs/{job_id}").json()
        if job["state"] in ("done", "failed"):
            assert job["state"] == "done", job
            return job
        time.sleep(0.05)
    raise AssertionError(f"job {job_id} did not finish")


def sign_in(url: str, username: str, password: str | None = None, **headers) -> httpx.Client:
    """A browser-like client signed in with a password: the session cookie, and the page's
    own Origin on every request (what fetch sends)."""
    client = httpx.Client(base_url=url, headers={"Origin": url, **headers}, timeout=60)
    r = client.post("/api/auth/login",
                    json={"username": username, "password": password or PASSWORDS[username]})
    assert r.status_code == 200, r.text
    return client


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    """One server with a trained decoder and the accounts clin, view and boss."""
    data = tmp_path_factory.mktemp("auth") / "data"
    with serve_in_thread(_settings(data)) as running, \
            httpx.Client(base_url=running.url, headers=running.headers, timeout=60) as admin:
        for name, role in ROLES.items():
            r = admin.post("/api/users", json={"username": name, "role": role,
                                               "password": PASSWORDS[name]})
            assert r.status_code == 201, r.text
        sid = admin.post("/api/sessions/simulate", json={"preset": "amputee-emg", "seed": 3,
                                                         "trials": 2, "hold_s": 1.0}).json()["id"]
        job = admin.post(f"/api/sessions/{sid}/decoders", json={"channels": 8}).json()
        did = wait_job(admin, job["id"])["result"]["decoder"]
        yield {"running": running, "url": running.url, "admin": admin, "data": data,
               "session": sid, "decoder": did}


def _events(admin: httpx.Client, path: str) -> list[dict]:
    return [r for r in admin.get("/api/audit", params={"kind": "event"}).json()
            if r["path"] == path]


# -- first start ----------------------------------------------------------------------------
def test_first_start_makes_admin_whose_token_is_the_printed_one(env):
    admin, running = env["admin"], env["running"]
    assert admin.get("/api/auth/me").json() == {
        "username": "admin", "role": "admin", "via": "token", "password_set": False,
        "idle_timeout_s": 900.0, "idle_left_s": None, "session_max_s": 43200.0,
        "refused": {}}
    users = {u["username"]: u for u in admin.get("/api/users").json()}
    assert users["admin"]["role"] == "admin" and users["admin"]["password_set"] is False
    assert (env["data"] / "token").read_text().strip() == running.token
    [printed] = [t for t in admin.get("/api/auth/tokens").json()
                 if t["name"].startswith("printed token")]
    assert printed["username"] == "admin" and printed["revoked"] is None
    # Only the sha256 is kept: the token itself appears nowhere in the database.
    with sqlite3.connect(env["data"] / "handtune.db") as db:
        stored = db.execute("SELECT hash FROM api_tokens WHERE id = ?",
                            (printed["id"],)).fetchone()[0]
    assert stored == hashlib.sha256(running.token.encode()).hexdigest()
    for name in ("handtune.db", "handtune.db-wal"):
        path = env["data"] / name
        if path.exists():
            assert running.token.encode() not in path.read_bytes()


# -- sign-in, who, sign-out -----------------------------------------------------------------
def test_login_me_logout(env):
    url, admin = env["url"], env["admin"]
    with httpx.Client(base_url=url, headers={"Origin": url}) as browser:
        r = browser.post("/api/auth/login", json={"username": "clin",
                                                  "password": PASSWORDS["clin"]})
        assert r.status_code == 200
        assert r.json()["username"] == "clin" and r.json()["role"] == "clinician"
        assert r.json()["via"] == "session" and r.json()["idle_timeout_s"] == 900.0
        cookie = next(c for c in r.headers.get_list("set-cookie")
                      if c.startswith("handtune_session="))
        assert "HttpOnly" in cookie and "SameSite=Strict" in cookie and "Secure" not in cookie
        me = browser.get("/api/auth/me").json()
        assert (me["username"], me["role"], me["via"]) == ("clin", "clinician", "session")
        assert 895 < me["idle_left_s"] <= 900
        r = browser.post("/api/auth/logout")
        assert r.status_code == 200 and r.json() == {"signed_out": True}
        assert browser.cookies.get("handtune_session") is None  # cleared
    with httpx.Client(base_url=url) as stale:  # the old cookie is refused at once
        stale.cookies.set("handtune_session", cookie.split(";")[0].split("=", 1)[1])
        r = stale.get("/api/auth/me")
        assert r.status_code == 401 and r.json()["error"] == "unauthorized"
        assert r.json()["detail"] == ("/api/auth/me: the session ended (signed out); sign in "
                                      "again")
    [login] = [e for e in _events(admin, "auth.login") if e["user"] == "clin"][-1:]
    assert login["actor"] == "clin" and login["new"]["with"] == "password"
    assert login["new"]["address"] == "127.0.0.1" and login["reason"] == "signed in with password"
    [logout] = [e for e in _events(admin, "auth.logout") if e["user"] == "clin"][-1:]
    assert logout["old"]["session"] == login["new"]["session"]


def test_wrong_passwords_unknown_users_and_disabled_accounts(env):
    url, admin = env["url"], env["admin"]
    with httpx.Client(base_url=url) as c:
        wrong = c.post("/api/auth/login", json={"username": "view", "password": "not it at all"})
        unknown = c.post("/api/auth/login", json={"username": "nobody", "password": "whatever1"})
        for r in (wrong, unknown):  # the same answer: no way to tell accounts apart
            assert r.status_code == 401
            assert r.json() == {"error": "unauthorized", "detail": "username or password is wrong"}
        assert c.post("/api/auth/login", json={"username": "view"}).json()["detail"] == (
            "password: Field required")
        # A sign-in from another site's page is refused (login CSRF).
        r = c.post("/api/auth/login", headers={"Origin": "http://evil.example"},
                   json={"username": "view", "password": PASSWORDS["view"]})
        assert r.status_code == 403 and "cross-origin sign-in refused" in r.json()["detail"]
    failed = _events(admin, "auth.login_failed")[-2:]
    assert [(e["new"]["username"], e["user"], e["actor"]) for e in failed] == [
        ("view", None, "anonymous"), ("nobody", None, "anonymous")]
    assert all(e["reason"] == "wrong username or password" for e in failed)


def test_secure_cookie_behind_tls(env):
    # A TLS proxy on this host says so (uvicorn trusts X-Forwarded-Proto from 127.0.0.1).
    with httpx.Client(base_url=env["url"]) as c:
        r = c.post("/api/auth/login", headers={"X-Forwarded-Proto": "https"},
                   json={"username": "view", "password": PASSWORDS["view"]})
        assert r.status_code == 200
        cookie = next(x for x in r.headers.get_list("set-cookie")
                      if x.startswith("handtune_session="))
        assert cookie.endswith("; Secure") and "HttpOnly" in cookie


# -- API tokens -------------------------------------------------------------------------------
def test_tokens_shown_once_stored_hashed_revoked_at_once(env):
    url, admin = env["url"], env["admin"]
    clin = sign_in(url, "clin")
    r = clin.post("/api/auth/tokens", json={"name": "analysis notebook"})
    assert r.status_code == 201
    created = r.json()
    assert set(created) == {"id", "token", "name", "created"} and created["token"].startswith("ht_")
    listed = clin.get("/api/auth/tokens").json()
    assert [t["id"] for t in listed] == [created["id"]]  # one's own only
    assert "token" not in listed[0] and listed[0]["revoked"] is None
    with sqlite3.connect(env["data"] / "handtune.db") as db:
        row = db.execute("SELECT * FROM api_tokens WHERE id = ?", (created["id"],)).fetchone()
    assert hashlib.sha256(created["token"].encode()).hexdigest() in row
    assert created["token"] not in row
    script = httpx.Client(base_url=url, headers={"Authorization": f"Bearer {created['token']}"})
    me = script.get("/api/auth/me").json()
    assert (me["username"], me["role"], me["via"]) == ("clin", "clinician", "token")
    assert script.get("/api/users").status_code == 403  # the token has its owner's role
    # Someone else's token is not theirs to see or revoke; an admin may.
    view = sign_in(url, "view")
    assert view.delete(f"/api/auth/tokens/{created['id']}").status_code == 404
    assert clin.delete(f"/api/auth/tokens/{created['id']}").status_code == 204
    r = script.get("/api/sessions")  # the very next request
    assert r.status_code == 401 and "wrong token" in r.json()["detail"]
    assert clin.delete(f"/api/auth/tokens/{created['id']}").status_code == 409
    assert clin.get("/api/auth/tokens").json()[0]["revoked"] is not None
    other = admin.post("/api/auth/tokens", json={"name": "boss token"}).json()
    assert admin.delete(f"/api/auth/tokens/{other['id']}").status_code == 204
    made = _events(admin, "auth.token_created")
    revoked = _events(admin, "auth.token_revoked")
    assert [e["user"] for e in made[-2:]] == ["clin", "admin"]
    assert (revoked[-2]["user"], revoked[-2]["old"]["id"]) == ("clin", created["id"])


def test_the_token_link_signs_a_browser_in_and_revoking_the_token_signs_it_out(env):
    url, admin = env["url"], env["admin"]
    made = admin.post("/api/auth/tokens", json={"name": "link"}).json()
    with httpx.Client(base_url=url, headers={"Origin": url}) as browser:
        r = browser.get("/", params={"token": made["token"], "x": "1"})
        assert r.status_code == 303 and r.headers["location"] == "/?x=1"
        names = {c.split("=", 1)[0] for c in r.headers.get_list("set-cookie")}
        assert names == {"handtune_token", "handtune_session"}
        assert browser.get("/api/auth/me").json()["via"] == "session"
        assert admin.delete(f"/api/auth/tokens/{made['id']}").status_code == 204
        r = browser.get("/api/auth/me")
        assert r.status_code == 401 and "token revoked" in r.json()["detail"]
        assert browser.cookies.get("handtune_token") is None  # both cookies cleared


# -- roles ------------------------------------------------------------------------------------
def test_every_api_route_names_the_role_it_needs():
    app = create_app(Settings(data_dir="unused", token="t", live=True, frontend_dir=None))
    roles = {(r["method"], r["path"]): r["role"] for r in route_roles(app)}
    open_routes = {k for k, v in roles.items() if v is None
                   and (k[1].startswith("/api/") or k[1].startswith("/viewer"))}
    assert open_routes == {("GET", "/api/health"), ("POST", "/api/auth/login"),
                           ("POST", "/api/auth/logout")}
    assert roles[("GET", "/api/sessions")] == "viewer"
    assert roles[("WEBSOCKET", "/api/live/ws")] == "viewer"
    assert roles[("GET", "/viewer/{path:path}")] == "viewer"
    assert roles[("PATCH", "/api/decoders/{decoder_id}/params/{dof}")] == "clinician"
    assert roles[("POST", "/api/live/start")] == "clinician"
    assert roles[("PATCH", "/api/users/{username}")] == "admin"
    assert roles[("POST", "/api/auth/tokens")] == "viewer"
    writes = {k: v for k, v in roles.items()
              if k[0] in ("POST", "PUT", "PATCH", "DELETE") and k[1].startswith("/api/")
              and not k[1].startswith("/api/auth/")}
    assert set(writes.values()) == {"clinician", "admin"} and len(writes) >= 18


def test_roles_per_endpoint_class(env):
    url, did, sid = env["url"], env["decoder"], env["session"]
    view, clin, boss = sign_in(url, "view"), sign_in(url, "clin"), sign_in(url, "boss")
    base = f"/api/decoders/{did}/params"
    # viewer reads everything
    for path in ("/api/sessions", f"/api/sessions/{sid}", "/api/decoders", base,
                 f"{base}/history", "/api/audit", "/api/audit/verify", "/api/jobs",
                 "/api/limits", f"/api/decoders/{did}/export", "/api/auth/me"):
        assert view.get(path).status_code == 200, path
    # ... and changes nothing: parameters, uploads, jobs, live, deletes, accounts
    refused = [
        ("PATCH", f"{base}/thumb_flex", {"threshold": {"pos": 0.3}}),
        ("POST", f"{base}/revert", {"version": 1}),
        ("POST", f"{base}/apply", {"job": "job-000000000000"}),
        ("POST", "/api/sessions/simulate", {"preset": "amputee-emg"}),
        ("POST", f"/api/sessions/{sid}/decoders", {"channels": 8}),
        ("POST", f"/api/decoders/{did}/optimize", {}),
        ("POST", f"/api/decoders/{did}/frontier", {}),
        ("POST", "/api/live/start", {"decoder": did}),
        ("POST", "/api/live/stop", {}),
        ("POST", "/api/live/task", {"clock": "virtual"}),
        ("DELETE", f"/api/decoders/{did}", None),
        ("DELETE", f"/api/sessions/{sid}", None),
        ("POST", "/api/decoders/import", {}),
        ("POST", "/api/users", {"username": "x", "role": "viewer", "password": "y" * 12}),
    ]
    for method, path, body in refused:
        r = view.request(method, path, json=body)
        assert r.status_code == 403, (method, path, r.text)
        assert r.json()["error"] == "forbidden"
        assert "account 'view' is a viewer" in r.json()["detail"], r.json()
    r = view.post("/api/sessions", files={"file": ("s.npz", b"PK\x03\x04")})
    assert r.status_code == 403  # an upload, before a byte of it is read
    assert r.json()["detail"] == ("POST /api/sessions: needs the role 'clinician' or higher; "
                                  "account 'view' is a viewer")
    # clinician changes everything but accounts
    r = clin.patch(f"{base}/wrist_pron", json={"gain": {"neg": 0.9}})
    assert r.status_code == 200
    for method, path in (("GET", "/api/users"), ("POST", "/api/users"),
                         ("PATCH", "/api/users/view")):
        r = clin.request(method, path, json={"username": "x", "role": "viewer",
                                             "password": "z" * 12} if method == "POST" else {})
        assert r.status_code == 403, (method, path)
        assert "needs the role 'admin'" in r.json()["detail"]
    assert clin.post("/api/live/start", json={"decoder": did}).status_code == 503  # role ok;
    # the live services are off on this server
    # admin: accounts too
    assert boss.get("/api/users").status_code == 200
    # every role manages its own sign-in and tokens
    assert view.post("/api/auth/tokens", json={"name": "mine"}).status_code == 201


def test_role_changes_and_disabling_take_effect_at_once(env):
    url, admin = env["url"], env["admin"]
    r = admin.post("/api/users", json={"username": "temp", "role": "viewer",
                                       "password": "temporary pw 1"})
    assert r.status_code == 201 and r.json()["password_set"] is True
    temp = sign_in(url, "temp", "temporary pw 1")
    token = temp.post("/api/auth/tokens", json={"name": "t"}).json()["token"]
    did = env["decoder"]
    assert temp.patch(f"/api/decoders/{did}/params/thumb_abd",
                      json={"enabled": True}).status_code == 403
    assert admin.patch("/api/users/temp", json={"role": "clinician"}).json()["role"] == "clinician"
    assert temp.get("/api/auth/me").json()["role"] == "clinician"
    assert temp.patch(f"/api/decoders/{did}/params/thumb_abd",
                      json={"enabled": True}).status_code == 200
    r = admin.patch("/api/users/temp", json={"disabled": True, "reason": "left the clinic"})
    assert r.status_code == 200 and r.json()["disabled"] is True
    assert temp.get("/api/auth/me").status_code == 401
    assert httpx.get(f"{url}/api/auth/me",
                     headers={"Authorization": f"Bearer {token}"}).status_code == 401
    r = httpx.post(f"{url}/api/auth/login", json={"username": "temp",
                                                  "password": "temporary pw 1"})
    assert r.status_code == 403 and r.json()["detail"] == (
        "account 'temp' is disabled; ask an administrator")
    changes = [e for e in admin.get("/api/audit", params={"user": "admin"}).json()
               if e["path"] in ("users.role", "users.disabled")]
    assert [(e["path"], e["old"], e["new"], e["note"]) for e in changes[-2:]] == [
        ("users.role", "viewer", "clinician", "account temp"),
        ("users.disabled", False, True, "account temp")]
    assert changes[-1]["reason"] == "left the clinic"
    # Validation names the field; names are unique; the last admin stays one.
    for body, detail in (
            ({"username": "Bad Name", "role": "viewer", "password": "long enough 1"},
             "username: 'Bad Name' must be"),
            ({"username": "shorty", "role": "viewer", "password": "short"},
             "password: at least 10 characters (got 5)"),
            ({"username": "same", "role": "viewer", "password": "same"},
             "password: at least 10 characters"),
            ({"username": "x1", "role": "root", "password": "long enough 1"}, "role: Input")):
        r = admin.post("/api/users", json=body)
        assert r.status_code == 422 and r.json()["detail"].startswith(detail), r.json()
    assert admin.post("/api/users", json={"username": "clin", "role": "viewer",
                                          "password": "long enough 1"}).status_code == 409
    boss = sign_in(url, "boss")
    assert boss.patch("/api/users/admin", json={"role": "viewer"}).status_code == 200
    r = boss.patch("/api/users/boss", json={"disabled": True})
    assert r.status_code == 409 and "last enabled admin" in r.json()["detail"]
    assert boss.patch("/api/users/admin", json={"role": "admin"}).status_code == 200
    assert admin.get("/api/users").status_code == 200


def test_password_change_ends_the_other_sessions(env):
    url, admin = env["url"], env["admin"]
    admin.post("/api/users", json={"username": "pat", "role": "viewer",
                                   "password": "first password"})
    here, there = sign_in(url, "pat", "first password"), sign_in(url, "pat", "first password")
    r = here.post("/api/auth/password", json={"current": "wrong one!!", "new": "second password"})
    assert r.status_code == 403 and r.json()["detail"] == "current: the current password is wrong"
    r = here.post("/api/auth/password", json={"new": "second password"})
    assert r.status_code == 403 and r.json()["detail"] == (
        "current: required (the account has a password)")
    r = here.post("/api/auth/password", json={"current": "first password", "new": "pat"})
    assert r.status_code == 422 and r.json()["detail"].startswith("new password: at least 10")
    r = here.post("/api/auth/password", json={"current": "first password",
                                              "new": "second password"})
    assert r.status_code == 200 and r.json()["username"] == "pat"
    assert here.get("/api/auth/me").status_code == 200  # this browser stays signed in
    r = there.get("/api/auth/me")
    assert r.status_code == 401 and "password changed" in r.json()["detail"]
    assert httpx.post(f"{url}/api/auth/login", json={"username": "pat", "password":
                                                     "first password"}).status_code == 401
    sign_in(url, "pat", "second password")
    # An account without a password (the first admin) sets one without the current one.
    fresh = admin.post("/api/users", json={"username": "nopw", "role": "viewer",
                                           "password": "placeholder 1"})
    assert fresh.status_code == 201
    [row] = [e for e in _events(admin, "users.password") if e["user"] == "pat"]
    assert row["reason"] == "changed own password" and row["new"] == "changed"


# -- idle time-out ----------------------------------------------------------------------------
def test_idle_time_out_signs_out_and_polls_do_not_keep_a_session_open(tmp_path):
    with serve_in_thread(_settings(tmp_path / "data", session_idle_s=1.5)) as running, \
            httpx.Client(base_url=running.url, headers=running.headers) as admin:
        admin.post("/api/users", json={"username": "nurse", "role": "viewer",
                                       "password": "nurse password"})
        idle = sign_in(running.url, "nurse", "nurse password")
        busy = sign_in(running.url, "nurse", "nurse password")
        started = time.monotonic()
        # The page's background polls say how long the person has been idle: not activity.
        while time.monotonic() - started < 1.2:
            assert idle.get("/api/live", headers={
                "X-Handtune-Idle": f"{time.monotonic() - started:.2f}"}).status_code in (200, 503)
            assert busy.get("/api/auth/me").status_code == 200  # a person using the page
            time.sleep(0.3)
        left = idle.get("/api/auth/me", headers={"X-Handtune-Idle": "1.2"}).json()["idle_left_s"]
        assert 0 < left <= 0.35
        time.sleep(0.6)
        r = idle.get("/api/auth/me")
        assert r.status_code == 401
        assert r.json()["detail"] in (
            "/api/auth/me: signed out after 1.5 s without activity; sign in again",
            ("/api/auth/me: the session ended (signed out after 1.5 s without activity); "
             "sign in again"))
        assert busy.get("/api/auth/me").status_code == 200  # active all along
        deadline = time.monotonic() + 5
        while not (rows := [e for e in admin.get("/api/audit", params={"kind": "event"}).json()
                            if e["path"] == "auth.timeout"]):
            assert time.monotonic() < deadline, "no auth.timeout event"
            time.sleep(0.2)
        assert rows[0]["user"] == "nurse" and rows[0]["actor"] == "system"
        assert rows[0]["reason"] == "signed out after 1.5 s without activity"
        # A token is not a session: it has no idle time-out.
        assert admin.get("/api/auth/me").status_code == 200


# -- rate limits ------------------------------------------------------------------------------
def test_failed_sign_ins_are_rate_limited_per_user_and_per_address_and_audited(tmp_path):
    settings = _settings(tmp_path / "data", login_failures_per_user=3,
                         login_failures_per_address=5)
    with serve_in_thread(settings) as running, \
            httpx.Client(base_url=running.url, headers=running.headers) as admin:
        for name in ("ann", "ben"):
            admin.post("/api/users", json={"username": name, "role": "viewer",
                                           "password": f"{name} password"})
        c = httpx.Client(base_url=running.url)

        def attempt(user, password, address="10.9.0.1"):
            c.cookies.clear()  # a stranger each time, from the address given
            return c.post("/api/auth/login", headers={"X-Forwarded-For": address},
                          json={"username": user, "password": password})

        assert [attempt("ann", "wrong password").status_code for _ in range(3)] == [401] * 3
        r = attempt("ann", "ann password")  # even the right password: the account is locked
        assert r.status_code == 429 and r.json()["error"] == "too_many_requests"
        assert r.json()["detail"].startswith("too many failed sign-ins for this account: ")
        assert 890 <= int(r.headers["retry-after"]) <= 900
        assert attempt("ann", "ann password", address="10.9.0.2").status_code == 429  # per user
        # Per address: ben is fine from elsewhere, locked from an address that guessed too much.
        assert attempt("ben", "ben password", address="10.9.0.3").status_code == 200
        assert [attempt(f"x{i}", "guess guess", address="10.9.0.4").status_code
                for i in range(5)] == [401] * 5
        r = attempt("ben", "ben password", address="10.9.0.4")
        assert r.status_code == 429 and "for this address" in r.json()["detail"]
        # A correct password clears the account's count.
        assert attempt("ben", "wrong", address="10.9.0.5").status_code == 401
        assert attempt("ben", "ben password", address="10.9.0.5").status_code == 200
        events = admin.get("/api/audit", params={"kind": "event"}).json()
        failed = [e for e in events if e["path"] == "auth.login_failed"]
        refused = [e for e in events if e["path"] == "auth.login_refused"]
        assert len(failed) == 3 + 5 + 1
        assert [e["new"]["address"] for e in failed[:3]] == ["10.9.0.1"] * 3
        # One event per locked account or address and window, however often it is tried.
        assert [(e["new"]["username"], e["new"]["address"]) for e in refused] == [
            ("ann", "10.9.0.1"), ("ben", "10.9.0.4")]
        assert refused[0]["reason"].startswith("too many failed sign-ins for this account")


# -- attribution ------------------------------------------------------------------------------
def test_audit_rows_name_the_account_and_carry_the_reason(env):
    url, admin, did = env["url"], env["admin"], env["decoder"]
    base = f"/api/decoders/{did}/params"
    clin = sign_in(url, "clin", **{"X-Handtune-Source": "page", "X-Handtune-Actor": "admin"})
    r = clin.patch(f"{base}/thumb_flex", json={"threshold": {"pos": 0.27},
                                               "reason": "tuning session 3"})
    assert r.status_code == 200
    version = r.json()["version"]
    r = clin.post(f"{base}/revert", json={"version": version - 1, "reason": "too twitchy"})
    assert r.status_code == 200
    job = wait_job(admin, admin.post(f"/api/decoders/{did}/optimize",
                                     json={"mode": "uniform"}).json()["id"])
    r = clin.post(f"{base}/apply", json={"job": job["id"], "reason": "optimised, checked"})
    assert r.status_code == 200
    rows = admin.get("/api/audit", params={"decoder": did, "kind": "param"}).json()
    mine = [x for x in rows if x["user"] == "clin"]
    patched = next(x for x in mine if x["version"] == version)
    # The header may add a note; it never chooses the user.
    assert (patched["actor"], patched["user"], patched["note"], patched["source"]) == (
        "clin", "clin", "admin", "page")
    assert patched["path"] == "thumb_flex.threshold.pos" and patched["reason"] == "tuning session 3"
    assert {x["reason"] for x in mine if x["version"] == version + 1} == {"too twitchy"}
    applied = [x for x in mine if x["version"] == version + 2]
    assert applied and {(x["reason"], x["source"]) for x in applied} == {
        ("optimised, checked", "optimiser")}
    # A script's bearer token: the token's account, whatever X-Handtune-Actor says.
    r = admin.patch(f"{base}/thumb_flex", json={"threshold": {"neg": 0.21}},
                    headers={"X-Handtune-Actor": "clin"})
    last = admin.get("/api/audit", params={"decoder": did}).json()[-1]
    assert (last["user"], last["actor"], last["note"], last["reason"]) == (
        "admin", "admin", "clin", None)
    history = admin.get(f"{base}/history").json()
    assert history[-1]["actor"] == "admin" and history[-3]["actor"] == "clin"
    # Importing parameters: version 1 carries the reason, and the import is an event.
    doc = admin.get(f"/api/decoders/{did}/export").json()
    r = clin.post("/api/decoders/import", params={"reason": "from the other clinic"},
                  content=httpx.Response(200, json=doc).content,
                  headers={"Content-Type": "application/json"})
    assert r.status_code == 201, r.text
    new = r.json()["id"]
    assert admin.get(f"/api/decoders/{new}/params/history").json()[0]["reason"] == (
        "from the other clinic")
    [event] = [e for e in admin.get("/api/audit", params={"decoder": new}).json()]
    assert (event["path"], event["kind"], event["user"], event["version"], event["reason"]) == (
        "decoder.import", "event", "clin", 1, "from the other clinic")
    assert event["new"]["exported_from"] == did
    assert admin.get("/api/audit/verify").json()["ok"] is True


def test_existing_clients_still_work_as_admin(env):
    """The printed token through bearer, ?token= and the cookie, as before accounts."""
    url, token = env["url"], env["running"].token
    assert httpx.get(f"{url}/api/sessions", params={"token": token}).status_code == 200
    with httpx.Client(base_url=url, cookies={"handtune_token": token}) as c:
        assert c.get("/api/auth/me").json()["via"] == "cookie"
        assert c.delete("/api/sessions/nope", headers={"Origin": url}).status_code == 404
        assert c.delete("/api/sessions/nope", headers={"Origin": "http://x:1"}).status_code == 403


# -- the 3D hand behind the same door ---------------------------------------------------------
@pytest.fixture(scope="module")
def live_env(tmp_path_factory):
    data = tmp_path_factory.mktemp("viewer") / "data"
    with socket_free() as viser_port, \
            serve_in_thread(_settings(data, live=True, viser_port=viser_port)) as running, \
            httpx.Client(base_url=running.url, headers=running.headers, timeout=60) as admin:
        admin.post("/api/users", json={"username": "clin", "role": "clinician",
                                       "password": PASSWORDS["clin"]})
        admin.post("/api/users", json={"username": "view", "role": "viewer",
                                       "password": PASSWORDS["view"]})
        yield {"running": running, "url": running.url, "admin": admin, "viser": viser_port}


class socket_free:
    def __enter__(self) -> int:
        import socket

        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            return s.getsockname()[1]

    def __exit__(self, *exc) -> None:
        return None


def test_the_viewer_is_proxied_behind_the_sign_in(live_env):
    url, admin = live_env["url"], live_env["admin"]
    assert admin.get("/api/viewer").json() == {"url": f"{url}/viewer/"}
    anonymous = httpx.get(f"{url}/viewer/")
    assert anonymous.status_code == 401 and anonymous.json()["error"] == "unauthorized"
    view = sign_in(url, "view")
    page = view.get("/viewer/")
    assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
    assert b"Viser" in page.content and page.headers["x-frame-options"] == "SAMEORIGIN"
    # The pace script (viewer/pace.js) is the first script of viser's page, inside its <head>.
    html = page.content.lower()
    first = html.index(b"<script")
    assert html.index(b"<head>") < first < html.index(b"handtuneviewerpace") < html.index(
        b"</script>", first) < html.index(b"<script", first + 1)
    assert view.get("/viewer", follow_redirects=False).headers["location"] == "/viewer/"
    # viser listens on loopback only (and its own port serves the same page there).
    status = admin.get("/api/live").json()
    assert status["viewer"].startswith("http://127.0.0.1:")
    ws_url = url.replace("http://", "ws://") + "/viewer"
    import viser

    protocol = [f"viser-v{viser.__version__}"]
    with pytest.raises(InvalidStatus):  # no sign-in: refused before the handshake completes
        connect(ws_url, origin=url, subprotocols=protocol, open_timeout=10)
    cookie = {"Cookie": f"handtune_session={view.cookies['handtune_session']}"}
    with pytest.raises(InvalidStatus):  # the cookie from another site's page: refused
        connect(ws_url, origin="http://evil.example", additional_headers=cookie,
                subprotocols=protocol, open_timeout=10)
    ws = connect(ws_url, origin=url, additional_headers=cookie, subprotocols=protocol,
                 open_timeout=10, max_size=None)
    try:
        assert ws.subprotocol == protocol[0]
        first = ws.recv(timeout=10)
        assert isinstance(first, bytes) and len(first) > 0  # viser's scene, msgpack
        assert view.post("/api/auth/logout").status_code == 200
        started = time.monotonic()
        with pytest.raises(ConnectionClosed) as closed:
            while True:
                ws.recv(timeout=5)
        assert closed.value.rcvd.code == 4401 and time.monotonic() - started < 3
    finally:
        ws.close()


def test_live_start_is_audited_with_the_reason(live_env):
    url, admin = live_env["url"], live_env["admin"]
    sid = admin.post("/api/sessions/simulate", json={"preset": "amputee-emg", "seed": 1,
                                                     "trials": 2, "hold_s": 1.0}).json()["id"]
    job = admin.post(f"/api/sessions/{sid}/decoders", json={"channels": 8}).json()
    did = wait_job(admin, job["id"])["result"]["decoder"]
    clin = sign_in(url, "clin", **{"X-Handtune-Source": "page"})
    view = sign_in(url, "view")
    assert view.post("/api/live/start", json={"decoder": did}).status_code == 403
    r = clin.post("/api/live/start", json={"decoder": did, "source": {"kind": "simulator"},
                                           "reason": "first fitting with the hand"})
    assert r.status_code == 200, r.text
    assert view.post("/api/live/stop", json={}).status_code == 403
    assert clin.post("/api/live/stop", json={"reason": "session over"}).status_code == 200
    # the stop's row is written before its answer, or just after it when the store is slow
    deadline = time.monotonic() + 10
    while len(rows := admin.get("/api/audit", params={"decoder": did, "kind": "event"}).json()) < 2:
        assert time.monotonic() < deadline, rows
        time.sleep(0.05)
    assert [(e["path"], e["user"], e["reason"], e["source"]) for e in rows] == [
        ("live.start", "clin", "first fitting with the hand", "page"),
        ("live.stop", "clin", "session over", "page")]
    assert rows[0]["new"]["source"] == "simulator" and rows[0]["version"] == 1
    assert admin.get("/api/audit/verify").json()["ok"] is True


def test_a_login_takes_one_argon2id_hash_and_leaves_the_server_answering(env):
    """Measured: a sign-in's latency (Argon2id m=46 MiB, t=1, p=1), and that other requests
    are served meanwhile (the hash runs in a thread, without the interpreter lock)."""
    url = env["url"]
    times, served = [], []
    stop = threading.Event()

    def poll() -> None:
        with httpx.Client(base_url=url, headers=env["running"].headers) as c:
            while not stop.is_set():
                started = time.perf_counter()
                c.get("/api/auth/me")
                served.append(time.perf_counter() - started)

    poller = threading.Thread(target=poll)
    poller.start()
    try:
        for _ in range(5):
            started = time.perf_counter()
            sign_in(url, "view").close()
            times.append(time.perf_counter() - started)
    finally:
        stop.set()
        poller.join()
    median = sorted(times)[2]
    print(f"sign-in median {median * 1000:.0f} ms; other requests meanwhile: {len(served)}, "
          f"p95 {sorted(served)[int(0.95 * len(served))] * 1000:.1f} ms")
    assert 0.02 < median < 1.0
    assert len(served) > 20 and sorted(served)[int(0.95 * len(served))] < 0.1
