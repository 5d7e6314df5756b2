"""The dashboard in a real browser (issue 7 §4): Debian's headless chromium driven by
Playwright against a server started for the test (``browser_support``).

One flow, in the order a clinician works: open with the token; an invalid upload shows its
error; simulate a session; train; see the trace chart; optimise and apply; pick and apply a
frontier point; start the simulated participant; move a threshold slider with the keyboard and
check through the API that the parameter and the audit changed and that the live output
changed; check that the viser canvas renders and the hand moves (pixel difference of two
screenshots); run a hand-matching task. Screenshots of each view go to
``test-output/screenshots/`` (and, with HANDTUNE_DOCS_SCREENSHOTS=1, to docs/screenshots/).
"""

from __future__ import annotations

import io
import json
import time

import numpy as np
import pytest

from browser_support import browser, live_server, screenshot  # noqa: F401 - fixtures
from handtune.decoder import effective_gains, modify

pytestmark = pytest.mark.browser

playwright_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed")
expect = playwright_api.expect
ws_client = pytest.importorskip("websockets.sync.client")
Image = pytest.importorskip("PIL.Image")
ImageChops = pytest.importorskip("PIL.ImageChops")

VIEWPORT = {"width": 1280, "height": 800}


def ticks(server, seconds: float, limit: int = 400) -> list[dict]:
    """The live stream's ticks for ``seconds`` (a fresh WebSocket, as the page connects)."""
    url = server.url.replace("http://", "ws://") + f"/api/live/ws?token={server.token}"
    out: list[dict] = []
    deadline = time.monotonic() + seconds
    with ws_client.connect(url, open_timeout=10) as ws:
        while time.monotonic() < deadline and len(out) < limit:
            try:
                message = json.loads(ws.recv(timeout=max(0.05, deadline - time.monotonic())))
            except TimeoutError:
                break
            if isinstance(message, dict) and isinstance(message.get("output"), list):
                out.append(message)
    return out


def arrays(params: dict) -> tuple[np.ndarray, np.ndarray]:
    """(thresholds, effective gains), each (D, 2), of an API parameter set."""
    dofs = params["dofs"]
    thresholds = np.array([[d["threshold"]["pos"], d["threshold"]["neg"]] for d in dofs])
    gains = np.array([[d["gain"]["pos"], d["gain"]["neg"]] for d in dofs])
    enabled = np.array([d["enabled"] for d in dofs])
    return thresholds, effective_gains(gains, enabled)


def wait_for(predicate, timeout: float, what: str, interval: float = 0.1):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(interval)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


UNLABELLED = """() => Array.from(document.querySelectorAll("input, select, textarea, button"))
  .filter((el) => el.type !== "hidden")
  .filter((el) => !(el.labels && el.labels.length) && !el.getAttribute("aria-label")
    && !el.getAttribute("aria-labelledby") && !(el.tagName === "BUTTON" && el.textContent.trim()))
  .map((el) => el.outerHTML.slice(0, 120))"""


def frame_image(page) -> Image.Image:
    return Image.open(io.BytesIO(page.locator("#viewer-frame").screenshot())).convert("RGB")


