"""The task on the demo, in a real headless Chromium: from page load to ``initialpose.yaml``.

One server and one browser for the module; the tests run in file order on one page at
1366 x 768 (a second page checks 1920 x 1080). What is checked is what the user sees:
pixels of the canvas, elements in the viewport, the downloaded file.
"""

from __future__ import annotations

import math
import tempfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import yaml

from tests.gui_harness import (
    close_notices,
    colour_mask,
    demo_present,
    fit_colour_near,
    in_view,
    open_page,
    page_client,
    panel_left,
    panel_scrolled,
    project_many,
    screenshot_rgb,
    serving,
    settle,
)
from tests.wait import wait_until

pytestmark = pytest.mark.e2e
cv2 = pytest.importorskip("cv2")

from app import scene  # noqa: E402
from app.layout import MIN_ELLIPSE_PX  # noqa: E402
from app.server import GloblocApp  # noqa: E402
from app.session import Session  # noqa: E402
from localizer import scan_endpoints_in_map  # noqa: E402
from localizer.api import beam_fit  # noqa: E402

if not demo_present():
    pytest.skip("the bundled demo is missing", allow_module_level=True)


@pytest.fixture(scope="module")
def hub(tmp_path_factory: pytest.TempPathFactory) -> Iterator[GloblocApp]:
    with serving(out=tmp_path_factory.mktemp("task") / "pose.yaml") as application:
        yield application


@pytest.fixture(scope="module")
def page(hub: GloblocApp, context) -> object:  # one page (the 1920 check resizes it)
    return open_page(hub, context, ready=False)


def _blue_near(rgb: np.ndarray, uv: np.ndarray, radius: int = 3) -> float:
    """Share of the projected points ``uv`` that have a scan-blue pixel within ``radius``."""
    mask = colour_mask(rgb, scene.SCAN_RGB)
    hits = 0
    for u, v in np.round(uv).astype(int):
        window = mask[max(v - radius, 0): v + radius + 1, max(u - radius, 0): u + radius + 1]
        hits += bool(window.any())
    return hits / max(len(uv), 1)


def test_the_scan_is_previewed_before_the_search(app: Session, page) -> None:
    page.get_by_role("button", name="Run search").wait_for(timeout=30000)
    client = page_client(app)
    wait_until(lambda: client.camera.update_timestamp > 0, what="the page's camera")
    assert not app.state.candidates
    cx, cy = app.layout.centre
    pts = scan_endpoints_in_map(app.state.used_scans, (cx, cy, 0.0), app.state.mount)
    left = panel_left(page)

    def kept() -> tuple[np.ndarray, np.ndarray]:
        uv = project_many(page, client, np.column_stack([pts, np.full(len(pts), 0.03)]))
        return uv, (uv[:, 0] > 320) & (uv[:, 0] < left) & (uv[:, 1] > 160)  # clear of notices and panel

    # the page's first camera report may come before its view is fitted to the map: wait for that view
    wait_until(lambda: kept()[1].sum() > 30, timeout=30, what="the camera on the map, the scan in view")
    settle(page)
    uv, keep = kept()
    assert keep.sum() > 30
    assert _blue_near(screenshot_rgb(page), uv[keep]) > 0.6


def test_two_clicks_from_page_load_to_initialpose_without_scrolling(app: Session, page) -> None:
    clicks: list[str] = []

    def click(locator, name: str) -> None:
        assert in_view(page, locator), f"{name} is not in view"
        clicks.append(name)
        locator.click()

    run = page.get_by_role("button", name="Run search")
    click(run, "Run search")
    page.get_by_text("▶#1").wait_for(timeout=60000)
    export = page.get_by_role("button", name="Export pose")
    export.wait_for(timeout=10000)
    wait_until(lambda: export.is_enabled(), what="Export enabled")
    last_row = page.get_by_role("cell", name=f"#{len(app.state.candidates)}", exact=True)
    for what, locator in [("the first candidate", page.get_by_text("▶#1")), ("the last candidate", last_row),
                          ("Export pose", export)]:
        assert in_view(page, locator), f"{what} is below the fold at 1366 x 768"
    with page.expect_download(timeout=30000) as info:
        click(export, "Export pose")
    download = info.value
    assert download.suggested_filename == "initialpose.yaml"
    doc = yaml.safe_load(Path(download.path()).read_text())
    x, y, _ = app.state.candidates[0].pose
    assert (doc["pose"]["pose"]["position"]["x"], doc["pose"]["pose"]["position"]["y"]) == (round(x, 3), round(y, 3))
    assert doc["header"]["frame_id"] == "map" and len(doc["pose"]["covariance"]) == 36
    assert clicks == ["Run search", "Export pose"]
    assert panel_scrolled(page) == 0.0


