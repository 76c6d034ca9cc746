"""End-to-end tests of the browser tool in a real headless Chromium (Playwright).

One server and one page serve the whole module; the tests run in file order and build
on each other: open the page, search, click candidate #2 in the scene, export it,
reject a malformed map, warn about a doubtful scan file, and check that no request left
the machine.
"""

from __future__ import annotations

import math
import re
import time
from collections.abc import Iterator
from pathlib import Path
from urllib.parse import urlparse

import numpy as np
import pytest
import yaml

pytestmark = pytest.mark.e2e

CHROMIUM = Path("/usr/bin/chromium")
if not CHROMIUM.is_file():
    pytest.skip("Debian chromium is not installed at /usr/bin/chromium", allow_module_level=True)
sync_api = pytest.importorskip("playwright.sync_api")

from app.cli import DEMO_MAP, DEMO_SCAN  # noqa: E402
from app.server import GloblocApp, start  # noqa: E402
from app.session import Session  # noqa: E402
from tests.test_app_unit import synthetic_inputs  # noqa: E402

ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync"]
LOCAL_HOSTS = {"127.0.0.1", "localhost"}


def stop(hub: GloblocApp) -> None:
    """Cancel every tab's search and stop the server."""
    for session in list(hub.sessions.values()):
        session.worker.cancel()
    hub.server.stop()


@pytest.fixture(scope="module")
def hub(tmp_path_factory: pytest.TempPathFactory) -> Iterator[GloblocApp]:
    folder = tmp_path_factory.mktemp("e2e")
    if DEMO_MAP.is_file() and DEMO_SCAN.is_file():
        map_path, scan_path = DEMO_MAP, DEMO_SCAN
    else:
        map_path, scan_path = synthetic_inputs(folder)  # before the demo existed
    application = start(map_path, [scan_path], port=0, out=folder / "saved_pose.yaml")
    yield application
    stop(application)


@pytest.fixture(scope="module")
def requests_seen() -> list[str]:
    return []


@pytest.fixture(scope="module")
def page(hub: GloblocApp, requests_seen: list[str]) -> Iterator[object]:
    with sync_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), args=ARGS)
        context = browser.new_context(viewport={"width": 1000, "height": 700},
                                      accept_downloads=True)
        pg = context.new_page()
        pg.on("request", lambda r: requests_seen.append(r.url))
        pg.on("websocket", lambda ws: requests_seen.append(ws.url))
        pg.goto(f"http://127.0.0.1:{hub.server.get_port()}")
        yield pg
        browser.close()


@pytest.fixture(scope="module")
def app(hub: GloblocApp, page) -> Session:
    """The page's tab: its session (state, panels, scene)."""
    return hub.newest()


def _wait(predicate, timeout: float = 20.0, what: str = "condition") -> None:
    t0 = time.monotonic()
    while not predicate():
        if time.monotonic() - t0 > timeout:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(0.05)


def _settle(page, frames: int = 3) -> None:
    """Wait until the canvas has drawn ``frames`` more frames (the latest scene changes).

    Software WebGL on a busy machine draws a frame in 50-500 ms, so this waits for frames
    rather than for a frame rate.
    """
    page.evaluate("""n => new Promise(done => { let k = 0;
        const f = () => (++k >= n) ? done(k) : requestAnimationFrame(f); requestAnimationFrame(f); })""", frames)
    page.wait_for_timeout(100)


def open_folder(page, title: str, exact: bool = False) -> None:
    """Open the folder whose title starts with (or, ``exact``, is) ``title``, if it is closed."""
    headers = page.locator("xpath=//div[contains(@class,'mantine-Paper-root')][*[local-name()='svg']]")
    pattern = re.compile("^" + re.escape(title) + ("$" if exact else ""))
    header = headers.filter(has_text=pattern).first
    header.wait_for(timeout=10000)
    if header.locator("svg.tabler-icon-chevron-down").count():
        header.click()
        header.locator("svg.tabler-icon-chevron-up").wait_for(timeout=5000)


def _client(app: Session):
    _wait(lambda: len(app.server.get_clients()) == 1, what="one connected client")
    return next(iter(app.server.get_clients().values()))


def _project(page, client, xyz: np.ndarray) -> tuple[float, float]:
    """Page pixel of a world point, through the camera the server reports for the client."""
    from viser import transforms as tf

    cam = client.camera
    R_world_camera = tf.SO3(np.asarray(cam.wxyz)).as_matrix()
    p = R_world_camera.T @ (np.asarray(xyz, dtype=float) - np.asarray(cam.position))
    box = page.locator("canvas").first.bounding_box()
    fy = 0.5 * box["height"] / math.tan(cam.fov / 2.0)
    return box["x"] + box["width"] / 2 + fy * p[0] / p[2], box["y"] + box["height"] / 2 + fy * p[1] / p[2]


