"""The decoder card lists the signed exports made (which version went home, when, by whom)
and downloads a new one that the runtime accepts (issue 29 §3)."""

from __future__ import annotations

import pytest

from browser_support import (  # noqa: F401 - fixtures
    api,
    browser,
    ensure_decoder,
    live_server,
    open_dashboard,
    screenshot,
)
from handtune.runtime import read_unit
from handtune.runtime.ed25519 import public_keys_from_pem

pytestmark = [pytest.mark.browser, pytest.mark.shared_server]

playwright_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed")
expect = playwright_api.expect


def test_decoder_card_lists_and_downloads_signed_exports(browser, live_server, api, tmp_path):  # noqa: F811
    decoder = ensure_decoder(api)
    version = api.get(f"/api/decoders/{decoder['id']}/params").json()["version"]
    before = len(api.get(f"/api/decoders/{decoder['id']}/exports").json())
    r = api.get(f"/api/decoders/{decoder['id']}/export", params={"version": version})
    assert r.status_code == 200, r.text
    with open_dashboard(browser, live_server) as dashboard:
        page = dashboard.page
        page.select_option("#decoder-select", decoder["id"])
        page.click("#tab-train")
        items = page.locator("#decoder-exports-list li")
        expect(items).to_have_count(before + 1)
        expect(items.first).to_contain_text(f"v{version}")
        expect(items.first).to_contain_text("by admin")
        link = page.locator("#decoder-unit")
        expect(link).to_have_text(f"Export v{version} signed for home")
        with page.expect_download() as download:
            link.click()
        path = tmp_path / "unit.json"
        download.value.save_as(path)
        keys = public_keys_from_pem(api.get("/api/keys", params={"format": "pem"}).text)
        content = read_unit(path.read_bytes(), keys)
        assert content["decoder"]["id"] == decoder["id"]
        assert content["parameters"]["version"] == version
        expect(items).to_have_count(before + 2)  # the page's own export, now listed
        screenshot(page.locator("#train-result"), "decoder-exports")
        dashboard.check_no_errors()
