"""Driving the viewer's page in a real browser: Debian's headless Chromium through Playwright's Python package.

Shared by ``tests/test_viz_browser.py`` and ``scripts/screenshots.py``. Playwright never downloads a browser here: it
drives the system's ``/usr/bin/chromium`` with a fresh profile.
"""

from __future__ import annotations

import contextlib
import io
import os
import shutil
import tempfile
import time

import numpy as np

CHROMIUM = "/usr/bin/chromium"
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync"]
# viser's notice that WebGL runs in software (SwiftShader: there is no GPU) covers part of the page.
_HIDE_NOTICES = ".mantine-Notifications-root, .mantine-Notification-root { display: none !important; }"


def browser_missing() -> str | None:
    """Why no browser test can run here (None: it can)."""
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        return "Playwright's Python package is not installed (pip install playwright, the 'test' extra)"
    if not (os.path.isfile(CHROMIUM) and os.access(CHROMIUM, os.X_OK)):
        return f"no Chromium at {CHROMIUM} (apt-get install chromium; .ci/run installs it)"
    return None


@contextlib.contextmanager
def open_page(url: str, *, width: int = 1280, height: int = 800, timeout: float = 120.0):
    """A Chromium page on ``url`` once viser's client has connected and drawn its canvas."""
    from playwright.sync_api import sync_playwright

    profile = tempfile.mkdtemp(prefix="torchik-chromium-")
    try:
        with sync_playwright() as pw:
            context = pw.chromium.launch_persistent_context(
                profile, executable_path=CHROMIUM, headless=True, args=ARGS,
                viewport={"width": width, "height": height})
            try:
                page = context.pages[0] if context.pages else context.new_page()
                page.set_default_timeout(timeout * 1000)
                page.goto(url)
                page.wait_for_selector("canvas")
                page.get_by_text("Connected").first.wait_for()
                page.add_style_tag(content=_HIDE_NOTICES)
                yield page
            finally:
                context.close()
    finally:
        shutil.rmtree(profile, ignore_errors=True)


def settle(page, seconds: float = 2.0) -> None:
    """Let the page draw what the server last sent (software WebGL is slow)."""
    page.wait_for_timeout(seconds * 1000)


def canvas_png(page) -> bytes:
    """A PNG of the 3-D canvas alone."""
    return page.locator("canvas").first.screenshot()


def drawn_fraction(png: bytes) -> float:
    """The share of the image's pixels that differ from its most common colour (the background)."""
    import matplotlib.image

    rgb = (matplotlib.image.imread(io.BytesIO(png), format="png")[..., :3] * 255).round().astype(np.int64)
    flat = rgb.reshape(-1, 3)
    keys = flat[:, 0] * 65536 + flat[:, 1] * 256 + flat[:, 2]
    values, counts = np.unique(keys, return_counts=True)
    return float(1.0 - counts.max() / len(keys))


def wait_for_text(page, text: str, timeout: float = 60.0) -> bool:
    """Whether ``text`` appears in the page within ``timeout`` seconds."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if text in page.inner_text("body"):
            return True
        page.wait_for_timeout(250)
    return False