def project_many(page, client, xyz: np.ndarray) -> np.ndarray:
    """Page pixels ``(n, 2)`` of world points ``(n, 3)``, through the client's camera."""
    from viser import transforms as tf

    cam = client.camera
    R_world_camera = tf.SO3(np.asarray(cam.wxyz)).as_matrix()
    p = (np.asarray(xyz, dtype=float).reshape(-1, 3) - np.asarray(cam.position)) @ R_world_camera
    box = page.locator("canvas").first.bounding_box()  # one round trip for all the points
    fy = 0.5 * box["height"] / math.tan(cam.fov / 2.0)
    return np.column_stack([box["x"] + box["width"] / 2 + fy * p[:, 0] / p[:, 2],
                            box["y"] + box["height"] / 2 + fy * p[:, 1] / p[:, 2]])


def screenshot_rgb(page) -> np.ndarray:
    """The page as an RGB array (what the user sees)."""
    import cv2

    png = page.screenshot()
    return cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)[:, :, ::-1].copy()


def colour_mask(rgb: np.ndarray, colour: tuple[int, int, int], tol: int = 40) -> np.ndarray:
    """Pixels within ``tol`` of ``colour`` in every channel."""
    return np.all(np.abs(rgb.astype(int) - np.array(colour)) <= tol, axis=2)


def panel_left(page) -> float:
    """The x of the control panel's left edge (the scene is drawn left of it)."""
    return float(page.get_by_role("button", name="Run search").bounding_box()["x"]) - 20.0


def in_view(page, locator) -> bool:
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


def panel_scrolled(page) -> float:
    """How far the control panel's scroll area is scrolled (0: not at all)."""
    return float(page.evaluate("""() => Math.max(0, ...[...document.querySelectorAll(
        '.mantine-ScrollArea-viewport')].map(n => n.scrollTop), window.scrollY)"""))


def dismiss_webgl_notice(page, timeout_ms: float = 3000) -> None:
    """Close the "Software WebGL rendering detected" notification, if it comes."""
    notice = page.locator(".mantine-Notification-root", has_text="Software WebGL")
    try:
        notice.wait_for(timeout=timeout_ms)
        notice.locator("button").first.click()
    except sync_api.TimeoutError:
        pass  # a hardware-accelerated browser shows no such notification


wait_until, settle, project, client_of = _wait, _settle, _project, _client


def test_demo_page_opens(app: Session, page) -> None:
    page.get_by_role("button", name="Run search").wait_for(timeout=20000)
    assert page.get_by_text("Map · intel.yaml", exact=False).is_visible()  # set: a closed folder
    assert not page.get_by_text("Show distance field").is_visible()
    assert page.get_by_role("button", name="Export pose").is_visible()
    webgl = page.get_by_text("Software WebGL rendering detected")
    try:
        webgl.wait_for(timeout=3000)
        page.locator(".mantine-Notification-root", has_text="Software WebGL").locator(
            "button").first.click()
    except sync_api.TimeoutError:
        pass  # a hardware-accelerated browser shows no such notification
    assert page.get_by_role("button", name="Share").count() == 0


def test_search_shows_progress_and_candidates(app: Session, page) -> None:
    page.evaluate("""() => { window.__progress = [];
        new MutationObserver(ms => ms.forEach(m => window.__progress.push(
            Number(m.target.getAttribute('aria-valuenow'))))).observe(document.body,
            {attributes: true, attributeFilter: ['aria-valuenow'], subtree: true}); }""")
    run = page.get_by_role("button", name="Run search")
    run.click()
    run.click(force=True)  # a second click while running must not start a second search
    _wait(lambda: bool(app.state.candidates), timeout=40, what="search result")
    page.get_by_text("▶#1").wait_for(timeout=10000)
    assert len(app.state.candidates) >= 2
    # The bar's last step may reach the page after the candidates' list (a busy machine).
    page.wait_for_function("() => document.querySelector('[role=progressbar]')"
                           "?.getAttribute('aria-valuenow') === '100'", timeout=20000)
    seen = page.evaluate("window.__progress")
    assert seen and max(seen) == 100, seen
    assert any(0 < v < 100 for v in seen), f"progress bar never moved in between: {seen}"
    assert page.get_by_role("progressbar").get_attribute("aria-valuenow") == "100"
    assert page.get_by_text("#2", exact=True).count() >= 1