def test_candidates_and_export_are_in_view_at_1920(app: Session, page) -> None:
    page.set_viewport_size({"width": 1920, "height": 1080})
    try:
        run = page.get_by_role("button", name="Run search")
        wait_until(lambda: in_view(page, run), timeout=10, what="Run search in view")
        run.click()
        wait_until(lambda: not app.worker.running and "Done in" in app.search_panel.md_status.content,
                   timeout=60, what="the search")
        page.get_by_text("▶#1").wait_for(timeout=10000)
        for locator in (page.get_by_text("▶#1"), page.get_by_role("button", name="Export pose"),
                        page.get_by_role("cell", name=f"#{len(app.state.candidates)}", exact=True)):
            assert in_view(page, locator)
        assert panel_scrolled(page) == 0.0
    finally:
        page.set_viewport_size({"width": 1366, "height": 768})
        app.reset_camera()


def _min_width_px(uv: np.ndarray) -> float:
    """The smallest width of a convex outline ``uv`` over 180 directions [px]."""
    t = np.linspace(0.0, math.pi, 180, endpoint=False)
    proj = uv @ np.stack([np.cos(t), np.sin(t)])
    return float((proj.max(axis=0) - proj.min(axis=0)).min())


def _ellipse_widths(app: Session, page) -> list[float]:
    """Each drawn 95 % ellipse's smallest width on screen, from the drawn line segments."""
    handle = app.scene._handle_from_node_name["/cands/uncertainty"]
    segs = np.asarray(handle.points)
    per = 48 + 14  # each candidate: the ellipse loop, then the yaw wedge
    client = page_client(app)
    return [_min_width_px(project_many(page, client, segs[i * per: i * per + 48, 0]))
            for i in range(len(segs) // per)]


def test_uncertainty_is_visible_by_default_with_its_factor(app: Session, page) -> None:
    page.get_by_text("▶#1").wait_for(timeout=30000)
    settle(page)
    widths = _ellipse_widths(app, page)
    assert len(widths) == len(app.state.candidates)
    assert min(widths) >= MIN_ELLIPSE_PX - 0.5, widths
    factor = page.get_by_text("Uncertainty drawn ×", exact=False)
    assert factor.is_visible() and f"×{app.candidates_panel.scale:g}" in factor.inner_text()
    assert app.candidates_panel.scale > 1
    for text in ("Arrow colour = probability", "Scan at #1, ", "on a wall of the map", "through a wall"):
        assert page.get_by_text(text, exact=False).is_visible()
    true_size = page.get_by_label("True size")
    true_size.check()
    page.get_by_text("Uncertainty drawn ×1 (true size)", exact=False).wait_for(timeout=10000)
    assert min(_ellipse_widths(app, page)) < MIN_ELLIPSE_PX  # at true size they would not show
    true_size.uncheck()
    wait_until(lambda: app.candidates_panel.scale > 1, what="the automatic scale back")


def _still(page, tries: int = 20) -> tuple[np.ndarray, bool]:
    """A screenshot once two in a row agree, and whether they did: a late camera fit or
    texture upload between the two shots of `_label_blobs` would otherwise show up as
    hundreds of "labels"."""
    settle(page)
    shot = screenshot_rgb(page).astype(int)
    for _ in range(tries):
        settle(page)
        again = screenshot_rgb(page).astype(int)
        if np.count_nonzero(np.abs(again - shot).max(axis=2) > 30) < 20:
            return again, True
        shot = again
    return shot, False


def _camera_pose(app: Session, page) -> np.ndarray:
    cam = page_client(app).camera
    return np.concatenate([np.asarray(cam.position, float), np.asarray(cam.look_at, float)])


def _label_blobs(app: Session, page, tries: int = 6) -> list[tuple[int, int, int, int]]:
    """Bounding boxes of the labels on screen: the difference made by showing them.

    Only differences near a label's anchor count (a busy CI machine showed stray pixels at
    the panel's edge and over the map), and the pair is measured again while the camera
    moved (a reload's late refit) or the page would not keep still between the two shots.
    """
    labels = [h for name, h in app.scene._handle_from_node_name.items() if name.startswith("/cands/labels/")]
    blobs: list[tuple[int, int, int, int]] = []
    for _ in range(tries):
        _still(page)
        before = _camera_pose(app, page)
        for h in labels:
            h.visible = False
        without, still_without = _still(page)
        for h in labels:
            h.visible = True
        with_, still_with = _still(page)
        anchors = project_many(page, page_client(app), np.array([h.position for h in labels], float))
        diff = (np.abs(with_ - without).max(axis=2) > 30).astype(np.uint8)
        diff[:, int(panel_left(page)) - 10:] = 0
        diff = cv2.dilate(diff, np.ones((3, 3), np.uint8), iterations=2)
        n, _, stats, _ = cv2.connectedComponentsWithStats(diff)
        blobs = []
        for x, y, w, h, area in stats[1:]:
            gap = np.hypot(np.clip(anchors[:, 0], x, x + w) - anchors[:, 0],
                           np.clip(anchors[:, 1], y, y + h) - anchors[:, 1])
            if area > 15 and gap.min() < 40 and w < 300 and h < 120:
                blobs.append((int(x), int(y), int(w), int(h)))
        moved = not np.allclose(before, _camera_pose(app, page), atol=1e-6)
        if still_without and still_with and not moved and len(blobs) == len(labels):
            return blobs
    debug = Path(tempfile.gettempdir()) / "globloc_label_blobs"  # what the last try saw, to look at
    debug.mkdir(exist_ok=True)
    for name, rgb in (("without", without), ("with", with_)):
        cv2.imwrite(str(debug / f"{name}.png"), rgb[:, :, ::-1].astype(np.uint8))
    print(f"label blobs: stills {still_without}/{still_with}, camera moved {moved}, anchors {anchors.round()}")
    print("DOM labels:", page.evaluate("""() => [...document.querySelectorAll('div,span')].filter(n =>
        /^#[0-9]$/.test((n.innerText || '').trim()) && n.children.length === 0).map(n => {
        const s = getComputedStyle(n), r = n.getBoundingClientRect();
        return [n.innerText, s.display, s.visibility, s.opacity, r.x, r.y, r.width, r.height]; })"""))
    print("server labels:", [(h.name, h.visible, getattr(h._impl, 'removed', None)) for h in labels])
    return blobs


def test_labels_never_overlap_each_other_or_the_selection_ring(app: Session, page) -> None:
    close_notices(page)
    blobs = _label_blobs(app, page)
    assert len(blobs) == len(app.state.candidates), blobs  # two overlapping labels make one blob
    for i, (x0, y0, w0, h0) in enumerate(blobs):
        for x1, y1, w1, h1 in blobs[i + 1:]:
            assert x0 + w0 <= x1 or x1 + w1 <= x0 or y0 + h0 <= y1 or y1 + h1 <= y0
    client = page_client(app)
    k = app.state.selected
    x, y, _ = app.state.candidates[k].pose
    centre = project_many(page, client, np.array([x, y, 0.0]))[0]
    ring = project_many(page, client, np.array([x + scene.RING_MARKERS * app.layout.marker, y, 0.0]))[0]
    radius = float(np.hypot(*(ring - centre)))
    for bx, by, bw, bh in blobs:  # every label lies wholly outside the ring
        nearest = np.clip(centre, [bx, by], [bx + bw, by + bh])
        assert np.hypot(*(nearest - centre)) >= radius - 2.0, "a label sits inside the selection ring"


def test_a_manual_pose_on_a_candidate_merges_into_it(app: Session, page) -> None:
    n = len(app.state.candidates)
    client = page_client(app)
    x, y, yaw = app.state.candidates[0].pose
    page.get_by_role("button", name="Set pose (2 clicks)").click()
    settle(page)
    u, v = project_many(page, client, np.array([x, y, 0.0]))[0]
    page.mouse.click(u, v)
    wait_until(lambda: app.state.first_click is not None, what="the first click")
    u2, v2 = project_many(page, client, np.array([x + 2 * math.cos(yaw), y + 2 * math.sin(yaw), 0.0]))[0]
    page.mouse.click(u2, v2)
    page.get_by_text("Same as #1", exact=True).wait_for(timeout=20000)
    assert len(app.state.candidates) == n and app.state.selected == 0


def test_keys_select_export_and_leave_the_click_mode(app: Session, page) -> None:
    page.keyboard.press("2")
    page.get_by_text("▶#2").wait_for(timeout=10000)
    page.get_by_role("button", name="Set pose (2 clicks)").click()
    prompt = page.get_by_role("status").filter(has_text="Click the robot's position")
    prompt.wait_for(timeout=10000)
    page.keyboard.press("Escape")
    prompt.wait_for(state="hidden", timeout=10000)
    assert app.state.mode == "select"
    page.get_by_text("Done in", exact=False).click()  # off the buttons: Enter must not press one
    with page.expect_download(timeout=30000) as info:
        page.keyboard.press("Enter")
    doc = yaml.safe_load(Path(info.value.path()).read_text())
    assert doc["pose"]["pose"]["position"]["x"] == round(app.state.candidates[1].pose[0], 3)
    assert app.state.mode == "select"


def test_zoom_to_the_selected_candidate_and_back(app: Session, page) -> None:
    client = page_client(app)
    whole = float(np.linalg.norm(np.asarray(client.camera.position) - np.asarray(client.camera.look_at)))
    page.get_by_role("button", name="Zoom to selected").click()
    wait_until(lambda: np.linalg.norm(np.asarray(client.camera.position) - np.asarray(client.camera.look_at))
               < 0.8 * whole, what="a closer view")
    settle(page)
    x, y, _ = app.state.candidates[1].pose
    u, v = project_many(page, client, np.array([x, y, 0.0]))[0]
    assert 0 < u < panel_left(page) and 0 < v < 768
    page.get_by_role("button", name="Whole map").click()
    wait_until(lambda: abs(np.linalg.norm(np.asarray(client.camera.position) - np.asarray(client.camera.look_at))
                           - whole) < 0.05 * whole, what="the whole map again")


def test_a_reload_shows_everything_again(app: Session, page) -> None:
    page.reload()
    page.get_by_text("▶#2").wait_for(timeout=30000)
    assert page.get_by_role("combobox", name="Candidate").input_value() == "#2"
    client = page_client(app)
    wait_until(lambda: client.camera.update_timestamp > 0, what="the page's camera")
    pts, classes = beam_fit(app.state.prepared, app.state.used_scans, app.state.candidates[1].pose,
                            T_base_lidar=app.state.mount)

    def kept() -> tuple[np.ndarray, np.ndarray]:
        uv = project_many(page, client, np.column_stack([pts, np.full(len(pts), 0.03)]))
        return uv, (uv[:, 0] > 320) & (uv[:, 0] < panel_left(page)) & (uv[:, 1] > 160) & (uv[:, 1] < 768)

    # the reloaded page reports its camera before its view is restored: wait for that view
    wait_until(lambda: kept()[1].sum() > 20, timeout=30, what="the reloaded page's view on the scan")
    settle(page)
    uv, keep = kept()
    assert keep.sum() > 20 and fit_colour_near(screenshot_rgb(page), uv[keep], classes[keep]) > 0.6
    blobs = _label_blobs(app, page)
    assert len(blobs) == len(app.state.candidates), blobs
