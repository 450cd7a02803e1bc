"""Debian's Chromium, headless, as the lab's browser checks launch it (tests, benchmarks).

Never `playwright install` here: it downloads a browser of its own, which this project does
not do. The flags keep Chromium from calling home (the machine has no network beyond the
registries) and let it reach the lab on loopback only.
"""

from __future__ import annotations

import shutil

from fltve_lab.errors import FltveError

CHROMIUM = "/usr/bin/chromium"

CHROMIUM_ARGS: tuple[str, ...] = (
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
    # Only the lab is reached: any other name (Chromium's own calls home) resolves to nothing.
    "--host-resolver-rules=MAP * ~NOTFOUND, EXCLUDE 127.0.0.1, EXCLUDE localhost",
)


def launch_chromium(playwright):
    """Launch headless Chromium through a Playwright instance (``sync_playwright()``).

    Raises:
        FltveError: Debian's chromium is not installed (the message says how to install it).
    """
    if shutil.which(CHROMIUM) is None:
        raise FltveError(f"{CHROMIUM} is not installed: apt-get install chromium (never `playwright install`)")
    return playwright.chromium.launch(executable_path=CHROMIUM, headless=True, args=list(CHROMIUM_ARGS))