def test_click_candidate_two_in_scene(app: Session, page) -> None:
    client = _client(app)
    x, y, _ = app.state.candidates[1].pose
    others = [np.hypot(c.pose[0] - x, c.pose[1] - y) for c in app.state.candidates if c is not app.state.candidates[1]]
    height = max(4.0, 3.0 * min(others))
    client.camera.position = (x, y - 0.01, height)
    client.camera.look_at = (x, y, 0.0)
    _wait(lambda: np.allclose(client.camera.look_at, (x, y, 0.0), atol=1e-3), what="camera")
    _settle(page)
    u, v = _project(page, client, np.array([x, y, 0.0]))
    page.mouse.click(u, v)
    _wait(lambda: app.state.selected == 1, timeout=10, what="candidate #2 selected")
    page.get_by_text("▶#2").wait_for(timeout=5000)
    assert app.state.last_click is not None
    assert math.hypot(app.state.last_click[0] - x, app.state.last_click[1] - y) < 0.1
    assert page.get_by_role("combobox", name="Candidate").input_value() == "#2"


def test_export_downloads_candidate_two(app: Session, page) -> None:
    with page.expect_download(timeout=30000) as info:
        page.get_by_role("button", name="Export pose").click()
    doc = yaml.safe_load(Path(info.value.path()).read_text())
    x, y, yaw = app.state.candidates[1].pose
    pos, q = doc["pose"]["pose"]["position"], doc["pose"]["pose"]["orientation"]
    assert (pos["x"], pos["y"]) == (x, y)
    assert math.isclose(2 * math.atan2(q["z"], q["w"]), yaw, abs_tol=1e-12)
    assert doc["header"]["frame_id"] == "map"
    assert len(doc["pose"]["covariance"]) == 36
    assert app.export_panel.out is not None and yaml.safe_load(app.export_panel.out.read_text()) == doc
    open_folder(page, "Details: ros2 command")
    page.locator("code:visible, pre:visible", has_text="ros2 topic pub --once /initialpose").first.wait_for()
    assert page.get_by_text("set_initial_pose", exact=False).count() >= 1


def test_malformed_map_upload_is_reported(app: Session, page) -> None:
    grid_before = app.state.grid
    bad = b"image: map.pgm\nresolution: 0.05\norigin: [1.0, 2.0]\nnegate: 0\n"
    open_folder(page, "Map · ")
    with page.expect_file_chooser() as chooser:
        page.get_by_role("button", name="Upload map YAML").click()
    chooser.value.set_files(files=[{"name": "bad.yaml", "mimeType": "text/yaml", "buffer": bad}])
    page.get_by_text("Map YAML rejected", exact=True).wait_for(timeout=10000)
    assert page.get_by_text("'origin' must be a list", exact=False).count() >= 1
    assert app.state.grid is grid_before
    # The page keeps working with what it had: choose candidate #1 in the list.
    page.get_by_role("combobox", name="Candidate").click()
    page.get_by_role("option", name="#1", exact=True).click()
    _wait(lambda: app.state.selected == 0, timeout=10, what="candidate #1 selected from the list")
    page.get_by_text("▶#1").wait_for(timeout=5000)


def test_doubtful_scan_upload_shows_its_warning(app: Session, page) -> None:
    ranges = ", ".join(["2.0"] * 100)  # angle_max implies 301 beams
    odd = (f"header:\n  frame_id: laser\nangle_min: -1.5\nangle_max: 1.5\nangle_increment: 0.01\n"
           f"range_min: 0.1\nrange_max: 10.0\nranges: [{ranges}]\n---\n").encode()
    open_folder(page, "Scans · ")
    with page.expect_file_chooser() as chooser:
        page.get_by_role("button", name="Upload scans").click()
    chooser.value.set_files(files=[{"name": "odd_scan.yaml", "mimeType": "text/yaml", "buffer": odd}])
    page.get_by_text("Scan warning", exact=True).wait_for(timeout=10000)
    warning = page.locator(".mantine-Notification-root", has_text="Scan warning")
    assert "odd_scan.yaml: 1 documents (first: 1) have a ranges length that does not match" in (
        warning.first.inner_text())
    assert page.get_by_text("Scans loaded").count() >= 1
    assert app.state.scan_name == "odd_scan.yaml" and len(app.state.scans) == 1
    assert app.state.scan_warnings and "ranges length" in app.state.scan_warnings[0]


def test_no_request_left_the_machine(requests_seen: list[str]) -> None:
    assert requests_seen
    remote = [u for u in requests_seen
              if urlparse(u).scheme not in ("data", "blob") and urlparse(u).hostname not in LOCAL_HOSTS]
    assert not remote, remote
