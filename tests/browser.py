"""Headless Chromium (Debian's package) driven by Playwright, for the viewer tests."""

from __future__ import annotations

import os
import shutil
import time

import numpy as np
import pytest

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--use-gl=swiftshader",
    "--enable-unsafe-swiftshader",
]


def require_browser():
    """Skip (with the reason) when there is no browser or no Playwright; under CI (CI set),
    fail instead: .ci/run installs both, so a missing one there is a broken install, not a
    reason to report the viewer as tested."""
    missing = None
    if CHROMIUM is None:
        missing = "no chromium on PATH: apt-get install -y chromium (.ci/run does)"
    else:
        try:
            import playwright.sync_api  # noqa: F401
        except ImportError:
            missing = "playwright is not installed: pip install -e '.[test]'"
    if missing and os.environ.get("CI"):
        pytest.fail(f"CI must run the browser tests: {missing}")
    if missing:
        pytest.skip(missing)


def screenshots(url: str, times: list[float], path_prefix) -> list[np.ndarray]:
    """Load ``url`` in a fresh headless Chromium; screenshot at each time (s after load)."""
    from PIL import Image
    from playwright.sync_api import sync_playwright

    shots = []
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=FLAGS)
        try:
            page = browser.new_page(viewport={"width": 960, "height": 640})
            page.goto(url)
            t0 = time.monotonic()
            for i, t in enumerate(times):
                time.sleep(max(0.0, t0 + t - time.monotonic()))
                path = f"{path_prefix}_{i}.png"
                page.screenshot(path=path)
                shots.append(np.asarray(Image.open(path).convert("RGB"), dtype=np.int16))
        finally:
            browser.close()
    return shots


def foreground_pixels(image: np.ndarray) -> int:
    """Pixels that differ clearly from the background gradient (the rig's parts)."""
    background = np.median(image, axis=1, keepdims=True)  # per-row gradient colour
    return int((np.abs(image - background).sum(axis=2) > 60).sum())
