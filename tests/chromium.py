"""Headless Chromium for the tests that render recorded Meshcat pages (marker `browser`)."""

from __future__ import annotations

import subprocess
from pathlib import Path

CHROMIUM = Path("/usr/bin/chromium")


def run_chromium(profile: Path, url: str, *options: str, timeout: float = 120.0) -> str:
    """Run headless Chromium (software WebGL, no network services) on `url` with extra `options`
    (e.g. ``--screenshot=PATH`` or ``--dump-dom``); returns its standard output."""
    command = [
        str(CHROMIUM),
        "--headless",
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
        "--window-size=800,600",
        *options,
        url,
    ]
    return subprocess.run(command, check=True, capture_output=True, text=True, timeout=timeout).stdout
