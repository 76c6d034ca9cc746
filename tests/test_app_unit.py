"""Unit tests of the browser tool without a browser: drawing geometry, worker, app state."""

from __future__ import annotations

import math
import threading
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import yaml
from viser import transforms as tf

from app import scene
from app.server import GloblocApp, start
from app.worker import SearchWorker
from localizer import (
    Candidate,
    LaserScan,
    MapError,
    OccupancyMap,
    SearchCancelled,
    cell_to_world,
    save_map,
    world_to_cell,
)


def simulate(grid: OccupancyMap, pose: tuple[float, float, float], n: int = 360) -> LaserScan:
    """Ray-march ``n`` beams from ``pose`` until they hit an occupied cell."""
    angles = np.linspace(-math.pi, math.pi, n, endpoint=False)
    r = np.arange(grid.resolution / 2, 15.0, grid.resolution / 2)
    a = pose[2] + angles
    xy = np.stack([pose[0] + np.cos(a)[:, None] * r, pose[1] + np.sin(a)[:, None] * r], -1)
    rows, cols = (np.rint(v).astype(int) for v in world_to_cell(grid, xy.reshape(-1, 2)))
    inside = (rows >= 0) & (rows < grid.shape[0]) & (cols >= 0) & (cols < grid.shape[1])
    hit = np.zeros(len(rows), dtype=bool)
    hit[inside] = grid.occupied[rows[inside], cols[inside]]
    hit = hit.reshape(n, -1)
    ranges = np.where(hit.any(axis=1), r[np.argmax(hit, axis=1)], np.inf)
    return LaserScan(ranges, -math.pi, 2 * math.pi / n, 0.05, 15.0, source="simulated")


def room(yaw: float = 0.0) -> OccupancyMap:
    """An asymmetric 12 x 8 m room with furniture."""
    data = np.zeros((160, 240), dtype=np.int8)
    data[[0, -1], :] = 100
    data[:, [0, -1]] = 100
    data[40:60, 50:70] = 100
    data[100:160, 120:124] = 100
    data[20:30, 180:230] = 100
    data[120:130, 30:40] = 100
    return OccupancyMap(data, 0.05, (-2.0, -1.0, yaw), free_thresh=0.25, source="room")


def synthetic_inputs(folder: Path) -> tuple[Path, Path]:
    """``room.yaml`` and a scan taken in it at (3, 3, 0.4), as files."""
    grid = room()
    map_path = save_map(grid, folder / "room.yaml")
    scan_path = folder / "room_scan.yaml"
    scan_path.write_text(simulate(grid, (3.0, 3.0, 0.4)).to_echo_yaml())
    return map_path, scan_path


@pytest.mark.parametrize("yaw", [0.0, 3.14, 0.7, -1.2])
def test_map_image_puts_every_cell_on_its_world_point(yaw: float) -> None:
    grid = room(yaw)
    lay = scene.map_layout(grid)
    rows, cols = np.array([0, 0, 159, 159, 80]), np.array([0, 239, 0, 239, 17])
    # viser draws image row 0 at local -y, column 0 at local -x.
    local = np.column_stack([(cols + 0.5) * grid.resolution - lay.width / 2,
                             (rows + 0.5) * grid.resolution - lay.height / 2,
                             np.zeros(len(rows))])
    world = tf.SO3(np.array(lay.wxyz)).apply(local)[:, :2] + np.array(lay.centre)
    np.testing.assert_allclose(world, cell_to_world(grid, rows, cols), atol=1e-9)


@pytest.mark.parametrize("size", [(1200, 800), (1600, 1000), (800, 900)])
def test_top_down_camera_fits_the_map_left_of_the_panel(size: tuple[int, int]) -> None:
    width, height = size
    lay = scene.map_layout(room(0.7))
    (x, y, h), look_at = scene.top_down_camera(lay, width, height)
    assert look_at == (x, y + 0.01, 0.0) and h > 0
    fy = (height / 2) / math.tan(math.radians(37.5))
    xmin, ymin, xmax, ymax = lay.bounds
    u = width / 2 + fy * (np.array([xmin, xmax]) - x) / h
    v = height / 2 - fy * (np.array([ymin, ymax]) - look_at[1]) / h
    right = max(width - scene.PANEL_PX, 0.4 * width)
    assert u.min() >= 0 and u.max() <= right + 1e-6
    assert v.min() >= 0 and v.max() <= height


def test_ellipse_is_the_95_percent_contour() -> None:
    cov = np.array([[0.04, 0.01], [0.01, 0.02]])
    pts = scene.ellipse_xy((1.0, -2.0), cov)
    d = pts - np.array([1.0, -2.0])
    m = np.einsum("ni,ij,nj->n", d, np.linalg.inv(cov), d)
    np.testing.assert_allclose(m, 5.991, rtol=1e-9)


