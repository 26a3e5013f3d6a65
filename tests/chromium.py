"""Headless Chromium driven through WebDriver (chromedriver) for the tests that load recorded Meshcat pages
(marker `browser`).

The tests wait on a condition in the page, not on Chromium's virtual-time budget: with
``--virtual-time-budget`` the one-shot ``--screenshot``/``--dump-dom`` modes of Chromium 150 hang now and
then on a page that animates forever (measured: one run in three or four never exits)."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

CHROMIUM = Path("/usr/bin/chromium")
CHROMEDRIVER = Path("/usr/bin/chromedriver")
WINDOW = (800, 600)


def require_chromium() -> None:
    """Skip the calling test where Debian's chromium or its driver is absent."""
    for path in (CHROMIUM, CHROMEDRIVER):
        if not path.exists():
            pytest.skip(f"{path} is absent: cannot load the recorded page (install Debian's chromium-driver)")


@contextmanager
def headless_chromium(profile: Path, page_load_timeout: float = 120.0) -> Iterator:
    """A headless Chromium (software WebGL, no network services, its own profile folder) under WebDriver."""
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = str(CHROMIUM)
    for flag in (
        "--headless=new",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        f"--user-data-dir={profile}",
        "--enable-unsafe-swiftshader",
        "--use-angle=swiftshader",
        f"--window-size={WINDOW[0]},{WINDOW[1]}",
    ):
        options.add_argument(flag)
    driver = webdriver.Chrome(service=Service(str(CHROMEDRIVER)), options=options)
    try:
        driver.set_page_load_timeout(page_load_timeout)
        yield driver
    finally:
        driver.quit()


def wait_for(check: Callable[[], object], timeout: float, what: str, poll: float = 0.25):
    """Call `check` until it returns something other than None and return that; fail naming `what` after
    `timeout` s."""
    deadline = time.monotonic() + timeout
    while True:
        value = check()
        if value is not None:
            return value
        if time.monotonic() > deadline:
            pytest.fail(f"after {timeout:.0f} s: {what}")
        time.sleep(poll)
