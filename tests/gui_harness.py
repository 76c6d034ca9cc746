"""What every browser test shares: Debian's Chromium, the server and page fixtures, and the
helpers that read what the user sees (pixels of the canvas, elements in the viewport).

Importing this module skips the importing test module when Chromium or Playwright is
missing (a module-level skip), so that a clone without them still runs everything else.

The fixtures ``hub`` (the demo served), ``context`` (a browser window), ``page`` (a tab
with **Run search** up) and ``app`` (that tab's session) are in ``tests/conftest.py``,
built from the helpers here; a test module defines its own where it needs another, and
sets ``VIEWPORT = (w, h)`` for another window size than 1366 x 768.
"""

from __future__ import annotations

import contextlib
import math
import re
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tests.wait import wait_until

CHROMIUM = Path("/usr/bin/chromium")
if not CHROMIUM.is_file():
    pytest.skip("Debian chromium is not installed at /usr/bin/chromium", allow_module_level=True)
sync_api = pytest.importorskip("playwright.sync_api")

from app.cli import DEMO_MAP, DEMO_SCAN  # noqa: E402
from app.server import GloblocApp, start  # noqa: E402
from app.session import Session  # noqa: E402

#: The flags the brief asks for (never `playwright install`), and no QUIC.
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync"]
VIEWPORT = (1366, 768)


def demo_present() -> bool:
    """Whether the bundled demo map and scan are in the checkout."""
    return DEMO_MAP.is_file() and DEMO_SCAN.is_file()


# ---------------------------------------------------------------------- server and browser
def stop(hub: GloblocApp) -> None:
    """Cancel every tab's search and stop the server."""
    for session in list(hub.sessions.values()):
        session.worker.cancel()
    hub.server.stop()


@contextlib.contextmanager
def serving(map_path: Path = DEMO_MAP, scans: Sequence[Path] = (DEMO_SCAN,), **options: Any) -> Iterator[GloblocApp]:
    """The browser tool on ``map_path`` and ``scans`` (the demo by default), on a free port."""
    hub = start(map_path, list(scans), port=0, **options)
    try:
        yield hub
    finally:
        stop(hub)


@contextlib.contextmanager
def browser_window(size: tuple[int, int] = VIEWPORT) -> Iterator[Any]:
    """A browser context (one window) of ``size`` that accepts downloads."""
    with sync_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), args=ARGS)
        try:
            ctx = browser.new_context(viewport={"width": size[0], "height": size[1]}, accept_downloads=True)
            yield ctx
            ctx.close()
        finally:
            browser.close()


def open_page(hub: GloblocApp, context: Any, ready: bool = True) -> Any:
    """A new tab on the tool; with ``ready``, once its **Run search** is up."""
    page = context.new_page()
    page.goto(f"http://127.0.0.1:{hub.server.get_port()}")
    if ready:
        page.get_by_role("button", name="Run search").wait_for(timeout=30000)
    return page


def open_tab(hub: GloblocApp, context: Any) -> tuple[Any, Session]:
    """A new tab on the tool, and its session once the page is up."""
    before = set(hub.sessions)
    page = open_page(hub, context)
    wait_until(lambda: set(hub.sessions) - before, what="the new tab's session")
    (tab,) = set(hub.sessions) - before
    return page, hub.sessions[tab]


def page_client(app: Session, first: bool = False) -> Any:
    """The viser client of the newest page (``first``: the oldest), once it reported its camera."""
    wait_until(lambda: bool(app.server.get_clients()), what="a connected client")
    pick = min if first else max
    client = pick(app.server.get_clients().values(), key=lambda c: c.client_id)
    wait_until(lambda: client.camera.update_timestamp > 0, what="the page's camera")
    return client


# ---------------------------------------------------------------------- what the page shows
def settle(page: Any, frames: int = 3) -> None:
    """Wait until the canvas has drawn ``frames`` more frames (the latest scene changes).

    Software WebGL on a busy machine draws a frame in 50-500 ms, so this waits for frames
    rather than for a frame rate, or for a time: two frames more than asked, so that what
    the last of them drew has reached the screen (no fixed sleep, issue 20).
    """
    page.evaluate("""n => new Promise(done => { let k = 0;
        const f = () => (++k >= n) ? done(k) : requestAnimationFrame(f); requestAnimationFrame(f); })""", frames + 2)


