"""Headless Chromium driven by Playwright, with a log of everything the page did.

Playwright never downloads a browser here: it drives ``$CHROMIUM``, which `tests/run` (the
README's test command) finds or installs, else Debian's /usr/bin/chromium. Shared by the
browser tests: the executable, its flags, ``require_chromium`` (a missing browser fails,
never skips), and ``chromium_page``, a fresh profile with a ``BrowserLog`` attached.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest

CHROMIUM = Path(os.environ.get("CHROMIUM") or "/usr/bin/chromium")
# Without the background-networking flags Chromium keeps trying Google's hosts, which this
# machine's closed network refuses; a fresh user-data dir per run keeps runs independent.
CHROMIUM_FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]


class BrowserLog:
    """Every request's URL, console errors and page errors; ``check`` fails on foreign
    requests (anything but ``origin``, ``data:`` and ``blob:`` URLs of ``origin``) or errors."""

    def __init__(self, origin: str) -> None:
        self.origin = origin
        self.urls: list[str] = []
        #: every request's URL with the URL of the document that asked for it: a page's
        #: last poll can still go out while the browser navigates away from it
        self.asked_by: list[tuple[str, str]] = []
        self.errors: list[str] = []

    def on_request(self, request: Any) -> None:
        self.urls.append(request.url)
        self.asked_by.append((request.url, request.frame.url))

    def on_console(self, message: Any) -> None:
        if message.type == "error":
            self.errors.append(f"console: {message.text}")

    def on_page_error(self, error: Any) -> None:
        self.errors.append(f"page error: {error}")

    @property
    def foreign(self) -> list[str]:
        local = (self.origin + "/", f"blob:{self.origin}/", "data:")
        return [url for url in self.urls if not url.startswith(local)]

    def check(self) -> None:
        assert not self.errors, "errors:\n" + "\n".join(self.errors)
        assert not self.foreign, f"requests beyond {self.origin}: {self.foreign}"


def require_chromium() -> None:
    """Fail (never skip) when the browser is missing, saying how to get one."""
    if not CHROMIUM.exists():
        pytest.fail(
            f"{CHROMIUM} is missing: the browser tests need Chromium (run the tests with "
            "`tests/run`, which finds or installs it, or set CHROMIUM to a Chromium "
            "executable). Not skipped on purpose."
        )


@contextmanager
def chromium_page(origin: str, profile_dir: Path) -> Iterator[tuple[Any, BrowserLog]]:
    """A page of a fresh headless Chromium, logging into a BrowserLog for ``origin``."""
    require_chromium()
    from playwright.sync_api import sync_playwright

    log = BrowserLog(origin)
    with sync_playwright() as playwright:
        context = playwright.chromium.launch_persistent_context(
            profile_dir,
            executable_path=str(CHROMIUM),
            headless=True,
            args=CHROMIUM_FLAGS,
        )
        try:
            page = context.pages[0] if context.pages else context.new_page()
            page.set_default_timeout(60_000)  # software rendering on a shared 2-core host
            page.on("request", log.on_request)
            page.on("console", log.on_console)
            page.on("pageerror", log.on_page_error)
            yield page, log
        finally:
            context.close()
