"""Live loop benchmark: tick cost, period jitter with 3 WebSocket clients, and the latency
from a parameter PATCH to its effect in the stream.

    .venv/bin/python bench/live.py [--seconds 20] [--patches 20]

Runs the real server in-process (uvicorn in a thread, viser on a free port) on a simulated
amputee-emg session (720 channels, 48 selected), replays it with 3 WebSocket clients
connected and PATCHes a threshold while it runs; then the same with the closed-loop simulator.
Targets (issue 6): tick <= 2 ms mean, <= 5 ms p99; jitter p99 <= 5 ms; a parameter change
visible <= 1 tick after the PATCH returns; then (issue 13) 0 dropped and <= 1 late tick in 1,000
while the server is hammered (bench/hammer.py). Prints figures; asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import tempfile
import threading
import time
from pathlib import Path

import httpx
import numpy as np
from websockets.sync.client import connect

from handtune.api import Settings
from handtune.api.server import serve_in_thread
from handtune.decoder import modify
from handtune.live import LiveLoop, LiveParams, ReplaySource, ViewerSink, VirtualClock, control_step


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Client:
    """A WebSocket client in a thread, keeping (arrival time, message)."""

    def __init__(self, url: str):
        self.ws = connect(url, max_size=2**20)
        self.messages: list[tuple[float, dict]] = []
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                text = self.ws.recv(timeout=0.2)
            except TimeoutError:
                continue
            except Exception:  # noqa: BLE001 - the connection closed: this client is done
                return
            self.messages.append((time.perf_counter(), json.loads(text)))

    def close(self) -> None:
        self._stop.set()
        self.thread.join(2)
        self.ws.close()


def pct(values, q) -> float:
    return float(np.percentile(values, q)) if len(values) else float("nan")


def micro(store, decoder_id: str, viewer, ticks: int = 3000) -> None:
    """Cost of each stage of a tick, measured alone (no other load from this process)."""
    decoder = store.decoder_model(decoder_id)
    session = store.load_session(store.get_decoder(decoder_id)["session"])
    t, g, _, modes = store.params(decoder_id).arrays()
    params = LiveParams.build(t, g, modes=modes)
    stepper = decoder.stepper()
    frames = session.features[:ticks]
    sink = ViewerSink(viewer, decoder.dof_names_)
    stage = {"decode": [], "modify": [], "control": [], "viser": []}
    command = np.zeros(len(decoder.dof_names_))
    clock = time.perf_counter
    for k, frame in enumerate(frames):
        a = clock()
        raw = stepper.step(frame)
        b = clock()
        out = modify(raw, params.thresholds, params.gains)
        c = clock()
        command = control_step(command, out, params.velocity, params.top_speed, 1 / 30)
        d = clock()
        sink.viewer.show(dict(zip(decoder.dof_names_, command.tolist())),
                         dict(zip(decoder.dof_names_, session.kinematics[k].tolist())), 0.05)
        e = clock()
        for name, value in zip(stage, (b - a, c - b, d - c, e - d)):
            stage[name].append(value * 1000)
    print(f"\nper-stage cost over {ticks} ticks (ms, mean / p99):")
    for name, values in stage.items():
        print(f"  {name:8s} {np.mean(values):.3f} / {pct(values, 99):.3f}")
    total = np.sum([stage[n] for n in stage], axis=0)
    print(f"  {'total':8s} {np.mean(total):.3f} / {pct(total, 99):.3f}")
    loop = LiveLoop(decoder, ReplaySource.from_session(session), params,
                    sinks=[sink], clock=VirtualClock())
    loop.run(max_ticks=ticks)
    s = loop.status().stats
    print(f"  whole tick in the loop (virtual time, with viser): mean {s.cost_mean_ms:.3f}, "
          f"p99 {s.cost_p99_ms:.3f}, max {s.cost_max_ms:.3f}")


def run_phase(running, client, decoder_id: str, source: dict, seconds: float, patches: int,
              n_clients: int = 3) -> None:
    ws_url = running.url.replace("http://", "ws://") + f"/api/live/ws?token={running.token}"
    clients = [Client(ws_url) for _ in range(n_clients)]
    r = client.post("/api/live/start", json={"decoder": decoder_id, "source": source})
    r.raise_for_status()
    time.sleep(1.0)  # warm up
    base_ticks = client.get("/api/live").json()["ticks"]["count"]
    t, g, _, _ = running.app.state.store.params(decoder_id).arrays()
    rng = np.random.default_rng(0)
    events = []  # (old value, new value, seq at return, time at return, PATCH round trip)
    end = time.perf_counter() + seconds
    value = 0.5  # the first PATCH goes 0.2 -> 0.0, then 0.5, 0.0, ...: each one is visible
    spacing = seconds / max(patches, 1)
    while time.perf_counter() < end:
        if len(events) < patches:
            time.sleep(rng.uniform(0.3, 1.0) * spacing)
            old, value = value if events else float(t[2, 0]), 0.5 if value == 0.0 else 0.0
            sent = time.perf_counter()
            r = client.patch(f"/api/decoders/{decoder_id}/params/index_flex",
                             json={"threshold": {"pos": value, "neg": value}})
            returned = time.perf_counter()
            r.raise_for_status()
            # The loop runs in the live process: its latest tick, read right after the
            # return (so "the next tick" may read as 0 when the GET took a tick).
            seq = client.get("/api/live").json()["last"]["seq"]
            events.append((old, value, seq, returned, returned - sent))
        else:
            time.sleep(0.05)
    status = client.get("/api/live").json()
    client.post("/api/live/stop")
    for c in clients:
        c.close()
    ticks = status["ticks"]
    print(f"\n{source['kind']}: {ticks['count'] - base_ticks} ticks measured with "
          f"{status['clients']} WebSocket clients, viser {'on' if status['viewer'] else 'off'}, "
          f"loop thread {status['priority']} (live process), host load average "
          f"{os.getloadavg()[0]:.1f} "
          f"on {os.cpu_count()} CPUs")
    print(f"  tick cost      mean {ticks['cost_mean_ms']:.3f} ms, p99 {ticks['cost_p99_ms']:.3f} "
          f"ms, max {ticks['cost_max_ms']:.3f} ms")
    print(f"  period         mean {ticks['period_mean_ms']:.3f} ms; jitter |period - 33.333| "
          f"p99 {ticks['jitter_p99_ms']:.3f} ms; start lateness p99 "
          f"{ticks['lateness_p99_ms']:.3f} ms")
    print(f"  late {ticks['late']}, dropped {ticks['dropped']}; faults "
          f"{ {k: v for k, v in status['faults'].items() if v} or 'none'}")
    received = [len(c.messages) for c in clients]
    print(f"  messages per client: {received}")
    if not events:
        return
    messages = sorted({m["seq"]: (at, m) for at, m in clients[0].messages}.items())
    seqs = np.array([s for s, _ in messages])
    raw = np.array([m["raw"] for _, (_, m) in messages])
    out = np.array([m["output"] for _, (_, m) in messages])
    arrival = np.array([at for _, (at, _) in messages])
    lat_ticks, lat_ms, rtt, stale = [], [], [], []
    for old, value, seq_at_return, returned, trip in events:
        thresholds, previous = t.copy(), t.copy()
        thresholds[2], previous[2] = value, old
        expect, alt = modify(raw, thresholds, g), modify(raw, previous, g)
        # A tick shows the change when its output fits the new threshold and not the old one.
        fits_new = np.all(np.abs(out - expect) < 1e-5, axis=1)
        fits_old = np.all(np.abs(out - alt) < 1e-5, axis=1)
        after = np.flatnonzero(fits_new & ~fits_old & (seqs > seq_at_return - 5))
        if not len(after):
            continue
        first = after[0]
        old_after = fits_old & ~fits_new & (seqs > seq_at_return) & (seqs < seqs[first])
        stale.append(int(old_after.sum()))
        lat_ticks.append(seqs[first] - seq_at_return)
        lat_ms.append((arrival[first] - returned) * 1000)
        rtt.append(trip * 1000)
    if lat_ticks:
        hist = {int(k): int(v) for k, v in zip(*np.unique(lat_ticks, return_counts=True))}
        print(f"  parameter change -> effect ({len(lat_ticks)} PATCHes): ticks after the PATCH "
              f"returned {hist} (1 = the next tick, 0 = before the response arrived); "
              f"ticks after the return still showing the old value: {max(stale)} max; "
              f"{np.mean(lat_ms):.1f} ms mean, "
              f"{np.max(lat_ms):.1f} ms max from the PATCH's return to the message at a "
              f"client; PATCH round trip {np.mean(rtt):.1f} ms mean")
    client.patch(f"/api/decoders/{decoder_id}/params/index_flex",
                 json={"threshold": {"pos": float(t[2, 0]), "neg": float(t[2, 1])}})


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--patches", type=int, default=20)
    parser.add_argument("--no-viser", action="store_true")
    parser.add_argument("--hammer-seconds", type=float, default=20.0,
                        help="then the loop while the server is hammered (bench/hammer.py)")
    args = parser.parse_args()
    data = Path(tempfile.mkdtemp(prefix="handtune-bench-live-"))
    settings = Settings(data_dir=data, port=0, job_executor="thread", frontend_dir=None,
                        viser_port=None if args.no_viser else free_port())
    with serve_in_thread(settings) as running, httpx.Client(
        base_url=running.url, headers=running.headers, timeout=120
    ) as client:
        r = client.post("/api/sessions/simulate", json={"preset": "amputee-emg", "seed": 0})
        r.raise_for_status()
        session = r.json()
        job = client.post(f"/api/sessions/{session['id']}/decoders", json={}).json()["id"]
        while (state := client.get(f"/api/jobs/{job}").json())["state"] not in ("done",
                                                                                 "failed"):
            time.sleep(0.1)
        decoder_id = state["result"]["decoder"]
        print(f"session {session['n_samples']} samples x {session['n_channels']} channels; "
              f"decoder {decoder_id} (48 channels, 6 DOFs)")
        if not args.no_viser:  # the stages alone, with a viewer of this process's own
            from handtune.viewer import Viewer

            viewer = Viewer.start("127.0.0.1", free_port())
            try:
                micro(running.app.state.store, decoder_id, viewer)
            finally:
                viewer.stop()
        run_phase(running, client, decoder_id, {"kind": "replay"}, args.seconds,
                  args.patches)
        run_phase(running, client, decoder_id, {"kind": "simulator"}, args.seconds / 2, 0)
    if args.hammer_seconds > 0:
        import hammer  # bench/hammer.py, beside this script

        print("\nthe loop while the server is hammered (bench/hammer.py):")
        hammer.run(args.hammer_seconds)


if __name__ == "__main__":
    main()
