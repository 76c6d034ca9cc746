"""The page's gestures, messages and inputs in a real headless Chromium, by what the user sees.

One server (the demo) and one page at 1100 x 720 for the module, in file order: the
click-mode prompts and the drag previews, the top-down camera, the kernels' message, the
export's numbers and refusals, a map change (no stale drawings, the nav2 warning, no
markdown in notices), a later page (no ghost upload), and the lidar mount's source.
"""

from __future__ import annotations

import math
import re
import threading
from pathlib import Path

import numpy as np
import pytest
import yaml

from tests.gui_harness import (
    close_notices,
    colour_mask,
    demo_present,
    in_view,
    open_folder,
    page_client,
    panel_left,
    project_many,
    screenshot_rgb,
    settle,
)
from tests.wait import wait_until

pytestmark = pytest.mark.e2e
cv2 = pytest.importorskip("cv2")

from app import scene, warmup  # noqa: E402
from app.camera import is_level  # noqa: E402
from app.session import Session  # noqa: E402
from app.state import PROMPTS  # noqa: E402
from localizer import Candidate, Hypotheses, save_map, scan_endpoints_in_map  # noqa: E402
from tests.test_app_unit import room  # noqa: E402
from tests.test_scans_carmen import HEADER, robotlaser1  # noqa: E402

#: Small enough to render fast in software WebGL; the layout at 1366 x 768 is test_gui_task's.
VIEWPORT = W, H = 1100, 720

if not demo_present():
    pytest.skip("the bundled demo is missing", allow_module_level=True)


def _client(app: Session):
    return page_client(app, first=True)  # the module's page, not the later one


def _px(page, app: Session, x: float, y: float) -> tuple[float, float]:
    u, v = project_many(page, _client(app), np.array([x, y, 0.0]))[0]
    return float(u), float(v)


def _prompt(page, text: str):
    return page.get_by_role("status").filter(has_text=text)


def _below(page, prompt, button: str) -> None:
    """The prompt is in view, just under the button that started the click mode."""
    assert in_view(page, prompt)
    b, p = page.get_by_role("button", name=button).bounding_box(), prompt.bounding_box()
    assert 0 <= p["y"] - (b["y"] + b["height"]) < 60


def _cursor(page) -> str:
    return page.evaluate("() => getComputedStyle(document.querySelector('canvas')).cursor")


def test_set_pose_prompts_next_to_its_button_and_in_the_scene(app: Session, page) -> None:
    page.get_by_role("button", name="Set pose (2 clicks)").click()
    first = _prompt(page, PROMPTS["pose"][0])
    first.wait_for(timeout=10000)
    _below(page, first, "Set pose (2 clicks)")
    assert _cursor(page) == "crosshair"
    wait_until(lambda: app.state.m_per_px is not None, what="the page's zoom (the map image for it drawn)")
    settle(page)
    page.mouse.click(*_px(page, app, 4.74, -0.39))  # the demo scan's pose, facing +x
    second = _prompt(page, PROMPTS["pose"][1])
    second.wait_for(timeout=10000)
    _below(page, second, "Set pose (2 clicks)")
    page.mouse.click(*_px(page, app, 6.74, -0.45))
    second.wait_for(state="hidden", timeout=20000)
    wait_until(lambda: len(app.state.candidates) == 1, timeout=20, what="the manual candidate")
    assert _cursor(page) != "crosshair"
    x, y, _ = app.state.candidates[0].pose
    assert math.hypot(x - 4.74, y + 0.39) < 0.3
    page.get_by_text("▶#1").wait_for(timeout=10000)


