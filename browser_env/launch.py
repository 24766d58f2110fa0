"""Start Debian's Chromium under Playwright, offline, by executable path.

Playwright's own browser download (``playwright install``) needs the internet, which our machines
do not have; the Debian package ``chromium`` is used instead. ``launch()`` (not a persistent
context) gives every browser a fresh temporary profile directory that Playwright deletes on close,
which is the fresh ``--user-data-dir`` we want (Playwright refuses that flag in ``args``).
"""

from __future__ import annotations

import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path

from playwright.sync_api import Browser, Playwright, sync_playwright

DEFAULT_CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ENV = "WEBSYNTH_CHROMIUM"
# ../shared/reference/serving-and-jobs-stack.md section 6, plus --no-sandbox (we run as root) and
# --disable-dev-shm-usage (containers give /dev/shm 64 MB by default). Autofill asks Google's server
# about every form a page shows, through the context's network, where the allowlist's proxy refuses
# (and counts) it; a data: server URL keeps the form queries inside the browser. (Disabling the
# feature would need a second --disable-features, which replaces Playwright's own list.)
CHROMIUM_ARGS = (
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--disable-dev-shm-usage",
    "--autofill-server-url=data:,",
)


class ChromiumNotFoundError(RuntimeError):
    """No Chromium executable where we looked; the message says how to install one."""


def find_chromium(path: str | None = None) -> str:
    """The Chromium to run: ``path``, else ``$WEBSYNTH_CHROMIUM``, else ``/usr/bin/chromium``."""
    candidate = path or os.environ.get(CHROMIUM_ENV) or DEFAULT_CHROMIUM
    resolved = shutil.which(candidate) if not Path(candidate).is_absolute() else candidate
    if not resolved or not os.access(resolved, os.X_OK):
        raise ChromiumNotFoundError(
            f"Chromium not found at {candidate!r}: install Debian's package (apt-get install -y chromium) "
            f"or point {CHROMIUM_ENV} at a Chromium executable; never run `playwright install` (offline)"
        )
    return resolved


@dataclass
class RunningBrowser:
    """A Playwright driver and the Chromium it launched; ``close()`` ends both."""

    playwright: Playwright
    browser: Browser
    executable: str
    _closed: bool = field(default=False, repr=False)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            self.browser.close()
        finally:
            self.playwright.stop()

    def __enter__(self) -> RunningBrowser:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def launch_chromium(
    executable: str | None = None, *, headless: bool = True, extra_args: tuple[str, ...] = ()
) -> RunningBrowser:
    """Launch Chromium headless with the offline flags (Playwright's sync API).

    The sync API cannot run inside a running asyncio loop; async code should call the environment
    from a worker thread (``asyncio.to_thread``).
    """
    path = find_chromium(executable)
    playwright = sync_playwright().start()
    try:
        browser = playwright.chromium.launch(
            executable_path=path, headless=headless, args=[*CHROMIUM_ARGS, *extra_args]
        )
    except Exception:
        playwright.stop()
        raise
    return RunningBrowser(playwright=playwright, browser=browser, executable=path)
