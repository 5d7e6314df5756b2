"""Each role is offered only what it may do (issue 27, item 2): an administrator, a clinician
and a viewer each walk every view of the page while the hand is driven, and no control the
page offers is refused for lack of permission (403). What a role may not do is read from
``GET /api/auth/me`` (``refused``); such a control is not shown, or shown read-only with the
reason (the Tune rows, the live bar). The viewer also presses every button it is offered and
flips every switch, and not one request comes back 403. Screenshots: roles-<role>-tune and
roles-<role>-sessions."""

from __future__ import annotations

from contextlib import contextmanager

import pytest

from browser_support import (  # noqa: F401 - fixtures
    VIEWPORT,
    api,
    browser,
    ensure_decoder,
    live_server,
    screenshot,
    start_live,
    stop_live,
)

pytestmark = [pytest.mark.browser, pytest.mark.shared_server]

playwright_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed")
expect = playwright_api.expect

VIEWS = ("sessions", "signals", "record", "train", "tune", "evaluate", "live", "report")
PASSWORD = "a long pass 27"
# Pressed by the viewer's walk: everything offered but these (they leave the page or open the
# print dialog; none calls a route that needs a role).
NOT_PRESSED = {"sign-out", "password-open", "report-print"}

# Every control offered in a view: what is visible and can be used, in the view, the dock, the
# banners. Each is reported with the route it calls (its own data-action or its container's);
# a chart's zoom buttons are left out.
OFFERED = """(view) => {
  const where = [document.getElementById(`view-${view}`), document.getElementById("hand-dock"),
                 document.getElementById("driving")].filter(Boolean);
  const out = [];
  for (const el of document.querySelectorAll("[data-walk]")) delete el.dataset.walk;
  for (const root of where) {
    for (const el of root.querySelectorAll("button, input, select, textarea, a.button")) {
      const box = el.getBoundingClientRect();
      const shown = box.width > 0 && box.height > 0 && getComputedStyle(el).visibility !== "hidden";
      if (!shown || el.disabled || el.closest("[inert]")) continue;
      if (el.closest(".modebar")) continue; // a chart's own zoom and pan: nothing to refuse
      const owner = el.closest("[data-action]");
      el.dataset.walk = String(out.length);
      out.push({ walk: el.dataset.walk, id: el.id, tag: el.tagName, type: el.type || "", text: (el.textContent || el.getAttribute("aria-label") || "").trim().slice(0, 60),
                 action: owner ? owner.dataset.action : null, term: el.matches("button.info[data-term]"),
                 local: el.dataset.local !== undefined });
    }
  }
  return out;
}"""


def _sign_in(page, url: str, username: str) -> None:
    page.goto(f"{url}/")
    page.wait_for_selector("body[data-ready='1']")
    page.fill("#signin-username", username)
    page.fill("#signin-password", PASSWORD)
    page.click("#signin-button")
    page.wait_for_selector("body[data-ready='1'][data-signed-in='1']")


@contextmanager
def _as(browser, server, username: str | None):  # noqa: F811
    """A page signed in as ``username`` (None: the administrator's token), with every 403 the
    server answered it and every uncaught page error."""
    context = browser.new_context(viewport=VIEWPORT)
    refused: list[str] = []
    errors: list[str] = []
    try:
        page = context.new_page()
        page.set_default_timeout(30_000)
        page.on("pageerror", lambda err: errors.append(str(err)))
        page.on("response", lambda r: refused.append(f"{r.request.method} {r.url}")
                if r.status == 403 else None)
        if username is None:
            page.goto(f"{server.url}/?token={server.token}")
            page.wait_for_selector("body[data-ready='1'][data-signed-in='1']")
        else:
            _sign_in(page, server.url, username)
        yield page, refused, errors
    finally:
        context.close()


def _open(page, view: str) -> None:
    page.click(f"#tab-{view}")
    expect(page.locator(f"#view-{view}")).to_be_visible()
    page.wait_for_function("() => !document.querySelector('dialog[open]')")


