"""Benchmark of the REST API on loopback (prints figures; not a test).

A real server (``handtune serve`` in a subprocess: uvicorn, process pool) on a temporary
data directory, driven from this process:

- upload throughput of a standard 720-channel session (~75 MB) and upload + validate + train
  end to end (target <= 3 s);
- PATCH params latency, 20 concurrent clients on keep-alive connections: closed loop (each
  client sends its next PATCH as soon as the last returned) and paced (each client at 20 Hz,
  a slider being dragged), idle and while a training job runs (targets p50 <= 5 ms,
  p99 <= 25 ms);
- server memory (RSS of the server; RSS and PSS of the server with its worker processes) with
  20 standard sessions stored (target <= 500 MB).

    .venv/bin/python bench/api.py [--sessions 20] [--seconds 5]
"""

from __future__ import annotations

import argparse
import asyncio
import http.client
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import psutil

from handtune.api.server import free_port
from handtune.simulate import simulate_session


def start_server(data_dir: Path, port: int) -> subprocess.Popen:
    process = subprocess.Popen(
        [sys.executable, "-m", "handtune.cli", "serve", "--data-dir", str(data_dir),
         "--port", str(port)],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        try:
            conn = http.client.HTTPConnection("127.0.0.1", port, timeout=1)
            conn.request("GET", "/api/health")
            if conn.getresponse().status == 200:
                conn.close()
                time.sleep(2.0)  # let the worker processes finish importing
                return process
        except OSError:
            time.sleep(0.1)
    process.kill()
    raise RuntimeError(f"server did not start: {process.stderr.read() if process.stderr else ''}")


class Client:
    """One keep-alive connection with the bearer token."""

    def __init__(self, port: int, token: str):
        self.port = port
        self.conn = http.client.HTTPConnection("127.0.0.1", port, timeout=120)
        self.headers = {"Authorization": f"Bearer {token}"}

    def request(self, method: str, path: str, body: bytes | None = None,
                headers: dict | None = None) -> tuple[int, bytes]:
        for attempt in (0, 1):
            try:
                self.conn.request(method, path, body=body,
                                  headers={**self.headers, **(headers or {})})
                response = self.conn.getresponse()
                return response.status, response.read()
            except (http.client.RemoteDisconnected, BrokenPipeError, ConnectionResetError):
                # an idle keep-alive connection closed by the server: reconnect once
                self.conn.close()
                self.conn = http.client.HTTPConnection("127.0.0.1", self.port, timeout=120)
                if attempt:
                    raise
        raise AssertionError("unreachable")

    def json(self, method: str, path: str, payload=None, headers=None):
        body = None if payload is None else json.dumps(payload).encode()
        status, data = self.request(method, path, body,
                                    {"Content-Type": "application/json", **(headers or {})})
        return status, json.loads(data) if data else None


def multipart(data: bytes, name: str = "session.npz") -> tuple[bytes, str]:
    boundary = "handtunebench"
    head = (f'--{boundary}\r\nContent-Disposition: form-data; name="file"; filename="{name}"\r\n'
            "Content-Type: application/octet-stream\r\n\r\n").encode()
    return head + data + f"\r\n--{boundary}--\r\n".encode(), boundary


def upload(client: Client, data: bytes) -> tuple[dict, float]:
    body, boundary = multipart(data)
    started = time.perf_counter()
    status, out = client.request("POST", "/api/sessions", body,
                                 {"Content-Type": f"multipart/form-data; boundary={boundary}"})
    elapsed = time.perf_counter() - started
    if status != 201:
        raise RuntimeError(f"upload failed: {status} {out[:300]!r}")
    return json.loads(out), elapsed


def wait_job(client: Client, job_id: str) -> dict:
    while True:
        _, job = client.json("GET", f"/api/jobs/{job_id}")
        if job["state"] in ("done", "failed"):
            return job
        time.sleep(0.01)


def patch_load(port: int, token: str, decoder: str, clients: int, seconds: float,
               rate_hz: float | None) -> np.ndarray:
    """Latencies (s) of PATCHes from ``clients`` concurrent keep-alive connections for
    ``seconds``; closed loop when ``rate_hz`` is None, else each client paced at that rate.
    One asyncio loop drives them all (threads would add the client's own GIL waits to the
    figures)."""
    return asyncio.run(_patch_load(port, token, decoder, clients, seconds, rate_hz))


async def _patch_load(port: int, token: str, decoder: str, clients: int, seconds: float,
                      rate_hz: float | None) -> np.ndarray:
    latencies: list[float] = []
    stop_at = time.perf_counter() + seconds + 0.05

    async def run(i: int) -> None:
        reader, writer = await asyncio.open_connection("127.0.0.1", port)
        dof = ("thumb_flex", "index_flex", "middle_flex", "wrist_flex")[i % 4]
        value = 0.1 + 0.001 * i
        next_at = time.perf_counter() + 0.05 + ((i / clients) / rate_hz if rate_hz else 0.0)
        n = 0
        while True:
            if rate_hz:
                delay = next_at - time.perf_counter()
                if delay > 0:
                    await asyncio.sleep(delay)
                next_at += 1.0 / rate_hz
            if time.perf_counter() >= stop_at:
                break
            n += 1
            body = json.dumps({"threshold": {"pos": round(value + 0.0001 * (n % 100), 4)}})
            request = (f"PATCH /api/decoders/{decoder}/params/{dof} HTTP/1.1\r\n"
                       f"Host: 127.0.0.1\r\nAuthorization: Bearer {token}\r\n"
                       f"Content-Type: application/json\r\nContent-Length: {len(body)}\r\n"
                       f"\r\n{body}").encode()
            started = time.perf_counter()
            writer.write(request)
            head = await reader.readuntil(b"\r\n\r\n")
            length = int(head.lower().split(b"content-length:")[1].split(b"\r\n")[0])
            await reader.readexactly(length)
            latencies.append(time.perf_counter() - started)
            if not head.startswith(b"HTTP/1.1 200"):
                raise RuntimeError(f"PATCH failed: {head[:40]!r}")
        writer.close()

    await asyncio.gather(*(run(i) for i in range(clients)))
    return np.asarray(latencies)


def describe(name: str, latencies: np.ndarray, seconds: float) -> None:
    ms = latencies * 1000
    print(f"  {name:<44} n={len(ms):6d} ({len(ms) / seconds:6.0f}/s)  p50 {np.percentile(ms, 50):6.2f}"
          f" ms  p90 {np.percentile(ms, 90):6.2f}  p99 {np.percentile(ms, 99):6.2f}"
          f"  max {ms.max():7.2f}")


def memory_mb(pid: int) -> str:
    """The server's resident memory and that of the server with its worker processes, in MB:
    RSS (counts the shared libraries again in every process) and PSS (shares them out: what
    the processes together take from the machine)."""
    processes = [psutil.Process(pid), *psutil.Process(pid).children(recursive=True)]
    infos = [p.memory_full_info() for p in processes]
    rss = [i.rss / 2**20 for i in infos]
    pss = [i.pss / 2**20 for i in infos]
    return (f"server RSS {rss[0]:.0f} MB; server + {len(processes) - 1} workers RSS "
            f"{sum(rss):.0f} MB, PSS {sum(pss):.0f} MB")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sessions", type=int, default=20)
    parser.add_argument("--seconds", type=float, default=5.0)
    parser.add_argument("--clients", type=int, default=20)
    parser.add_argument("--renice", type=int, default=0, metavar="N",
                        help="run the server and the clients at niceness N (e.g. -10 on a "
                             "shared, busy machine)")
    args = parser.parse_args()

    print(f"load average before: {', '.join(f'{x:.1f}' for x in os.getloadavg())} "
          "(other processes on this machine compete for the 2 cores)")
    with tempfile.TemporaryDirectory(prefix="handtune-bench-") as tmp:
        tmp_path = Path(tmp)
        path = tmp_path / "standard.npz"
        simulate_session("amputee-emg", seed=0).save(path)
        data = path.read_bytes()
        port = free_port()
        server = start_server(tmp_path / "data", port)
        try:
            token = (tmp_path / "data" / "token").read_text().strip()
            if args.renice:
                psutil.Process(server.pid).nice(args.renice)
                psutil.Process().nice(args.renice)  # the clients too
                print(f"server and clients reniced to {args.renice}, the job workers to "
                      f"{args.renice + 5}")
                for child in psutil.Process(server.pid).children():
                    child.nice(min(19, args.renice + 5))
            client = Client(port, token)
            print(f"server pid {server.pid}, {os.cpu_count()} cores; standard session "
                  f"{len(data) / 2**20:.1f} MB (720 channels)")
            print(f"memory at start: {memory_mb(server.pid)}")

            # Upload + validate + train, end to end.
            print("upload + validate + train (standard session, 48 channels):")
            for _ in range(3):
                started = time.perf_counter()
                session, up_s = upload(client, data)
                _, job = client.json("POST", f"/api/sessions/{session['id']}/decoders",
                                          {"channels": 48})
                job = wait_job(client, job["id"])
                total_s = time.perf_counter() - started
                assert job["state"] == "done", job
                print(f"  upload+validate {up_s:5.2f} s ({len(data) / 2**20 / up_s:5.0f} MB/s), "
                      f"end to end {total_s:5.2f} s")
            decoder = job["result"]["decoder"]

            # One client, one request at a time: the server's own cost per PATCH.
            process = psutil.Process(server.pid)
            cpu0 = sum(process.cpu_times()[:2])
            single = patch_load(port, token, decoder, 1, args.seconds, None)
            cpu = (sum(process.cpu_times()[:2]) - cpu0) / len(single)
            print(f"PATCH, one client, sequential: server CPU {cpu * 1000:.2f} ms per PATCH")
            describe("1 client, sequential", single, args.seconds)
            print(f"PATCH /api/decoders/{{id}}/params/{{dof}}, {args.clients} clients, "
                  f"{args.seconds:.0f} s each:")
            describe("closed loop, idle", patch_load(port, token, decoder, args.clients,
                                                      args.seconds, None), args.seconds)
            describe("paced 20 Hz per client, idle", patch_load(
                port, token, decoder, args.clients, args.seconds, 20.0), args.seconds)

            # While training jobs run in the worker processes.
            sid = session["id"]
            stop = threading.Event()

            def keep_training() -> None:
                trainer = Client(port, token)
                while not stop.is_set():
                    _, job = trainer.json("POST", f"/api/sessions/{sid}/decoders",
                                          {"channels": 48})
                    wait_job(trainer, job["id"])

            trainer = threading.Thread(target=keep_training)
            trainer.start()
            time.sleep(0.3)
            try:
                describe("paced 20 Hz per client, training running", patch_load(
                    port, token, decoder, args.clients, args.seconds, 20.0), args.seconds)
            finally:
                stop.set()
                trainer.join()

            # Memory with N standard sessions stored.
            _, sessions = client.json("GET", "/api/sessions")
            started = time.perf_counter()
            more = max(args.sessions - len(sessions), 0)
            for _ in range(more):
                upload(client, data)
            elapsed = max(time.perf_counter() - started, 1e-9)
            _, sessions = client.json("GET", "/api/sessions")
            print(f"stored {len(sessions)} standard sessions "
                  f"({sum(s['size_bytes'] for s in sessions) / 2**30:.2f} GB on disk; {more} "
                  f"more uploads at {more * len(data) / 2**20 / elapsed:.0f} MB/s)")
            for _ in range(3):
                client.json("GET", "/api/sessions")
                client.request("GET", f"/api/sessions/{sessions[-1]['id']}/traces")
            print(f"memory with {len(sessions)} sessions stored: {memory_mb(server.pid)}")
        finally:
            server.terminate()
            server.wait(30)


if __name__ == "__main__":
    main()
