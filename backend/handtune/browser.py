"""Debian's headless chromium as the browser tests, the study benchmark and the screenshot
script launch it: through Playwright, never ``playwright install`` (no downloads at run time)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

CHROMIUM = Path(os.environ.get("HANDTUNE_CHROMIUM", "/usr/bin/chromium"))
CHROMIUM_ARGS = (
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
    "--disable-quic",
    # WebGL (the viser hand) renders in software in headless Debian chromium.
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
)


def launch_chromium(playwright: Any, **options: Any) -> Any:
    """``playwright.chromium.launch`` of :data:`CHROMIUM`, headless, with :data:`CHROMIUM_ARGS`."""
    return playwright.chromium.launch(
        executable_path=str(CHROMIUM), headless=True, args=list(CHROMIUM_ARGS), **options
    )
