"""The page with a drive: a log whose scans carry odometry, a span picked as a person does,
and the answer drawn with the drive's path and stacked scan (issue 13).

The map is the door corridor of `tests.test_drive` (one scan there is ambiguous); the log
is a 10 m drive along it as ROBOTLASER1 lines.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from app import scene
from app.server import GloblocApp
from app.session import Session
from localizer.geometry import transform_points
from localizer.maps import save_map
from tests.gui_harness import (
    colour_mask,
    open_page,
    panel_left,
    project_many,
    screenshot_rgb,
    serving,
    settle,
)
from tests.test_drive import close, door_corridor, drive_scans, robotlaser_log
from tests.wait import wait_until

pytestmark = pytest.mark.e2e
SHOTS = Path(__file__).resolve().parent.parent / "docs" / "shots"


@pytest.fixture(scope="module")
def drive(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, list]:
    folder = tmp_path_factory.mktemp("drive")
    grid = door_corridor()
    scans = drive_scans(grid, 2.0, 10.0)
    log = folder / "drive.log"
    log.write_text(robotlaser_log(scans))
    return save_map(grid, folder / "corridor.yaml"), log, scans


@pytest.fixture(scope="module")
def hub(drive) -> Iterator[GloblocApp]:
    map_path, log, _ = drive
    with serving(map_path, [log]) as application:
        yield application


@pytest.fixture(scope="module")
def page(hub: GloblocApp, context) -> object:
    return open_page(hub, context, ready=False)


def test_the_span_is_picked_and_the_page_says_it_is_a_drive(app: Session, page, drive) -> None:
    page.get_by_role("button", name="Run search").wait_for(timeout=30000)
    assert (app.state.first, app.state.last) == (0, 0)  # a long file starts with its first scan only
    page.get_by_text("Scans ·").first.click()  # open the folder (closed: the scans came with the server)
    last = page.get_by_label("Last scan")
    last.fill("21")  # 1-based, as the CLI's --span 1..21
    last.press("Tab")
    wait_until(lambda: app.state.last == 20, what="the span 1..21")
    page.get_by_text("shows a drive of 10.0 m").wait_for(timeout=10000)


def test_the_search_answers_the_pose_now_and_draws_the_drive(app: Session, page, drive) -> None:
    _, _, scans = drive
    page.get_by_role("button", name="Run search").click()
    wait_until(lambda: bool(app.state.candidates), timeout=120, what="the drive's candidates")
    assert close(app.state.candidates[0].pose, scans[-1].reference_pose)
    assert app.state.motion is not None and app.state.verdict is not None and app.state.verdict.trusted
    page.get_by_text("21 scans over 10.0 m").first.wait_for(timeout=10000)
    handles = app.scene._handle_from_node_name
    assert "/drive/path" in handles and "/drive/stops" in handles
    client = max(app.server.get_clients().values(), key=lambda c: c.client_id)
    app.zoom_to_selected([client])
    settle(page)
    settle(page)
    x, y, yaw = app.state.candidates[0].pose
    path = transform_points((x, y, yaw), np.array([p[:2] for p in app.state.motion.poses]))
    uv = project_many(page, client, np.column_stack([path, np.full(len(path), 0.04)]))
    keep = (uv[:, 0] > 0) & (uv[:, 0] < panel_left(page)) & (uv[:, 1] > 0) & (uv[:, 1] < 768)
    rgb = screenshot_rgb(page)
    mask = colour_mask(rgb, scene.PATH_RGB)
    hits = sum(bool(mask[max(v - 3, 0):v + 4, max(u - 3, 0):u + 4].any()) for u, v in np.round(uv[keep]).astype(int))
    assert keep.sum() >= 3 and hits >= 0.6 * keep.sum(), (hits, keep.sum())


@pytest.mark.parametrize("size", [(1366, 768), (1920, 1080)])
def test_screenshots_of_the_drive(app: Session, page, size: tuple[int, int], tmp_path: Path) -> None:
    page.set_viewport_size({"width": size[0], "height": size[1]})
    settle(page)
    client = max(app.server.get_clients().values(), key=lambda c: c.client_id)
    app.zoom_to_selected([client])
    settle(page)
    out = tmp_path / f"drive_{size[0]}x{size[1]}.png"
    page.screenshot(path=str(out))
    assert out.stat().st_size > 10_000
    if SHOTS.is_dir():  # kept for a person to look at (docs/shots is not committed)
        page.screenshot(path=str(SHOTS / out.name))
    assert math.isfinite(app.state.candidates[0].pose[0])