def test_dragging_a_pose_shows_a_preview_arrow(app: Session, page) -> None:
    page.get_by_role("button", name="Set pose (2 clicks)").click()
    _prompt(page, PROMPTS["pose"][0]).wait_for(timeout=10000)
    start, end = (8.9, 5.5), (6.9, 5.5)
    u0, v0 = _px(page, app, *start)
    u1, v1 = _px(page, app, *end)
    page.mouse.move(u0, v0)
    page.mouse.down()
    for t in np.linspace(0.1, 1.0, 8):
        page.mouse.move(u0 + t * (u1 - u0), v0 + t * (v1 - v0))
    wait_until(lambda: "/click/preview" in app.scene._handle_from_node_name, what="the preview arrow")
    settle(page)
    rgb = screenshot_rgb(page)
    reach = int(2.0 * app.layout.marker / app.state.m_per_px)
    window = colour_mask(rgb, scene.MANUAL_RGB)[int(v0) - reach: int(v0) + reach, int(u0) - reach: int(u0) + reach]
    assert window.sum() > 30, "no preview arrow under the drag"
    page.mouse.up()
    wait_until(lambda: app.state.mode == "select" and "/click/preview" not in app.scene._handle_from_node_name,
               what="the gesture's end")
    wait_until(lambda: len(app.state.candidates) == 2, timeout=20, what="the dragged pose added")
    assert abs(abs(app.state.candidates[1].pose[2]) - math.pi) < math.radians(45)


def test_draw_box_prompts_next_to_its_button_and_takes_a_drag(app: Session, page) -> None:
    open_folder(page, "Search settings")
    page.get_by_role("button", name="Draw box (2 clicks)").click()
    first = _prompt(page, PROMPTS["box"][0])
    first.wait_for(timeout=10000)
    _below(page, first, "Draw box (2 clicks)")
    page.mouse.click(*_px(page, app, 0.0, -5.0))
    second = _prompt(page, PROMPTS["box"][1])
    second.wait_for(timeout=10000)
    _below(page, second, "Draw box (2 clicks)")
    page.mouse.click(*_px(page, app, 10.0, 5.0))
    wait_until(lambda: app.state.region is not None, what="the box")
    assert app.state.region == pytest.approx((0.0, -5.0, 10.0, 5.0), abs=0.2)
    page.get_by_role("button", name="Draw box (2 clicks)").click()
    first.wait_for(timeout=10000)
    (u0, v0), (u1, v1) = _px(page, app, 2.0, -3.0), _px(page, app, 8.0, 3.0)
    page.mouse.move(u0, v0)
    page.mouse.down()
    for t in np.linspace(0.1, 1.0, 6):
        page.mouse.move(u0 + t * (u1 - u0), v0 + t * (v1 - v0))
    page.mouse.up()
    wait_until(lambda: app.state.region is not None and abs(app.state.region[0] - 2.0) < 0.3, what="the dragged box")
    page.get_by_role("combobox", name="Region").click()
    page.get_by_role("option", name="Whole map").click()
    wait_until(lambda: app.state.region is None, what="the whole map again")


def test_the_heat_map_has_a_legend_in_metres(app: Session, page) -> None:
    open_folder(page, "Map · ")
    legend = page.get_by_text("Distance to the nearest wall: 0 m", exact=False)
    assert not legend.is_visible()
    page.get_by_label("Show distance field").check()
    legend.wait_for(timeout=10000)
    assert "2 m or more" in legend.inner_text()
    wait_until(lambda: "/map/edt" in app.scene._handle_from_node_name, what="the heat map image")
    settle(page)
    rgb = screenshot_rgb(page)[:, : int(panel_left(page))]
    # inferno: near walls black-purple, 2 m+ pale yellow; the occupancy image has neither
    assert colour_mask(rgb, (252, 255, 164), tol=30).sum() > 500
    page.get_by_label("Show distance field").uncheck()
    legend.wait_for(state="hidden", timeout=10000)


