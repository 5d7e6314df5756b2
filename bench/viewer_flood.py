"""The live loop while viewers send large messages through ``/viewer/`` (issue 30, item 5).

A real server with the live process and its viser hand drives the loop with the simulator;
this process opens ``--clients`` viewer connections through the proxy and has each send
``--bursts`` bursts of ``--size`` bytes (a connection the proxy closes is opened again), then
reads the loop's tick counters before and after: dropped and late ticks, the worst tick.

    .venv/bin/python bench/viewer_flood.py [--clients 4 --bursts 10 --size 1048576]
"""

from __future__ import annotations

import argparse
import tempfile
import threading
import time
from pathlib import Path

import httpx
import viser
from websockets.exceptions import ConnectionClosed, WebSocketException
from websockets.sync.client import connect

from handtune.api import Settings
from handtune.api.server import free_port, serve_in_thread


def flood(url: str, origin: str, headers: dict, bursts: int, size: int, out: list) -> None:
    protocol = [f"viser-v{viser.__version__}"]
    sent = closed = 0
    payload = b"\x00" * size
    for _ in range(bursts):
        try:
            with connect(url, origin=origin, additional_headers=headers, subprotocols=protocol,
                         open_timeout=10, max_size=None) as ws:
                ws.recv(timeout=10)
                ws.send(payload)
                sent += 1
                try:
                    ws.recv(timeout=0.5)
                except TimeoutError:
                    pass
        except (ConnectionClosed, WebSocketException, OSError, TimeoutError):
            closed += 1
    out.append((sent, closed))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--clients", type=int, default=4)
    parser.add_argument("--bursts", type=int, default=10)
    parser.add_argument("--size", type=int, default=1024 * 1024)
    args = parser.parse_args()
    data = Path(tempfile.mkdtemp(prefix="handtune-flood-")) / "data"
    settings = Settings(data_dir=data, port=0, job_executor="thread", live=True,
                        viser_port=free_port(), frontend_dir=None)
    with serve_in_thread(settings) as running, httpx.Client(
            base_url=running.url, headers=running.headers, timeout=120) as client:
        sid = client.post("/api/sessions/simulate", json={
            "preset": "amputee-emg", "seed": 4, "trials": 2, "hold_s": 1.0}).json()["id"]
        job = client.post(f"/api/sessions/{sid}/decoders", json={}).json()["id"]
        while (state := client.get(f"/api/jobs/{job}").json())["state"] not in ("done", "failed"):
            time.sleep(0.05)
        client.post("/api/live/start", json={"decoder": state["result"]["decoder"],
                                              "source": {"kind": "simulator"}}).raise_for_status()
        time.sleep(2.0)
        before = client.get("/api/live").json()["ticks"]
        url = running.url.replace("http://", "ws://") + "/viewer"
        results: list = []
        threads = [threading.Thread(target=flood, args=(url, running.url, running.headers,
                                                        args.bursts, args.size, results))
                   for _ in range(args.clients)]
        t0 = time.perf_counter()
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        seconds = time.perf_counter() - t0
        after = client.get("/api/live").json()["ticks"]
        client.post("/api/live/stop", json={"wait": True})
    ticks = after["count"] - before["count"]
    print(f"{args.clients} viewers x {args.bursts} messages of {args.size} bytes in "
          f"{seconds:.1f} s: {sum(s for s, _ in results)} sent, "
          f"{sum(c for _, c in results)} connections closed by the server")
    print(f"loop: {ticks} ticks, dropped {after['dropped'] - before['dropped']}, "
          f"late {after['late'] - before['late']}, worst tick cost "
          f"{after['cost_max_ms']:.1f} ms, lateness p99 {after['lateness_p99_ms']:.1f} ms")


if __name__ == "__main__":
    main()