def test_dashboard_flow(browser, live_server):  # noqa: F811 - fixtures
    started = time.monotonic()

    def phase(name: str) -> None:  # durations in the output, for tuning the test's length
        print(f"[{time.monotonic() - started:6.1f} s] {name}")

    api = live_server.client()

    # -- without the token the page says how to sign in -----------------------------------------
    stranger = browser.new_context(viewport=VIEWPORT)
    lost = stranger.new_page()
    lost.goto(f"{live_server.url}/")
    lost.wait_for_selector("body[data-ready='1']")
    expect(lost.locator("#global-error")).to_contain_text("Not signed in")
    stranger.close()

    context = browser.new_context(viewport=VIEWPORT)
    page = context.new_page()
    page.set_default_timeout(30_000)
    page_errors: list[str] = []
    page.on("pageerror", lambda err: page_errors.append(str(err)))

    # -- open with the token: the cookie is set and the token leaves the address bar ------------
    page.goto(f"{live_server.url}/?token={live_server.token}")
    page.wait_for_selector("body[data-ready='1']")
    assert "token=" not in page.url
    expect(page.locator("#view-sessions")).to_be_visible()  # no decoder yet: Sessions first
    assert page.evaluate("typeof window.Plotly") == "object", "plotly.js did not load from /vendor"

    phase("open")
    # -- an invalid upload shows the API's error where the upload was made ----------------------
    page.set_input_files(
        "#upload-file",
        files=[
            {
                "name": "broken.npz",
                "mimeType": "application/octet-stream",
                "buffer": b"this is not a zip archive",
            }
        ],
    )
    page.click("#upload-button")
    error = page.locator("#upload-error")
    expect(error).to_be_visible()
    expect(error).to_contain_text("zip")
    screenshot(page, "sessions-upload-error", docs=True)
    assert api.get("/api/sessions").json() == []

    phase("invalid upload")
    # -- simulate a demo participant ------------------------------------------------------------
    page.fill("#simulate-trials", "2")
    page.fill("#simulate-hold", "3")
    page.click("#simulate-button")
    row = page.locator("#sessions-table tbody tr")
    expect(row).to_have_count(1)
    expect(row).to_contain_text("192 neural, 528 EMG")
    expect(row).to_contain_text("26")  # 13 movements x 2 trials
    row.get_by_role("button", name="Preview").click()
    page.wait_for_selector("#session-preview-chart .scatterlayer .trace")
    screenshot(page, "sessions", docs=True, full_page=True)

    phase("simulate")
    # -- train ------------------------------------------------------------------------------
    row.get_by_role("button", name="Train").click()
    expect(page.locator("#view-train")).to_be_visible()
    page.click("#train-button")
    lag = page.locator('#train-result-list dd[data-fact="lag"]')
    expect(lag).to_contain_text("samples")
    expect(page.locator('#train-result-list dd[data-fact="selected-channels"]')).to_contain_text(
        "48"
    )
    screenshot(page, "train", docs=True)
    decoder = api.get("/api/decoders").json()[-1]
    did = decoder["id"]

    phase("train")
    # -- the trace chart: output against the cue per DOF ----------------------------------------
    page.click("#tab-evaluate")
    page.wait_for_selector("#evaluate-chart .scatterlayer .trace")
    n_dofs = len(decoder["dof_names"])
    assert page.locator("#evaluate-chart .scatterlayer .trace").count() >= 3 * n_dofs
    expect(page.locator("#metrics-table tbody tr")).to_have_count(3)
    page.wait_for_selector("#box-chart .boxlayer .trace")
    screenshot(page, "evaluate", docs=True, full_page=True)

    phase("evaluate")
    # -- with a decoder, the page opens on the main screen: Tune beside the live hand ------------
    page.goto(f"{live_server.url}/")  # the cookie from the first visit signs us in
    page.wait_for_selector("body[data-ready='1']")
    expect(page.locator("#view-tune")).to_be_visible()
    expect(page.locator("#hand-dock")).to_be_visible()
    expect(page.locator(".dof-row")).to_have_count(n_dofs)
    viewer_url = api.get("/api/viewer").json()["url"]
    expect(page.locator("#viewer-frame")).to_have_attribute("src", viewer_url)
    assert page.evaluate(UNLABELLED) == [], "controls without a label"
    # The 3D hand renders in software here and slows every frame of the page: switch it off
    # (the dock's switch) while the optimiser runs, on again for the live part.
    phase("main screen")
    page.click("#viewer-toggle")
    expect(page.locator("#viewer-off")).to_be_visible()
    phase("hand off")

    # -- optimise (per DOF) and apply ----------------------------------------------------------
    page.click("#optimise-button")
    expect(page.locator("#optimise-result")).to_be_visible(timeout=60_000)
    phase("optimised")
    page.locator("#optimise-card").scroll_into_view_if_needed()
    screenshot(page, "tune-optimise", docs=True)
    version_before = api.get(f"/api/decoders/{did}/params").json()["version"]
    page.click("#optimise-apply")
    expect(page.locator("#optimise-result")).to_be_hidden()
    history = api.get(f"/api/decoders/{did}/params/history").json()
    assert history[-1]["version"] == version_before + 1
    assert history[-1]["source"] == "optimiser" and history[-1]["changes"]

    phase("optimise applied")
    # -- the frontier: click a point, apply it, it stays highlighted ------------------------------
    page.fill("#frontier-weights", "0.5, 3")  # two weights keep the test short
    page.click("#frontier-button")
    points = page.locator("#frontier-chart .scatterlayer .trace").first.locator(".point")
    expect(points).to_have_count(2, timeout=60_000)
    points.first.scroll_into_view_if_needed()
    box = points.first.bounding_box()
    x, y = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
    page.mouse.move(x, y)
    page.mouse.click(x, y)
    expect(page.locator("#frontier-detail")).to_be_visible()
    expect(page.locator("#frontier-detail-title")).to_contain_text("weight 0.5")
    page.click("#frontier-apply")
    expect(page.locator("#frontier-chart .legendtext", has_text="in use")).to_be_visible()
    last = api.get(f"/api/decoders/{did}/params/history").json()[-1]
    assert last["source"] == "optimiser" and "frontier" in (last["reason"] or "")
    page.locator("#frontier-card").scroll_into_view_if_needed()
    screenshot(page, "tune-frontier", docs=True)

    phase("frontier applied")
    # -- start the simulated participant from the dock --------------------------------------------
    page.evaluate("window.scrollTo(0, 0)")
    page.select_option("#live-source", "simulator")
    page.click("#live-start")
    expect(page.locator("#live-state")).to_contain_text("running", timeout=15_000)
    # The 3D hand on again: it warms up (software WebGL) while the stream is read below.
    page.click("#viewer-toggle")
    expect(page.locator("#viewer-off")).to_be_hidden()

    # Pick the DOF whose positive filter state most often sits where the current parameters
    # give output 0: there a threshold of 0 gives output > 0, so the change must show.
    params0 = api.get(f"/api/decoders/{did}/params").json()
    thresholds0, gains0 = arrays(params0)
    before = ticks(live_server, 1.5)
    assert len(before) > 15, f"live stream: {len(before)} ticks in 1.5 s"
    raw = np.array([t["raw"] for t in before])
    held = (raw > 0.005) & (modify(raw, thresholds0, gains0) == 0) & (gains0[:, 0] > 0)
    counts = held.sum(axis=0)
    d = int(np.argmax(counts))
    name = params0["dofs"][d]["name"]
    assert counts[d] > 0, f"no DOF's filter state sat below its threshold: max {raw.max(0)}"

    phase("live started")
    # The keyboard: three steps right, then Home (-> 0).
    number = page.locator(f"#threshold-{name}-pos-number")
    start = float(number.input_value())
    page.locator(f"#threshold-{name}-pos").focus()
    for _ in range(3):
        page.keyboard.press("ArrowRight")
    expect(number).to_have_value(f"{min(round(start + 0.03, 2), 0.94):.2f}")
    page.keyboard.press("Home")
    expect(number).to_have_value("0.00")
    page.evaluate("window.handtune.settled()")

    def changed():
        p = api.get(f"/api/decoders/{did}/params").json()
        return p if p["dofs"][d]["threshold"]["pos"] == 0.0 else None

    params1 = wait_for(changed, 10, f"{name}.threshold.pos = 0 through the API")
    assert params1["version"] > params0["version"]
    audit = api.get("/api/audit", params={"decoder": did, "since": history[-1]["created"]}).json()
    rows = [r for r in audit if r["path"] == f"{name}.threshold.pos" and r["source"] == "page"]
    assert rows, f"no audit row from the page for {name}.threshold.pos: {audit[-5:]}"
    assert rows[0]["old"] == pytest.approx(start, abs=0.005) and rows[-1]["new"] == 0.0
    assert rows[-1]["version"] == params1["version"]
    expect(page.locator("#tune-version")).to_contain_text(f"version {params1['version']}")

    phase("PATCH + audit checked")
    # The live output now follows the new threshold: output = modify(raw) with the new set,
    # and it moves where the old set held it at 0.
    thresholds1, gains1 = arrays(params1)
    differs = 0
    for _ in range(8):  # the state may sit where both sets agree for a while: look ~8 s
        after = ticks(live_server, 1.0)[3:]  # a fresh stream: every tick is past the change
        raw1 = np.array([t["raw"] for t in after])
        output1 = np.array([t["output"] for t in after])
        # The stream rounds to 6 decimals; the gain (up to ~3) amplifies raw's rounding.
        np.testing.assert_allclose(
            output1[:, d], modify(raw1, thresholds1, gains1)[:, d], atol=2e-5
        )
        old_rule = modify(raw1, thresholds0, gains0)[:, d]
        differs += int(np.sum(np.abs(output1[:, d] - old_rule) > 1e-3))
        if differs:
            break
    assert differs, f"the live output of {name} did not change with its threshold"

    phase("live output checked")
    # -- the hand: the viser canvas renders and moves with the simulated participant -------------
    frame = page.frame_locator("#viewer-frame")
    expect(frame.locator("canvas").first).to_be_visible(timeout=30_000)
    page.wait_for_timeout(500)  # the scene's first frames
    box = page.locator("#viewer-frame").bounding_box()
    shot = screenshot(page, "tune", docs=True)  # the main screen, live
    first = (
        Image.open(shot)
        .convert("RGB")
        .crop(
            (
                round(box["x"]),
                round(box["y"]),
                round(box["x"] + box["width"]),
                round(box["y"] + box["height"]),
            )
        )
    )
    phase("canvas")
    extrema = first.convert("L").getextrema()
    assert extrema[1] - extrema[0] > 40, f"the viewer looks blank (grey levels {extrema})"
    moved = 0.0
    for _ in range(8):  # the participant rests between movements: look for up to ~6 s
        page.wait_for_timeout(750)
        later = frame_image(page).resize(first.size)
        diff = np.asarray(ImageChops.difference(first, later).convert("L"))
        moved = float((diff > 24).mean())
        if moved > 0.002:
            break
    assert moved > 0.002, f"the hand did not move: {moved:.4%} of the viewer's pixels changed"
    page.wait_for_selector("#live-chart .scatterlayer .trace")
    page.click("#viewer-toggle")  # off again: the rest needs no 3D hand
    page.click("#tab-live")

    phase("hand moved")
    # -- the hand-matching task (simulated time: seconds, not minutes) ----------------------------
    page.fill("#task-trials", "1")
    page.fill("#task-duration", "2")
    page.fill("#task-rest", "0.5")
    page.select_option("#task-clock", "virtual")
    page.click("#task-button")
    scores = page.locator("#task-table tbody tr")
    expect(scores).to_have_count(2, timeout=60_000)
    expect(page.locator('#task-table tr[data-condition="kf"]')).to_contain_text("16")
    phase("task scored")
    page.locator("#task-table").scroll_into_view_if_needed()
    screenshot(page, "live", docs=True)

    # -- readable at a clinic monitor's size too -----------------------------------------------
    page.set_viewport_size({"width": 1920, "height": 1080})
    page.click("#tab-tune")
    expect(page.locator(".dof-row").first).to_be_visible()
    screenshot(page, "tune-1920", docs=True)
    page.click("#tab-evaluate")
    page.wait_for_selector("#evaluate-chart .scatterlayer .trace")
    screenshot(page, "evaluate-1920", docs=True)

    phase("1920")
    page.click("#tab-live")
    page.click("#live-stop")
    expect(page.locator("#live-state")).not_to_contain_text("running", timeout=10_000)
    assert page_errors == [], f"uncaught errors in the page: {page_errors}"
    context.close()
