"""Debian's headless chromium as the browser tests, the study benchmark (bench/study.py) and
the screenshot script (scripts/viser_screenshot.py) launch it: through Playwright, never
``playwright install`` (no downloads at run time).

Test-only: it lives here, not in the ``handtune`` package, because nothing at run time needs a
browser. The two scripts put ``tests/`` on ``sys.path`` to import it; it needs nothing beyond
the standard library (Playwright is passed in).
"""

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
