"""Debian's Chromium, headless, driven by Playwright (which brings no browser of its own here):
the browser tests' and the screenshot scripts' one way to start it."""

from __future__ import annotations

import contextlib
import shutil
from collections.abc import Iterator, Sequence

from playwright.sync_api import Browser, sync_playwright

#: Debian's package (tests/apt-packages.txt, installed by scripts/setup-system).
CHROMIUM = "/usr/bin/chromium"
#: Headless on a machine with no display and no way out: no GPU, and none of the background
#: connections (updates, sync, QUIC probes) that a closed network refuses at every start.
FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
)


@contextlib.contextmanager
def chromium(args: Sequence[str] = ()) -> Iterator[Browser]:
    """Chromium with :data:`FLAGS` and ``args``, in a new empty profile of its own; a missing
    browser fails (it is part of the suite's setup, never a reason to skip)."""
    executable = shutil.which(CHROMIUM)
    assert executable is not None, f"{CHROMIUM} is missing: run scripts/setup-system as root"
    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(
            executable_path=executable, args=[*FLAGS, *args], headless=True
        )
        try:
            yield browser
        finally:
            browser.close()
