"""The hand's stop while the live process waits for something else (issue 30, item 1).

A real server (uvicorn in this process, the live loop in its own process) drives the hand with
the simulator; then, in turn:

- nothing else (the baseline);
- ``POST /api/live/start`` looking for an LSL stream that does not exist (``timeout_s`` 30);
- ``POST /api/signals/start`` looking for an ``lsl-raw`` stream that does not exist (30 s);
- a virtual-clock recording of the simulator, while it records and while it saves;
- a held-up store: another process holds the database's write lock and 44 PATCHes wait for
  it, more than the server's 40 shared threads (the stop has threads of its own).

Each time it times ``POST /api/live/stop`` (its answer) and, on the loop's WebSocket, the first
tick whose commands ramp toward rest; and ``GET /api/live`` during the wait. Prints
milliseconds (median and max over the repeats).

    .venv/bin/python bench/stop.py [--repeats 3] [--lookup-s 30]
"""

from __future__ import annotations

import argparse
import json
import math
import sqlite3
import statistics
import tempfile
import threading
import time
import uuid
from pathlib import Path

import httpx
from websockets.sync.client import connect

from handtune.api import Settings
from handtune.api.server import serve_in_thread


def wait(get, done, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while not done(value := get()):
        if time.monotonic() > deadline:
            raise RuntimeError(f"{what}: still {value!r}")
        time.sleep(0.01)
    return value


class Ticks:
    """The loop's WebSocket: when the commands first fall toward rest after a moment."""

    def __init__(self, url: str, token: str):
        self.ws = connect(url.replace("http://", "ws://") + f"/api/live/ws?token={token}")
        self.messages: list[tuple[float, list[float]]] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        try:
            while True:
                m = json.loads(self.ws.recv())
                self.messages.append((time.perf_counter(), m["command"]))
        except Exception:  # noqa: BLE001 - closed
            return

    def first_ramp_after(self, t0: float, timeout: float = 3.0) -> float | None:
        """Seconds from ``t0`` to the first tick at rest or closer to it than the one
        before (the ramp), None when none came."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            later = [(t, c) for t, c in self.messages if t >= t0]
            before = [c for t, c in self.messages if t < t0]
            prev = max(map(abs, before[-1])) if before else None
            for t, c in later:
                size = max(map(abs, c))
                if size == 0 or (prev is not None and size < prev):
                    return t - t0
                prev = size
            time.sleep(0.01)
        return None

    def close(self) -> None:
        self.ws.close()


def timed(call) -> tuple[float, httpx.Response]:
    t0 = time.perf_counter()
    r = call()
    return time.perf_counter() - t0, r


def drive(client: httpx.Client, decoder: str) -> None:
    r = client.post("/api/live/start", json={"decoder": decoder, "source": {"kind": "simulator"}})
    r.raise_for_status()
    wait(lambda: client.get("/api/live").json(), lambda s: (s["ticks"] or {}).get("count", 0) > 30,
         30, "ticks")
    # the hand moving: the simulator's programme deflects some DOF within a few seconds
    wait(lambda: client.get("/api/live").json()["last"]["command"],
         lambda c: max(map(abs, c)) > 0.05, 30, "a deflected hand")


def measure_stop(client: httpx.Client, ticks: Ticks, rows: dict, name: str,
                 status=None) -> None:
    """``status``: how to read the loop's state after the stop (default ``GET /api/live``)."""
    status = status or (lambda: client.get("/api/live").json())
    t0 = time.perf_counter()
    seconds, r = timed(lambda: client.post("/api/live/stop", json={}))
    r.raise_for_status()
    ramp = ticks.first_ramp_after(t0)
    rows.setdefault(name, {"stop": [], "ramp": [], "status": []})
    rows[name]["stop"].append(seconds)
    rows[name]["ramp"].append(float("nan") if ramp is None else ramp)
    wait(lambda: status()["state"], lambda s: s == "stopped", 10, "rest")


POOL = 40  # the server's shared threads (anyio's default limiter)


def held_up_store(running, client: httpx.Client, ticks: Ticks, rows: dict, session: str) -> None:
    """Stop while more PATCHes than the server has shared threads wait for a store whose
    write lock another process holds."""
    store_lock = running.app.state.store.db._lock

    def held() -> bool:
        if store_lock.acquire(blocking=False):
            store_lock.release()
            return False
        return True

    blocker = sqlite3.connect(running.app.state.store.data_dir / "handtune.db", timeout=1)
    blocker.execute("BEGIN IMMEDIATE")
    with httpx.Client(base_url=running.url, headers=running.headers, timeout=600,
                      limits=httpx.Limits(max_connections=POOL + 8)) as crowd:
        threads = [threading.Thread(target=lambda i=i: crowd.patch(
            f"/api/sessions/{session}", json={"notes": f"held {i}", "reason": "bench"}),
            daemon=True) for i in range(POOL + 4)]
        for thread in threads:
            thread.start()
        wait(held, bool, 30, "a PATCH holding the store")
        wait(lambda: sum(t.name.startswith("AnyIO worker") for t in threading.enumerate()),
             lambda n: n >= POOL, 60, "the shared threads taken")
        # GET /api/live needs a shared thread too: read the state from the bridge here
        measure_stop(client, ticks, rows, "store held up, 44 requests waiting",
                     status=running.app.state.live.service.status)
        rows["store held up, 44 requests waiting"].setdefault("waiting", []).append(
            sum(t.is_alive() for t in threads))
        blocker.rollback()
        blocker.close()
        for thread in threads:
            thread.join()


def status_times(client: httpx.Client, n: int = 10) -> list[float]:
    return [timed(lambda: client.get("/api/live"))[0] for _ in range(n)]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--lookup-s", type=float, default=30.0)
    args = parser.parse_args()
    data = Path(tempfile.mkdtemp(prefix="handtune-stop-")) / "data"
    settings = Settings(data_dir=data, port=0, job_executor="thread", live=True,
                        viser_port=None, frontend_dir=None)
    rows: dict[str, dict[str, list[float]]] = {}
    with serve_in_thread(settings) as running, httpx.Client(
            base_url=running.url, headers=running.headers, timeout=120) as client, \
            httpx.Client(base_url=running.url, headers=running.headers, timeout=120) as other:
        session = client.post("/api/sessions/simulate", json={
            "preset": "amputee-emg", "seed": 4, "trials": 2, "hold_s": 1.0}).json()["id"]
        job = client.post(f"/api/sessions/{session}/decoders", json={}).json()["id"]
        decoder = wait(lambda: client.get(f"/api/jobs/{job}").json(),
                       lambda s: s["state"] in ("done", "failed"), 120, "training"
                       )["result"]["decoder"]
        ticks = Ticks(running.url, running.token)
        lookups = {
            "live start, LSL lookup": lambda: other.post("/api/live/start", json={
                "decoder": decoder, "source": {
                    "kind": "lsl", "name": f"nowhere-{uuid.uuid4().hex}",
                    "timeout_s": args.lookup_s}}),
            "signals start, lsl-raw lookup": lambda: other.post("/api/signals/start", json={
                "source": {"kind": "lsl-raw", "name": f"nowhere-{uuid.uuid4().hex}",
                           "timeout_s": args.lookup_s}}),
        }
        for _ in range(args.repeats):
            drive(client, decoder)
            measure_stop(client, ticks, rows, "nothing else")
        for name, call in lookups.items():
            for _ in range(args.repeats):
                drive(client, decoder)
                thread = threading.Thread(target=call, daemon=True)
                t_lookup = time.perf_counter()
                thread.start()
                time.sleep(1.0)  # the lookup under way (the case: stop 1 s later)
                measure_stop(client, ticks, rows, name)
                rows[name].setdefault("before_lookup_ended", []).append(thread.is_alive())
                rows[name]["status"] += status_times(client)
                thread.join()
                rows[name].setdefault("lookup", []).append(time.perf_counter() - t_lookup)
        for phase in ("running", "saving"):
            name = f"virtual recording, {phase}"
            for _ in range(args.repeats):
                drive(client, decoder)
                rec = client.post("/api/recordings", json={
                    "source": {"kind": "simulator", "preset": "amputee-neural", "seed": 5},
                    "clock": "virtual", "trials": 20, "hold_s": 5.0}).json()
                def state(ident: str = rec["id"]) -> str:  # "running", "saving" or its end
                    r = client.get(f"/api/recordings/{ident}").json()
                    return "saving" if r.get("phase") == "saving" else r["state"]

                wait(state, lambda s, p=phase: s != "running" or p == "running", 300, phase)
                rows.setdefault(name, {"stop": [], "ramp": [], "status": [], "in_phase": []})
                rows[name]["status"] += status_times(client, 3)
                measure_stop(client, ticks, rows, name)
                rows[name]["in_phase"].append(state() == phase)  # still in it after the stop
                wait(state, lambda s: s not in ("running", "saving"), 300, "the recording's end")
        for _ in range(args.repeats):
            drive(client, decoder)
            held_up_store(running, client, ticks, rows, session)
        ticks.close()

    def ms(values: list[float]) -> str:
        good = [v for v in values if not math.isnan(v)]
        if not good:
            return "—"
        return f"{statistics.median(good) * 1000:7.1f} / {max(good) * 1000:7.1f}"

    print(f"stop while the live process waits (ms, median / max of {args.repeats}; "
          f"lookups of {args.lookup_s:g} s)")
    print(f"{'while':34s} {'POST stop answered':>20s} {'first ramping tick':>20s} "
          f"{'GET /api/live':>18s}")
    for name, r in rows.items():
        note = f"  ({sum(r['in_phase'])} of {len(r['in_phase'])} still {name.split()[-1]} " \
               "after the stop)" if "in_phase" in r else ""
        if "waiting" in r:
            note = f"  (requests still waiting when it answered: {r['waiting']})"
        if "before_lookup_ended" in r:
            note = f"  (answered before the lookup ended: {sum(r['before_lookup_ended'])} of " \
                   f"{len(r['before_lookup_ended'])}; lookup {ms(r['lookup'])})"
        print(f"{name:34s} {ms(r['stop']):>20s} {ms(r['ramp']):>20s} {ms(r['status']):>18s}"
              f"{note}")


if __name__ == "__main__":
    main()
