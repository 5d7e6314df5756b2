"""Sign-in attempts counted before the password work, atomically, per account and per address
(handtune.api.ratelimit; issue 30, item 4): many sign-ins at once reach Argon2 at most the
configured number of times, and the right password after them is refused."""

from __future__ import annotations

import threading
from collections import Counter

import httpx
import pytest

from handtune.api import Settings
from handtune.api.ratelimit import Attempt, Blocked, LoginLimiter
from handtune.api.routes import auth as auth_routes
from handtune.api.server import serve_in_thread

PARALLEL = 40  # as good as 200 here: every one of them arrives before the first hash is done


class Clock:
    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


# -- the limiter ---------------------------------------------------------------------------------
def test_an_attempt_counts_from_its_beginning_until_it_is_known_right():
    clock = Clock()
    limiter = LoginLimiter(per_user=3, per_address=5, window_s=60, clock=clock)
    begun = [limiter.begin("ann", "10.0.0.1") for _ in range(3)]
    assert all(isinstance(a, Attempt) for a in begun)
    refused = limiter.begin("ann", "10.0.0.1")  # three still being checked: the fourth waits
    assert refused == Blocked("user", 60, True)
    assert limiter.begin("ann", "10.0.0.2") == Blocked("user", 60, False)  # audited once
    begun[0].release()  # e.g. a disabled account: taken back, nothing else changes
    fourth = limiter.begin("ann", "10.0.0.1")
    assert isinstance(fourth, Attempt)
    begun[1].failed()
    begun[2].failed()
    fourth.succeeded()  # a right password clears the account's count ...
    assert isinstance(limiter.begin("ann", "10.0.0.9"), Attempt)
    # ... but not the address's: 2 failures and the one just begun; the success was taken back
    assert limiter.blocked("ben", "10.0.0.1") is None
    limiter.begin("ben", "10.0.0.1")
    limiter.begin("cem", "10.0.0.1")
    limiter.begin("dan", "10.0.0.1")
    assert limiter.begin("eve", "10.0.0.1") == Blocked("address", 60, True)
    clock.now += 61  # the window slides past them all
    assert isinstance(limiter.begin("ann", "10.0.0.1"), Attempt)


def test_parallel_beginnings_get_exactly_the_limit():
    limiter = LoginLimiter(per_user=5, per_address=1000, window_s=60)
    barrier = threading.Barrier(200)
    results: list[object] = []

    def begin(i: int) -> None:
        barrier.wait()
        results.append(limiter.begin("ann", f"10.0.{i // 250}.{i % 250}"))

    threads = [threading.Thread(target=begin, args=(i,)) for i in range(200)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert Counter(type(r).__name__ for r in results) == {"Attempt": 5, "Blocked": 195}


# -- on a real server --------------------------------------------------------------------------
@pytest.fixture
def counted(tmp_path, monkeypatch):
    """A server whose sign-in counts its Argon2id verifications (``calls``)."""
    calls: list[str] = []
    lock = threading.Lock()
    real = auth_routes.verify_password

    def verify(stored, password):
        with lock:
            calls.append(password)
        return real(stored, password)

    monkeypatch.setattr(auth_routes, "verify_password", verify)
    settings = Settings(data_dir=tmp_path / "data", port=0, job_executor="thread", live=False,
                        viser_port=None, frontend_dir=None, login_failures_per_user=3,
                        login_failures_per_address=6)
    with serve_in_thread(settings) as running, \
            httpx.Client(base_url=running.url, headers=running.headers, timeout=60) as admin:
        r = admin.post("/api/users", json={"username": "ann", "role": "viewer",
                                           "password": "ann's password"})
        assert r.status_code == 201, r.text
        yield running, calls


def _at_once(url: str, bodies: list[dict], address: str) -> list[int]:
    """The sign-ins ``bodies`` sent together (threads behind a barrier) from ``address``."""
    barrier = threading.Barrier(len(bodies))
    statuses = [0] * len(bodies)

    def attempt(i: int) -> None:
        with httpx.Client(base_url=url, timeout=120) as c:
            c.get("/api/health")  # connected before the barrier
            barrier.wait()
            statuses[i] = c.post("/api/auth/login", json=bodies[i],
                                 headers={"X-Forwarded-For": address}).status_code

    threads = [threading.Thread(target=attempt, args=(i,)) for i in range(len(bodies))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    return statuses


def test_parallel_wrong_passwords_reach_argon2_at_most_the_limit(counted):
    running, calls = counted
    wrong = [{"username": "ann", "password": f"wrong guess {i}"} for i in range(PARALLEL)]
    statuses = _at_once(running.url, wrong, "10.30.0.1")
    assert len(calls) <= 3  # per_user: the rest were refused before the hash
    assert Counter(statuses) == {401: len(calls), 429: PARALLEL - len(calls)}
    with httpx.Client(base_url=running.url) as c:  # the right one, from another address
        r = c.post("/api/auth/login", json={"username": "ann", "password": "ann's password"},
                   headers={"X-Forwarded-For": "10.30.0.2"})
    assert r.status_code == 429 and "for this account" in r.json()["detail"]
    assert len(calls) <= 3


def test_parallel_guesses_from_one_address_reach_argon2_at_most_its_limit(counted):
    running, calls = counted
    guesses = [{"username": f"nobody{i}", "password": "wrong guess"} for i in range(PARALLEL)]
    statuses = _at_once(running.url, guesses, "10.30.0.3")
    assert len(calls) <= 6  # per_address
    assert Counter(statuses) == {401: len(calls), 429: PARALLEL - len(calls)}
    with httpx.Client(base_url=running.url) as c:  # ann's right password from that address
        r = c.post("/api/auth/login", json={"username": "ann", "password": "ann's password"},
                   headers={"X-Forwarded-For": "10.30.0.3"})
        assert r.status_code == 429 and "for this address" in r.json()["detail"]
        r = c.post("/api/auth/login", json={"username": "ann", "password": "ann's password"},
                   headers={"X-Forwarded-For": "10.30.0.4"})
        assert r.status_code == 200  # ann herself was never guessed at


def test_unique_names_and_addresses_stay_bounded(monkeypatch):
    """Each failure adds a name and an address; past MAX_KEYS the least recently failed are
    forgotten, as many as it takes (before, one was evicted per two added)."""
    from handtune.api import ratelimit

    monkeypatch.setattr(ratelimit, "MAX_KEYS", 50)
    limiter = ratelimit.LoginLimiter(per_user=5, per_address=1000, window_s=60.0)
    for i in range(200):
        attempt = limiter.begin(f"user{i}", f"10.0.{i // 250}.{i % 250}")
        assert isinstance(attempt, ratelimit.Attempt)
        attempt.failed()
    assert len(limiter._failures) <= 50
    assert ("user", "user199") in limiter._failures and ("user", "user0") not in limiter._failures