def _press_everything(page, view: str) -> int:
    """Press every button and flip every switch the view offers (a dialog it opens is
    cancelled); back to the view when one leads elsewhere. Returns how many were used."""
    used = 0
    for i in range(200):
        offered = [c for c in page.evaluate(OFFERED, view)
                   if c["id"] not in NOT_PRESSED and not c["term"]
                   and (c["tag"] == "BUTTON" or c["type"] in ("checkbox", "radio"))]
        if i >= len(offered):
            break
        control = page.locator(f'[data-walk="{offered[i]["walk"]}"]')
        if not control.is_visible():  # hidden by what the previous press changed: not offered
            continue
        control.click()
        used += 1
        if page.locator("dialog[open]").count():
            page.keyboard.press("Escape")
        if not page.locator(f"#view-{view}").is_visible():
            _open(page, view)
    return used


@pytest.mark.parametrize("role", ["admin", "clinician", "viewer"])
def test_no_control_offered_is_refused(browser, live_server, api, role):  # noqa: F811
    decoder = ensure_decoder(api)
    for name, account_role in (("vera", "viewer"), ("cleo", "clinician")):
        if not any(u["username"] == name for u in api.get("/api/users").json()):
            r = api.post("/api/users", json={"username": name, "role": account_role,
                                             "password": PASSWORD})
            assert r.status_code == 201, r.text
    stop_live(api)
    start_live(api, decoder["id"])  # the hand is driven: "Stop the hand" is at stake
    username = {"admin": None, "clinician": "cleo", "viewer": "vera"}[role]
    try:
        with _as(browser, live_server, username) as (page, refused, errors):
            me = page.evaluate("() => fetch('/api/auth/me').then((r) => r.json())")
            assert me["role"] == role
            assert bool(me["refused"]) == (role != "admin")
            if role != "admin":
                assert me["refused"]["POST /api/audit/acknowledge"] == "admin"
            expect(page.locator("#driving")).to_be_visible(timeout=30_000)
            # the live bar says what the banner says: one poll feeds both (the loop was started
            # through the API, so only the poll can tell the page)
            expect(page.locator("#live-state")).to_contain_text("running", timeout=10_000)
            used = 0
            for view in VIEWS:
                _open(page, view)
                if view == "tune":
                    page.wait_for_selector("#dof-rows input[type=range]")
                if view == "sessions":
                    page.wait_for_selector("#sessions-table tbody tr")
                offered = page.evaluate(OFFERED, view)
                # A "?" explanation or the 3D hand's switch (data-local) is the page's own.
                wrong = [c for c in offered if c["action"] in me["refused"]
                         and not c["term"] and not c["local"]]
                assert not wrong, f"{role} is offered what it may not do in {view}: {wrong}"
                if view in ("tune", "sessions"):
                    page.evaluate("() => window.scrollTo(0, 0)")
                    screenshot(page, f"roles-{role}-{view}")
                if role == "viewer":
                    used += _press_everything(page, view)
            assert refused == [], f"{role}: the page was answered 403 for {refused}"
            assert errors == [], errors

            stop = page.locator("#driving-stop")
            deletes = page.locator("#sessions-table button.danger")
            _open(page, "sessions")
            if role == "viewer":
                assert used > 10  # the walk pressed what a viewer is offered
                expect(stop).to_be_hidden()
                assert deletes.count() > 0  # in the table, not offered
                assert not any(deletes.nth(i).is_visible() for i in range(deletes.count()))
                _open(page, "tune")
                rows = page.locator("#dof-rows input")
                assert rows.count() > 10
                assert all(rows.nth(i).is_disabled() for i in range(rows.count()))
                picks = page.locator("#dof-rows select")  # the output stages' DOF pickers
                assert all(picks.nth(i).is_disabled() for i in range(picks.count()))
                expect(page.locator("#dof-rows-refused")).to_contain_text(
                    "needs the role \u201cclinician\u201d; you are signed in as vera, a viewer")
                assert "needs the role" in (rows.first.get_attribute("title") or "")
                expect(page.locator("#live-form-refused")).to_be_visible()
            else:
                expect(stop).to_be_visible()
                expect(deletes.first).to_be_visible()
                _open(page, "tune")
                expect(page.locator("#dof-rows input[type=range]").first).to_be_enabled()
                expect(page.locator("#dof-rows-refused")).to_have_count(0)
    finally:
        stop_live(api)
