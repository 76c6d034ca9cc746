"""End-to-end tests of the browser tool in a real headless Chromium (Playwright).

One server and one page serve the whole module; the tests run in file order and build
on each other: open the page, search, click candidate #2 in the scene, export it,
reject a malformed map, warn about a doubtful scan file, and check that no request left
the machine.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from pathlib import Path
from urllib.parse import urlparse

import numpy as np
import pytest
import yaml

from tests.gui_harness import (
    browser_window,
    demo_present,
    dismiss_webgl_notice,
    open_folder,
    page_client,
    project_many,
    serving,
    settle,
)
from tests.wait import wait_until

pytestmark = pytest.mark.e2e

from app.cli import DEMO_MAP, DEMO_SCAN  # noqa: E402
from app.server import GloblocApp  # noqa: E402
from app.session import Session  # noqa: E402
from tests.test_app_unit import synthetic_inputs  # noqa: E402

LOCAL_HOSTS = {"127.0.0.1", "localhost"}
VIEWPORT = (1000, 700)


@pytest.fixture(scope="module")
def hub(tmp_path_factory: pytest.TempPathFactory) -> Iterator[GloblocApp]:
    folder = tmp_path_factory.mktemp("e2e")
    if demo_present():
        map_path, scan_path = DEMO_MAP, DEMO_SCAN
    else:
        map_path, scan_path = synthetic_inputs(folder)  # before the demo existed
    with serving(map_path, [scan_path], out=folder / "saved_pose.yaml") as application:
        yield application


@pytest.fixture(scope="module")
def requests_seen() -> list[str]:
    return []


@pytest.fixture(scope="module")
def page(hub: GloblocApp, requests_seen: list[str]) -> Iterator[object]:
    with browser_window(VIEWPORT) as context:
        pg = context.new_page()
        pg.on("request", lambda r: requests_seen.append(r.url))
        pg.on("websocket", lambda ws: requests_seen.append(ws.url))
        pg.goto(f"http://127.0.0.1:{hub.server.get_port()}")
        yield pg


def test_demo_page_opens(app: Session, page) -> None:
    page.get_by_role("button", name="Run search").wait_for(timeout=20000)
    assert page.get_by_text("Map · intel.yaml", exact=False).is_visible()  # set: a closed folder
    assert not page.get_by_text("Show distance field").is_visible()
    assert page.get_by_role("button", name="Export pose").is_visible()
    dismiss_webgl_notice(page)
    assert page.get_by_role("button", name="Share").count() == 0


def test_search_shows_progress_and_candidates(app: Session, page) -> None:
    page.evaluate("""() => { window.__progress = [];
        new MutationObserver(ms => ms.forEach(m => window.__progress.push(
            Number(m.target.getAttribute('aria-valuenow'))))).observe(document.body,
            {attributes: true, attributeFilter: ['aria-valuenow'], subtree: true}); }""")
    run = page.get_by_role("button", name="Run search")
    run.click()
    run.click(force=True)  # a second click while running must not start a second search
    wait_until(lambda: bool(app.state.candidates), timeout=40, what="search result")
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
    client = page_client(app)
    x, y, _ = app.state.candidates[1].pose
    others = [np.hypot(c.pose[0] - x, c.pose[1] - y) for c in app.state.candidates if c is not app.state.candidates[1]]
    height = max(4.0, 3.0 * min(others))
    client.camera.position = (x, y - 0.01, height)
    client.camera.look_at = (x, y, 0.0)
    wait_until(lambda: np.allclose(client.camera.look_at, (x, y, 0.0), atol=1e-3), what="camera")
    settle(page)
    u, v = project_many(page, client, np.array([x, y, 0.0]))[0]
    page.mouse.click(u, v)
    wait_until(lambda: app.state.selected == 1, timeout=10, what="candidate #2 selected")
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
    assert (pos["x"], pos["y"]) == (round(x, 3), round(y, 3))  # to 1 mm: no float noise (issue 20)
    assert math.isclose(2 * math.atan2(q["z"], q["w"]), yaw, abs_tol=2e-4)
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
    wait_until(lambda: app.state.selected == 0, timeout=10, what="candidate #1 selected from the list")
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
