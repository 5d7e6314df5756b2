"""Screenshot of the viser hand in headless Debian chromium while the simulated participant
drives it (docs/screenshots/viser-hand.png).

    .venv/bin/python scripts/viser_screenshot.py [OUT.png] [--movement "thumb_flex+ index_flex+ middle_flex+"]

Starts the server in-process with viser on a free port, simulates an amputee-emg session,
trains a decoder, starts the closed-loop simulator and a real-time hand-matching task holding
one movement at 50 %, and captures the viewer page when the hand is near the target. A
software-rendered frame can take seconds, so the hand's state is read before and after the
capture and the capture is kept only when both show the same target with the hand near it.
"""

from __future__ import annotations

import argparse
import json
import socket
import sys
import tempfile
import time
from pathlib import Path

import httpx
from playwright.sync_api import sync_playwright

from handtune.api import Settings
from handtune.api.server import serve_in_thread
from handtune.simulate import movement_target

# The chromium helper is test-only and lives in tests/chromium.py: put tests/ on the path.
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from chromium import launch_chromium


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def near(tick: dict, expected: list[float]) -> bool:
    """The task's target is shown, moved DOFs within 0.1 of it, the others within the ±0.05
    window."""
    target, command = tick["target"], tick["command"]
    return target == expected and all(
        abs(t - c) <= (0.1 if t else 0.05) for t, c in zip(target, command)
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", nargs="?", default="docs/screenshots/viser-hand.png")
    parser.add_argument("--movement", default="thumb_flex+ index_flex+ middle_flex+")
    args = parser.parse_args()
    settings = Settings(data_dir=Path(tempfile.mkdtemp()), port=0, job_executor="thread",
                        frontend_dir=None, viser_port=free_port())
    with serve_in_thread(settings) as running, httpx.Client(
        base_url=running.url, headers=running.headers, timeout=120
    ) as client:
        session = client.post("/api/sessions/simulate",
                              json={"preset": "amputee-emg", "seed": 0}).json()["id"]
        job = client.post(f"/api/sessions/{session}/decoders", json={}).json()["id"]
        while (state := client.get(f"/api/jobs/{job}").json())["state"] not in ("done", "failed"):
            time.sleep(0.1)
        decoder = state["result"]["decoder"]
        client.post("/api/live/start", json={"decoder": decoder, "source": {"kind": "simulator"}})
        url = client.get("/api/viewer").json()["url"]
        with sync_playwright() as p:
            browser = launch_chromium(p)
            page = browser.new_page(viewport={"width": 1024, "height": 640})
            page.goto(url)
            page.wait_for_timeout(12000)  # the scene loads and fades in (software WebGL)
            close = page.locator("[class*=Notification] button")  # the software-WebGL notice
            if close.count():
                close.first.click()
            client.post("/api/live/task", json={
                "decoder": decoder, "movements": [args.movement], "trials": 2,
                "duration_s": 40, "rest_s": 2, "conditions": ["current"],
            }).raise_for_status()
            expected = [0.5 * v for v in movement_target(args.movement)]
            for _ in range(40):
                for _ in range(300):
                    before = client.get("/api/live").json()["last"]
                    if near(before, expected):
                        break
                    page.wait_for_timeout(50)
                page.screenshot(path=args.out)
                after = client.get("/api/live").json()["last"]
                if near(before, expected) and near(after, expected):
                    break
            else:
                raise SystemExit(f"the hand was never near the target {expected}: no screenshot")
            browser.close()
        client.post("/api/live/stop")
    print(f"wrote {args.out}")
    print("before:", json.dumps(before))
    print("after: ", json.dumps(after))


if __name__ == "__main__":
    main()
