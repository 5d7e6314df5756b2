"""The dashboard's static files (``handtune.api.vendor``): plotly.js from the installed wheel,
served without a token, and a vendor route that reads no parameters."""

from __future__ import annotations

from pathlib import Path

import httpx
import pytest
from fastapi import FastAPI

from handtune.api import Settings
from handtune.api.server import serve_in_thread
from handtune.api.vendor import frontend_dir, mount_dashboard, plotly_js, vendor_files


def test_plotly_bundle_comes_from_the_installed_wheel():
    bundle = plotly_js()
    assert bundle.name == "plotly.min.js" and bundle.parent.name == "package_data"
    assert bundle.stat().st_size > 1_000_000
    assert bundle.read_bytes()[:200].lstrip().startswith(b"/**")
    assert vendor_files() == {"/vendor/plotly.min.js": bundle}


def test_frontend_dir_holds_the_page(monkeypatch, tmp_path):
    page = frontend_dir() / "index.html"
    text = page.read_text()
    assert '<script src="/vendor/plotly.min.js"' in text
    assert "http://" not in text and "https://" not in text  # nothing from the internet
    monkeypatch.setenv("HANDTUNE_FRONTEND_DIR", str(tmp_path))
    with pytest.raises(FileNotFoundError, match="index.html"):
        frontend_dir()


# XML namespace names are identifiers that look like addresses; nothing is fetched from them.
NAMESPACES = ("http://www.w3.org/2000/svg", "http://www.w3.org/1999/xlink")


def test_no_module_fetches_from_the_internet():
    for path in (frontend_dir() / "js").glob("*.js"):
        text = path.read_text()
        for name in NAMESPACES:
            text = text.replace(name, "")
        assert "http://" not in text and "https://" not in text, path.name


def _served(url: str) -> None:
    bundle = plotly_js().read_bytes()
    with httpx.Client(base_url=url, timeout=30) as client:  # no token
        answer = client.get("/vendor/plotly.min.js")
        assert answer.status_code == 200
        assert answer.headers["content-type"].startswith("text/javascript")
        assert answer.content == bundle
        # The route reads no query parameter: nothing but the bundle comes out of it.
        probe = client.get("/vendor/plotly.min.js", params={"path": str(Path(__file__))})
        assert probe.status_code == 200 and probe.content == bundle
        page = client.get("/")
        assert page.status_code == 200 and "<title>handtune" in page.text
        assert client.get("/api/sessions").status_code == 401


def test_mount_dashboard_routes_take_no_parameters():
    app = FastAPI()
    mount_dashboard(app)
    routes = [r for r in app.routes if getattr(r, "path", None) == "/vendor/plotly.min.js"]
    assert len(routes) == 1
    dependant = routes[0].dependant
    assert not (dependant.query_params or dependant.path_params or dependant.body_params)


def test_the_app_serves_the_dashboard_without_a_token(tmp_path):
    settings = Settings(
        data_dir=tmp_path, port=0, token="t", live=False, job_executor="thread", job_workers=1
    )
    with serve_in_thread(settings) as running:
        _served(running.url)
