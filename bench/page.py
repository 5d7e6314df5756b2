"""Page benchmark (issue 18 §3): how fast the Tune view answers a typed threshold while the
simulated participant drives the hand, with the 3D hand off and on, in Debian's headless
chromium (software WebGL, SwiftShader) at 1280 x 800.

Each trial types a threshold into DOF 0's box and presses Enter, as a clinician does. Measured
in the page (one clock, ``performance.now()``):

- input -> PATCH: from the Enter key's event time (when the browser received the key, before
  any wait for the page's main thread) to the ``fetch`` of the PATCH;
- input -> visible: to the first frame painted after the dead-zone band of that DOF moved in
  the live traces (the band moves when the server has answered with the new version);
- the page's long tasks (main thread busy > 50 ms) per second during the trials.

Both figures are medians and maxima over the trials; the ratio is hand on / hand off. Targets:
input -> PATCH <= 100 ms, input -> visible <= 200 ms with the hand on.

Run: .venv/bin/python bench/page.py [--trials N] [--busy K]   (about a minute; prints, never asserts)
``--busy K`` keeps K cores busy with spinning processes meanwhile.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import httpx

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from load import busy_cores

from browser_support import (
    VIEWPORT,
    ensure_decoder,
    launch_chromium,
    serve,
    start_live,
    stop_live,
)
from chromium import CHROMIUM

# Recorded in the page: Enter's event time, each PATCH's fetch time, each band move and the
# frame painted after it, and the main thread's long tasks.
PROBE = """
window.__bench = { keys: [], patches: [], painted: [], longtask_ms: 0, longtasks: 0 };
const realFetch = window.fetch;
window.fetch = function (input, init) {
  if (init && String(init.method).toUpperCase() === "PATCH") window.__bench.patches.push(performance.now());
  return realFetch.apply(this, arguments);
};
document.addEventListener("keydown", (e) => { if (e.key === "Enter") window.__bench.keys.push(e.timeStamp); }, true);
try {
  new PerformanceObserver((list) => {
    for (const e of list.getEntries()) { window.__bench.longtask_ms += e.duration; window.__bench.longtasks += 1; }
  }).observe({ type: "longtask" });
} catch (e) { /* no long-task timing */ }
window.__watchBands = () => {
  const chart = document.querySelector("#live-chart");
  const band = () => { const path = chart.querySelector(".shapelayer path"); return path && path.getAttribute("d"); };
  let last = band();
  // Plotly redraws the shapes with every flush of the traces: count DOF 0's band only when it moved.
  new MutationObserver(() => {
    const now = band();
    if (now === last) return;
    last = now;
    requestAnimationFrame(() => window.__bench.painted.push(performance.now()));
  }).observe(chart, { subtree: true, attributes: true, attributeFilter: ["d"], childList: true });
};
"""


def measure(browser, server, dof: str, hand: bool, trials: int) -> dict:
    context = browser.new_context(viewport=VIEWPORT)
    try:
        context.add_init_script(PROBE)
        context.add_init_script(
            f"localStorage.setItem('handtune.viewer', '{'on' if hand else 'off'}')"
        )
        page = context.new_page()
        page.set_default_timeout(60_000)
        page.goto(f"{server.url}/?token={server.token}")
        page.wait_for_selector("body[data-ready='1']")
        page.click("#tab-tune")
        if hand:  # the viewer has drawn the hand: its canvas is in the frame
            page.frame_locator("#viewer-frame").locator("canvas").first.wait_for(timeout=60_000)
        page.wait_for_function("document.querySelector('#live-chart .shapelayer path')")
        page.evaluate("window.__watchBands()")
        time.sleep(3.0)  # the hand and the traces settle into their rhythm
        number = page.locator(f"#threshold-{dof}-pos-number")
        to_patch, to_visible = [], []
        page.evaluate("window.__bench.longtask_ms = 0; window.__bench.longtasks = 0")
        started = time.monotonic()
        for trial in range(trials + 1):  # the first edit asks for the session's reason: warm-up
            value = 0.25 if float(number.input_value().replace(",", ".")) != 0.25 else 0.35
            before = page.evaluate("[window.__bench.patches.length, window.__bench.painted.length]")
            number.fill(f"{value:.2f}")
            number.press("Enter")
            if trial == 0:  # the editing session's reason, asked once (or kept from before)
                page.wait_for_function(
                    "(p) => window.__bench.patches.length > p || document.querySelector('#reason-dialog').open",
                    arg=before[0],
                )
                if page.locator("#reason-dialog").is_visible():
                    page.click("#reason-ok")
            page.wait_for_function(
                "([p, v]) => window.__bench.patches.length > p && window.__bench.painted.length > v",
                arg=before,
                timeout=30_000,
            )
            page.evaluate("window.handtune.settled()")
            if trial:
                key, patch, painted = page.evaluate(
                    "([p, v]) => [window.__bench.keys.at(-1), window.__bench.patches[p], window.__bench.painted[v]]",
                    before,
                )
                to_patch.append(patch - key)
                to_visible.append(painted - key)
            time.sleep(0.4)
        seconds = time.monotonic() - started
        busy = page.evaluate("[window.__bench.longtask_ms, window.__bench.longtasks]")
        pace = None
        viewer = next((f for f in page.frames if "/viewer/" in f.url), None)
        if hand and viewer.evaluate("Boolean(window.handtuneViewerPace)"):
            # what the viewer detected, and the frames it drew meanwhile (a checkout from
            # before the pace script has none)
            frames = viewer.evaluate("window.handtuneViewerPace.frames")
            time.sleep(2.0)
            pace = viewer.evaluate("window.handtuneViewerPace")
            pace["fps_drawn"] = (pace["frames"] - frames) / 2.0
        ticks = page.evaluate("window.handtuneLive.ticks")
        return {
            "patch": to_patch,
            "visible": to_visible,
            "longtask_ms_per_s": busy[0] / seconds,
            "ticks": ticks,
            "pace": pace,
        }
    finally:
        context.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--trials", type=int, default=10)
    parser.add_argument("--busy", type=int, default=0, help="cores kept busy meanwhile")
    args = parser.parse_args()
    if not CHROMIUM.exists():
        print(f"skipped: {CHROMIUM} not installed (scripts/install-chromium.sh)")
        return
    from playwright.sync_api import sync_playwright

    with (
        tempfile.TemporaryDirectory() as tmp,
        serve(Path(tmp) / "store", Path(tmp) / "server.log") as server,
        httpx.Client(
            base_url=server.url, headers={"Authorization": f"Bearer {server.token}"}, timeout=60
        ) as api,
    ):
        decoder = ensure_decoder(api)
        dof = api.get(f"/api/decoders/{decoder['id']}/params").json()["dofs"][0]["name"]
        start_live(api, decoder["id"])
        try:
            with sync_playwright() as p, busy_cores(args.busy):
                browser = launch_chromium(p)
                try:
                    results = {
                        hand: measure(browser, server, dof, hand, args.trials)
                        for hand in (False, True)
                    }
                finally:
                    browser.close()
        finally:
            stop_live(api)
    off, on = results[False], results[True]
    print(
        f"page at {VIEWPORT['width']}x{VIEWPORT['height']}, {args.trials} typed thresholds each, "
        f"{args.busy} core(s) kept busy; median / max in ms"
    )
    print(f"{'figure':<22}{'hand off':>16}{'hand on':>16}{'on / off':>10}{'target':>8}")
    for key, label, target in (
        ("patch", "input -> PATCH", 100),
        ("visible", "input -> visible", 200),
    ):
        a, b = statistics.median(off[key]), statistics.median(on[key])
        print(
            f"{label:<22}{a:>8.0f} / {max(off[key]):<5.0f}{b:>8.0f} / {max(on[key]):<5.0f}"
            f"{b / a:>10.2f}{target:>8}"
        )
    print(
        f"{'long tasks (ms/s)':<22}{off['longtask_ms_per_s']:>16.0f}{on['longtask_ms_per_s']:>16.0f}"
    )
    pace = on["pace"]
    if pace is None:
        print("viewer: no pace script")
        return
    print(
        f"viewer: WebGL renderer {pace['renderer']!r}, software: {pace['software']}, "
        f"cap {pace['fps']} fps, drew {pace['fps_drawn']:.1f} frames/s"
    )


if __name__ == "__main__":
    main()