def test_yaw_wedge_spans_two_sigma() -> None:
    segs = scene.yaw_wedge((1.0, 2.0, 0.5), 0.1, 2.0)
    tips = segs[:, 1, :2]
    angles = np.arctan2(tips[:, 1] - 2.0, tips[:, 0] - 1.0)
    far = np.hypot(tips[:, 0] - 1.0, tips[:, 1] - 2.0) > 1.0
    assert math.isclose(angles[far].min(), 0.3) and math.isclose(angles[far].max(), 0.7)


def test_probability_colour_is_red_for_likely_blue_for_unlikely() -> None:
    def cand(p: float) -> Candidate:
        return Candidate((0.0, 0.0, 0.0), 0.0, p, 1.0, None, False)

    assert scene.probability_rgb(cand(1.0))[0] > 200
    assert scene.probability_rgb(cand(1e-9))[2] > 200
    assert scene.probability_rgb(cand(float("nan"))) == scene.MANUAL_RGB


def test_worker_runs_one_job_at_a_time_and_cancels() -> None:
    worker: SearchWorker[int] = SearchWorker()
    gate, ended = threading.Event(), []

    def job(progress) -> int:
        while progress(0.5, "waiting"):
            gate.wait(0.01)
        raise SearchCancelled("search cancelled")

    def record(what: str):
        return lambda *_: ended.append(what)

    assert worker.start(job, lambda *_: None, record("done"), record("error"), record("cancel"))
    assert worker.running
    assert not worker.start(job, lambda *_: None, record("done"), record("error"),
                            record("cancel"))
    worker.cancel()
    worker.join(5.0)
    assert ended == ["cancel"] and not worker.running


@pytest.fixture(scope="module")
def app(tmp_path_factory: pytest.TempPathFactory):
    folder = tmp_path_factory.mktemp("unit")
    map_path, scan_path = synthetic_inputs(folder)
    application = start(map_path, [scan_path], port=0, out=folder / "pose.yaml")
    yield application
    application.server.stop()


def _click(app: GloblocApp, x: float, y: float) -> None:
    app._on_scene_click(SimpleNamespace(ray_origin=(x, y - 1.0, 10.0),
                                        ray_direction=(0.0, 0.1, -1.0), client=None))


def test_search_finds_the_scan_pose_and_exports_it(app: GloblocApp) -> None:
    app._on_run(SimpleNamespace(client=None))
    app.worker.join(60.0)
    assert len(app.candidates) >= 2 and app.selected == 0
    x, y, yaw = app.candidates[0].pose
    assert math.hypot(x - 3.0, y - 3.0) < 0.05 and abs(yaw - 0.4) < 0.02
    _, text = app._export_yaml()
    doc = yaml.safe_load(text)
    assert doc["pose"]["pose"]["position"]["x"] == x
    assert "ros2 topic pub --once /initialpose" in app.md_export.content


def test_click_reads_map_metres_and_selects_nearest(app: GloblocApp) -> None:
    x, y, _ = app.candidates[1].pose
    _click(app, x + 0.05, y - 0.05)
    assert app.last_click == pytest.approx((x + 0.05, y - 0.05))
    assert app.selected == 1 and app.dd_cand.value == "#2"
    assert f"{x + 0.05:.3f}" in app.md_click.content


def test_box_region_by_two_clicks(app: GloblocApp) -> None:
    app._set_mode("box", None)
    _click(app, 5.0, 4.0)
    _click(app, 1.0, 1.5)
    assert app.region == pytest.approx((1.0, 1.5, 5.0, 4.0))
    assert app._configs()[1].region == app.region
    assert app.mode == "select"


def test_manual_pose_is_refined_and_added(app: GloblocApp) -> None:
    n = len(app.candidates)
    app._set_mode("pose", None)
    _click(app, 3.1, 2.9)
    _click(app, 3.1 + math.cos(0.45), 2.9 + math.sin(0.45))
    assert len(app.candidates) == n + 1 and app.selected == n
    manual = app.candidates[-1]
    assert manual.source == "manual" and manual.covariance is not None
    assert math.hypot(manual.pose[0] - 3.0, manual.pose[1] - 3.0) < 0.05
    assert app.dd_cand.value == f"#{n + 1} (manual)"


def test_unusable_map_keeps_the_old_one(app: GloblocApp) -> None:
    before = app.grid
    empty = OccupancyMap(np.zeros((10, 10), np.int8), 0.05, (0.0, 0.0, 0.0), source="empty")
    with pytest.raises(MapError, match="no occupied cells"):
        app.set_map(empty)
    assert app.grid is before and app.candidates


