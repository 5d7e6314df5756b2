#!/usr/bin/env bash
# Install Debian's chromium for the browser tests when it is missing (and poppler-utils, whose
# pdftoppm turns the report's PDF pages into images for the report's browser test).
# Playwright drives /usr/bin/chromium; `playwright install` (a browser download) is never used.
# Exits 0 without chromium when it cannot be installed (no root, no apt): the browser tests then
# skip with a message saying so.
set -u
if [ -x /usr/bin/chromium ] && command -v pdftoppm >/dev/null 2>&1; then
    echo "install-chromium: $(/usr/bin/chromium --version 2>/dev/null || echo chromium) already present"
    exit 0
fi
if ! command -v apt-get >/dev/null 2>&1; then
    echo "install-chromium: apt-get not found; browser tests will be skipped" >&2
    exit 0
fi
SUDO=""
if [ "$(id -u)" != "0" ]; then
    if command -v sudo >/dev/null 2>&1 && sudo -n true 2>/dev/null; then
        SUDO="sudo -n"
    else
        echo "install-chromium: not root and no sudo; browser tests will be skipped" >&2
        exit 0
    fi
fi
export DEBIAN_FRONTEND=noninteractive
if $SUDO apt-get update -q >/tmp/install-chromium.log 2>&1 \
    && $SUDO apt-get install -y -q chromium fonts-dejavu-core poppler-utils \
        >>/tmp/install-chromium.log 2>&1; then
    echo "install-chromium: installed $(/usr/bin/chromium --version 2>/dev/null)"
else
    echo "install-chromium: apt-get failed (log in /tmp/install-chromium.log); browser tests will be skipped" >&2
    tail -5 /tmp/install-chromium.log >&2
fi
exit 0
