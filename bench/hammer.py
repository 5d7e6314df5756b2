"""The live loop while the server is hammered (issue 13): dropped and late ticks.

A real server (``handtune serve`` in a subprocess, as ``make serve`` runs it) replays a standard
session through the live loop; for ``--seconds`` (20) this process hits it at once with
- a 50 MiB JSON body (refused before it is parsed, or parsed if the server has no limit),
- two 70 MB session uploads,
- an evaluation at its maximum points (20 000),
- a frontier job,
- 20 clients PATCHing thresholds at 20 Hz each,
and then reads the loop's tick counters (GET /api/live) before and after. Goal: 0 dropped ticks
and at most 1 late tick in 1,000 (late: started more than 10 % of a period after its slot).

    .venv/bin/python bench/hammer.py [--seconds 20]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))  # bench/api.py's helpers

from api import Client, multipart, patch_load, start_server, upload, wait_job

from handtune.api.server import free_port
from handtune.simulate import simulate_session


def session_bytes(seed: int, trials: int = 4) -> bytes:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "s.npz"
        simulate_session(preset="amputee-emg", seed=seed, trials=trials).save(path)
        return path.read_bytes()


def ticks(client: Client) -> dict:
    _, status = client.json("GET", "/api/live")
    return {"count": status["ticks"]["count"], "late": status["ticks"]["late"],
            "dropped": status["ticks"]["dropped"], "state": status["state"]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0)
    run(parser.parse_args().seconds)


def run(seconds: float) -> None:
    """Print the idle and the hammered figures (``seconds`` each)."""
    with tempfile.TemporaryDirectory() as tmp:
        data_dir = Path(tmp) / "data"
        port = free_port()
        server = start_server(data_dir, port)
        try:
            token = (data_dir / "token").read_text().strip()
            client = Client(port, token)
            standard = session_bytes(0)
            big = session_bytes(1, trials=4)
            print(f"session files: {len(standard) / 1e6:.0f} MB and {len(big) / 1e6:.0f} MB")
            session, _ = upload(client, standard)
            _, job = client.json("POST", f"/api/sessions/{session['id']}/decoders", {})
            decoder = wait_job(client, job["id"])["result"]["decoder"]
            status, answer = client.json("POST", "/api/live/start", {
                "decoder": decoder, "source": {"kind": "replay"}})
            assert status == 200, answer
            time.sleep(2.0)
            idle_before = ticks(client)
            time.sleep(seconds)
            idle_after = ticks(client)
            report("idle (loop alone)", idle_before, idle_after)

            errors: list[str] = []
            answers: dict[str, list] = {}

            def run(name, fn) -> threading.Thread:
                def target() -> None:
                    try:
                        answers.setdefault(name, []).append(fn())
                    except Exception as exc:  # noqa: BLE001 - reported below
                        errors.append(f"{name}: {type(exc).__name__}: {exc}")
                thread = threading.Thread(target=target, daemon=True)
                thread.start()
                return thread

            def big_json():
                c = Client(port, token)
                body = b'{"dofs": [' + b"0," * (25 * 1024**2) + b'0]}'
                status, _ = c.request("PUT", f"/api/decoders/{decoder}/params", body,
                                      {"Content-Type": "application/json", "If-Match": "1"})
                return status

            def one_upload():
                c = Client(port, token)
                body, boundary = multipart(big)
                status, _ = c.request("POST", "/api/sessions", body,
                                      {"Content-Type": f"multipart/form-data; boundary={boundary}"})
                return status

            def evaluation():
                c = Client(port, token)
                status, _ = c.request("GET", f"/api/decoders/{decoder}/evaluation?max_points=20000")
                return status

            def frontier():
                c = Client(port, token)
                status, job = c.json("POST", f"/api/decoders/{decoder}/frontier", {})
                return status if status != 202 else wait_job(c, job["id"])["state"]

            def patches():
                latencies = patch_load(port, token, decoder, 20, seconds, 20.0)
                return len(latencies)

            before = ticks(client)
            started = time.perf_counter()
            threads = [run("patches", patches), run("json 50 MiB", big_json),
                       run("upload 1", one_upload), run("upload 2", one_upload),
                       run("evaluation", evaluation), run("frontier", frontier)]
            deadline = started + seconds
            for thread in threads:
                thread.join(max(0.0, deadline + 60 - time.perf_counter()))
            after = ticks(client)
            elapsed = time.perf_counter() - started
            report(f"hammered ({elapsed:.0f} s)", before, after)
            for name in sorted(answers):
                print(f"  {name}: {answers[name]}")
            for error in errors:
                print(f"  error {error}")
            client.json("POST", "/api/live/stop", {})
        finally:
            server.terminate()
            server.wait(10)
    print(f"cores: {os.cpu_count()}, load average {os.getloadavg()[0]:.2f}")


def report(label: str, before: dict, after: dict) -> None:
    n = after["count"] - before["count"]
    late = after["late"] - before["late"]
    dropped = after["dropped"] - before["dropped"]
    per = 1000 / max(n, 1)
    print(f"{label}: {n} ticks, dropped {dropped} ({dropped * per:.1f} per 1,000), late {late} "
          f"({late * per:.1f} per 1,000); state {after['state']}")


if __name__ == "__main__":
    main()