def test_a_left_drag_pans_and_the_view_stays_top_down(app: Session, page) -> None:
    client = _client(app)
    before = np.asarray(client.camera.position).copy()
    # On the map the drag pans; beyond it viser orbits and the page levels the view again.
    for (ua, va), (ub, vb) in [((500, 450), (600, 500)), ((40, 400), (40, 250))]:
        page.mouse.move(ua, va)
        page.mouse.down()
        for t in np.linspace(0.2, 1.0, 5):
            page.mouse.move(ua + t * (ub - ua), va + t * (vb - va))
        page.mouse.up()
        wait_until(lambda: is_level(client.camera.wxyz), timeout=10, what="a top-down view")
    moved = np.asarray(client.camera.position) - before
    assert moved[0] < -1.0 and abs(moved[2]) < 0.5  # the map followed the pointer right
    open_folder(page, "Map · ")
    tilt = page.get_by_label("Allow camera tilt")
    tilt.check()
    wait_until(lambda: app.state.allow_tilt, what="tilt allowed")
    settle(page, frames=6)  # the page has dropped the map's drag callbacks too: a drag now orbits
    page.mouse.move(500, 450)
    page.mouse.down()
    page.mouse.move(500, 350, steps=6)
    page.mouse.up()
    wait_until(lambda: not is_level(client.camera.wxyz), what="a tilted camera")
    tilt.uncheck()
    wait_until(lambda: is_level(client.camera.wxyz), what="the view top-down again")
    page.get_by_role("button", name="Whole map").click()


def test_the_first_search_says_the_kernels_are_loading(app: Session, page, monkeypatch) -> None:
    loading = threading.Event()
    monkeypatch.setattr(warmup, "KERNELS_WARM", loading)
    monkeypatch.setattr(warmup, "_times", {"start": None, "end": None})
    monkeypatch.setattr(warmup, "expected_s", lambda: 2.0)  # the library's estimate, as a cached load gives it
    page.get_by_role("button", name="Run search").click()
    page.get_by_text("Loading the search kernels (about 2 s", exact=False).wait_for(timeout=10000)
    assert page.get_by_role("progressbar").is_visible()
    loading.set()
    page.get_by_text("Done in", exact=False).wait_for(timeout=60000)
    page.get_by_text("▶#1").wait_for(timeout=10000)


def test_export_numbers_are_rounded_in_the_page_and_the_file(app: Session, page) -> None:
    open_folder(page, "Details: ros2 command")
    amcl = page.locator("code:visible, pre:visible").filter(has_text="initial_pose:").first  # not a Copy button's
    amcl.wait_for(timeout=10000)
    text = amcl.inner_text()
    numbers = re.findall(r"(?:x|y|yaw): (-?\d+\.\d+)", text)
    assert len(numbers) == 3 and all(len(n.split(".")[1]) <= 4 for n in numbers), text
    x = app.state.candidates[0].pose[0]
    assert f"x: {round(x, 3)}" in text
    assert not page.get_by_text("ignores the map origin's yaw", exact=False).is_visible()
    with page.expect_download(timeout=30000) as info:
        page.get_by_role("button", name="Export pose").click()
    assert yaml.safe_load(Path(info.value.path()).read_text())["pose"]["pose"]["position"]["x"] == round(x, 3)


def test_a_refused_export_says_why_in_plain_words(app: Session, page) -> None:
    good = list(app.state.candidates)
    flat = Candidate((4.7, -0.4, 0.0), 1.0, 1.0, 1.0, None, False,
                     "Hessian is not positive definite (eigenvalues -1.64e+04..)")
    with app.state.lock:
        app.state.set_result(Hypotheses([flat], False))
        app.refresh_candidates()
    page.get_by_text("Nothing to export: Candidate #1 is not pinned down", exact=False).wait_for(timeout=10000)
    page.get_by_text("Done in", exact=False).click()  # off the buttons: Enter must not press one
    page.keyboard.press("Enter")  # Export pose, from the keyboard
    notice = page.locator(".mantine-Notification-root", has_text="No covariance to export")
    notice.wait_for(timeout=10000)
    assert "not pinned down" in notice.inner_text() and "Hessian" not in notice.inner_text()
    open_folder(page, "Details", exact=True)
    page.get_by_text("eigenvalues -1.64e+04", exact=False).first.wait_for(timeout=10000)
    with app.state.lock:
        app.state.set_result(Hypotheses(good, False))
        app.refresh_candidates()