def open_folder(page: Any, title: str, exact: bool = False) -> None:
    """Open the folder whose title starts with (or, ``exact``, is) ``title``, if it is closed."""
    headers = page.locator("xpath=//div[contains(@class,'mantine-Paper-root')][*[local-name()='svg']]")
    pattern = re.compile("^" + re.escape(title) + ("$" if exact else ""))
    header = headers.filter(has_text=pattern).first
    header.wait_for(timeout=10000)
    if header.locator("svg.tabler-icon-chevron-down").count():
        header.click()
        header.locator("svg.tabler-icon-chevron-up").wait_for(timeout=5000)


def close_notices(page: Any) -> None:
    """Close every notification on the page (they sit over the scene's top-left)."""
    buttons = page.locator(".mantine-Notification-root button")
    for _ in range(buttons.count()):
        try:
            buttons.first.click(timeout=2000)
        except sync_api.Error:
            break


def dismiss_webgl_notice(page: Any, timeout_ms: float = 3000) -> None:
    """Close the "Software WebGL rendering detected" notification, if it comes."""
    notice = page.locator(".mantine-Notification-root", has_text="Software WebGL")
    try:
        notice.wait_for(timeout=timeout_ms)
        notice.locator("button").first.click()
    except sync_api.TimeoutError:
        pass  # a hardware-accelerated browser shows no such notification


def project_many(page: Any, client: Any, xyz: np.ndarray) -> np.ndarray:
    """Page pixels ``(n, 2)`` of world points ``(n, 3)``, through the client's camera."""
    from viser import transforms as tf

    cam = client.camera
    R_world_camera = tf.SO3(np.asarray(cam.wxyz)).as_matrix()
    p = (np.asarray(xyz, dtype=float).reshape(-1, 3) - np.asarray(cam.position)) @ R_world_camera
    box = page.locator("canvas").first.bounding_box()  # one round trip for all the points
    fy = 0.5 * box["height"] / math.tan(cam.fov / 2.0)
    return np.column_stack([box["x"] + box["width"] / 2 + fy * p[:, 0] / p[:, 2],
                            box["y"] + box["height"] / 2 + fy * p[:, 1] / p[:, 2]])


def screenshot_rgb(page: Any) -> np.ndarray:
    """The page as an RGB array (what the user sees)."""
    import cv2

    png = page.screenshot()
    return cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)[:, :, ::-1].copy()


def colour_mask(rgb: np.ndarray, colour: tuple[int, int, int], tol: int = 40) -> np.ndarray:
    """Pixels within ``tol`` of ``colour`` in every channel."""
    return np.all(np.abs(rgb.astype(int) - np.array(colour)) <= tol, axis=2)


def fit_colour_near(rgb: np.ndarray, uv: np.ndarray, classes: np.ndarray, radius: int = 3) -> float:
    """Share of the projected points ``uv`` drawn in the colour of their fit class nearby."""
    from app import verdicts

    hits = 0
    colours = verdicts.fit_colours(classes)
    masks = {tuple(c): colour_mask(rgb, tuple(int(v) for v in c)) for c in np.unique(colours, axis=0)}
    for (u, v), c in zip(np.round(uv).astype(int), colours, strict=True):
        window = masks[tuple(c)][max(v - radius, 0): v + radius + 1, max(u - radius, 0): u + radius + 1]
        hits += bool(window.any())
    return hits / max(len(uv), 1)


def panel_left(page: Any) -> float:
    """The x of the control panel's left edge (the scene is drawn left of it)."""
    return float(page.get_by_role("button", name="Run search").bounding_box()["x"]) - 20.0


def in_view(page: Any, locator: Any) -> bool:
    """Whether the element is inside the window and inside the panel's visible scroll area."""
    return bool(locator.evaluate("""e => { const r = e.getBoundingClientRect();
        if (r.width === 0 || r.top < 0 || r.bottom > innerHeight || r.left < 0 || r.right > innerWidth) return false;
        for (let n = e.parentElement; n; n = n.parentElement) {
            const s = getComputedStyle(n);
            if (/(auto|scroll|hidden)/.test(s.overflowY) && n.clientHeight < n.scrollHeight) {
                const b = n.getBoundingClientRect();
                if (r.top < b.top || r.bottom > b.bottom) return false;
            }
        }
        return true; }"""))


def panel_scrolled(page: Any) -> float:
    """How far the control panel's scroll area is scrolled (0: not at all)."""
    return float(page.evaluate("""() => Math.max(0, ...[...document.querySelectorAll(
        '.mantine-ScrollArea-viewport')].map(n => n.scrollTop), window.scrollY)"""))