def test_edt_toggle_swaps_the_images(app: GloblocApp) -> None:
    app.cb_edt.value = True
    assert app._edt_image is not None and app._edt_image.visible
    assert app._occ_image is not None and not app._occ_image.visible
    app.cb_edt.value = False
    assert app._occ_image.visible and not app._edt_image.visible


def test_run_is_guarded_and_cancel_stops_the_search(
    app: GloblocApp, monkeypatch: pytest.MonkeyPatch
) -> None:
    calls, started = [], threading.Event()

    def slow_localize(*args, progress, **kwargs):
        calls.append(1)
        while progress(0.3, "coarse grid") is not False:
            started.set()
            time.sleep(0.01)
        raise SearchCancelled("search cancelled")

    monkeypatch.setattr("app.server.localize", slow_localize)
    before = app.candidates
    app._on_run(SimpleNamespace(client=None))
    assert started.wait(5.0)
    assert app.btn_run.disabled and not app.btn_cancel.disabled
    app._on_run(SimpleNamespace(client=None))  # a second click while running
    assert app.progress.value == pytest.approx(30.0)
    app.worker.cancel()  # what the Cancel button does
    app.worker.join(5.0)
    assert calls == [1]
    assert app.md_status.content == "Search cancelled."
    assert not app.btn_run.disabled and app.btn_cancel.disabled
    assert app.candidates is before


def test_ambiguous_result_shows_a_warning(app: GloblocApp) -> None:
    from localizer import Hypotheses

    cands, hyps = app.candidates, app.hyps
    note = "candidate #2 is 80% as likely as #1: check the candidates before you choose"
    app._set_candidates(list(cands), Hypotheses(list(cands), True, note))
    assert app.md_warn.visible and note in app.md_warn.content
    app._set_candidates(list(cands), hyps)
    assert not app.md_warn.visible


# Uploads change the map and scans: these tests run last on the shared app.

STATA = Path(__file__).resolve().parents[2] / "shared/data/maps/mit_stata_basement"


def _flaser_log(n_lines: int) -> bytes:
    lines = []
    for i in range(n_lines):
        ranges = " ".join(f"{2.0 + 0.01 * ((i + b) % 7):.2f}" for b in range(181))
        lines.append(f"FLASER 181 {ranges} 1.0 2.0 0.1 1.0 2.0 0.1 {i}.5 host {i}.5")
    return ("\n".join(lines) + "\n").encode()


def test_carmen_upload_starts_with_one_scan_and_takes_a_range(app: GloblocApp) -> None:
    app.upload_scans("run.log", _flaser_log(25), None)
    assert len(app.all_scans) == 25 and len(app.used_scans) == 1
    app.set_scan_range(3, 7)
    assert [s.stamp for s in app.used_scans] == [3.5, 4.5, 5.5, 6.5, 7.5]
    app.set_scan_range(20, 99)
    assert len(app.used_scans) == 5
    assert "25 scan(s); using 20..24" in app.md_scans.content


def test_bag_upload_lists_topics_and_reads_the_chosen_one(app: GloblocApp, tmp_path: Path) -> None:
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    from tests.test_readers import LINKS, write_bag

    ts1 = get_typestore(Stores.ROS1_NOETIC)
    ts1.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms",
                                    "tf2_msgs/msg/TFMessage"))
    ts2 = get_typestore(Stores.ROS2_HUMBLE)
    bag = write_bag(tmp_path / "run.bag", "bag1", ts1, ts2, topics=("/scan", "/scan_rear"),
                    tf=LINKS, count=3)
    app.upload_scans("run.bag", bag.read_bytes(), None)
    assert app.dd_topic.visible and app.dd_topic.options == ("/scan", "/scan_rear")
    assert len(app.all_scans) == 3
    assert app.lidar_mount == pytest.approx((0.2, 0.15, math.pi / 2), abs=1e-4)
    app.choose_topic("/scan_rear", None)
    assert "/scan_rear" in app.md_scans.content


def test_bad_scan_upload_keeps_the_scans(app: GloblocApp) -> None:
    before = app.all_scans
    app.upload_scans("junk.yaml", b"just: text\n", None)
    assert app.all_scans is before


@pytest.mark.realdata
@pytest.mark.skipif(not STATA.is_dir(), reason="shared Stata map not available")
def test_map_upload_with_another_image_name_and_yaw(app: GloblocApp) -> None:
    app.upload_map_image("upload.png", (STATA / "basement_fixed.png").read_bytes(), None)
    assert app.grid.source != "basement_fixed.map.yaml"
    app.upload_map_yaml("basement_fixed.map.yaml",
                        (STATA / "basement_fixed.map.yaml").read_bytes(), None)
    assert app.grid.source == "basement_fixed.map.yaml"
    assert app.grid.origin[2] == pytest.approx(3.14)
    assert app.candidates == [] and app.region is None
    assert "origin [25.900, 48.500, 3.140]" in app.md_map.content