def _upload(page, button: str, path: Path) -> None:
    with page.expect_file_chooser() as chooser:
        page.get_by_role("button", name=button).click()
    chooser.value.set_files(str(path))


def test_a_new_map_leaves_no_stale_drawings(app: Session, page, tmp_path: Path) -> None:
    assert "/scan/points" in app.scene._handle_from_node_name and app.state.selected is not None
    yaml_path = save_map(room(0.3), tmp_path / "room.yaml")
    image = yaml_path.parent / yaml.safe_load(yaml_path.read_text())["image"]
    open_folder(page, "Map · ")
    _upload(page, "Upload map YAML", yaml_path)
    page.get_by_text("Map YAML read", exact=True).wait_for(timeout=10000)
    _upload(page, "Upload map image", image)
    loaded = page.locator(".mantine-Notification-root", has_text="Map loaded")
    loaded.wait_for(timeout=20000)
    assert "**" not in loaded.inner_text() and "room.yaml" in loaded.inner_text()  # no raw markdown
    page.get_by_text("Map · room.yaml", exact=False).wait_for(timeout=10000)
    assert page.get_by_role("button", name="Upload map YAML").is_visible()  # the folder stays open (issue 20)
    assert page.get_by_text("ignores the map origin's yaw", exact=False).is_visible()  # yaw 0.3
    assert not app.state.candidates
    close_notices(page)
    client = _client(app)
    wait_until(lambda: abs(np.asarray(client.camera.look_at)[1] - app.layout.centre[1]) < 0.5, what="the new view")
    settle(page)
    cx, cy = app.layout.centre
    pts = scan_endpoints_in_map(app.state.used_scans, (cx, cy, 0.0), app.state.mount)
    uv = project_many(page, client, np.column_stack([pts, np.full(len(pts), 0.03)]))
    expected = np.zeros((H, W), np.uint8)
    for u, v in np.round(uv).astype(int):
        cv2.circle(expected, (int(u), int(v)), 8, 1, -1)
    blue = colour_mask(screenshot_rgb(page), scene.SCAN_RGB)
    blue[:, int(panel_left(page)):] = False
    stale = blue & (expected == 0)
    assert stale.sum() < 10, f"{stale.sum()} scan-blue pixels away from the new map's preview"
    assert (blue & (expected == 1)).sum() > 20  # the preview itself is drawn


def test_a_later_page_shows_no_ghost_upload(app: Session, context) -> None:
    later = context.new_page()
    try:
        later.goto(f"http://127.0.0.1:{app.server.get_port()}")
        later.get_by_role("button", name="Run search").wait_for(timeout=30000)
        later.get_by_text("Map · ", exact=False).first.wait_for(timeout=30000)  # the page's state has come
        settle(later, frames=10)  # and is drawn: a ghost notice would be up by now
        assert later.get_by_text("Uploading", exact=False).count() == 0
    finally:
        later.close()


def test_the_lidar_mount_says_where_it_came_from(app: Session, page, tmp_path: Path) -> None:
    lines = [robotlaser1([2.0 + 0.01 * (b % 7) for b in range(181)], (0.96, 2.0, 0.0), (1.0, 2.0, 0.0), res=0.0174533)
             for _ in range(3)]
    log = tmp_path / "run.log"
    log.write_text(HEADER + "".join(lines))
    open_folder(page, "Scans · ")
    _upload(page, "Upload scans", log)
    page.locator(".mantine-Notification-root", has_text="Scans loaded").wait_for(timeout=20000)
    assert app.state.mount[0] == pytest.approx(-0.04)
    open_folder(page, "Scans · run.log")
    page.get_by_text("Lidar mount x -0.040 m, y 0.000 m, yaw 0.0°: read from run.log", exact=False).wait_for(
        timeout=10000)
