"""Unit tests of the browser tool without a browser: drawing geometry, worker, the panels.

`AppState`'s transitions on their own are in `tests/test_app_state.py`.
"""

from __future__ import annotations

import dataclasses
import html
import logging
import math
import threading
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import yaml
from viser import transforms as tf

from app import scene, warmup
from app.cli import main as cli_main
from app.panels import map as map_panel_module
from app.server import start
from app.session import Session
from app.state import PROMPTS, AppState
from app.worker import SearchWorker
from localizer import (
    Candidate,
    Hypotheses,
    LaserScan,
    LocalizerError,
    MapError,
    OccupancyMap,
    SearchCancelled,
    cell_to_world,
    kernel_cache,
    save_map,
    warm_up_estimate_s,
    world_to_cell,
)
from localizer.fileio import Guard
from localizer.scans import to_echo_yaml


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
    scan_path.write_text(to_echo_yaml(simulate(grid, (3.0, 3.0, 0.4))))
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


def test_probability_colour_is_deep_for_likely_pale_for_unlikely() -> None:
    def cand(p: float) -> Candidate:
        return Candidate((0.0, 0.0, 0.0), 0.0, p, 1.0, None, False)

    assert sum(scene.probability_rgb(cand(1.0))) < 300  # dark: likely
    assert min(scene.probability_rgb(cand(1e-9))) > 190  # pale: unlikely
    assert scene.probability_rgb(cand(float("nan"))) == scene.MANUAL_RGB


@pytest.mark.parametrize(("origin", "direction", "expected"), [
    ((1.0, 2.0, 10.0), (0.0, 0.0, -1.0), (1.0, 2.0)),
    ((0.0, -1.0, 10.0), (0.0, 0.1, -1.0), (0.0, 0.0)),
    ((0.0, 0.0, 10.0), (1.0, 0.0, 0.0), None),
])
def test_ground_point_is_where_the_click_ray_meets_the_map(origin, direction, expected) -> None:
    point = scene.ground_point(origin, direction)
    assert point == (pytest.approx(expected) if expected is not None else None)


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


def server_session(map_path: Path, scan_path: Path, out: Path | None = None) -> Session:
    """One tab's session drawn on the server's shared gui and scene: the panels, no browser."""
    hub = start(map_path, [scan_path], port=0, out=out)
    session = Session(hub, hub.inputs.state(), "unit-test-tab")
    session.attach_server(hub.server)
    return session


@pytest.fixture(scope="module")
def app(tmp_path_factory: pytest.TempPathFactory):
    folder = tmp_path_factory.mktemp("unit")
    map_path, scan_path = synthetic_inputs(folder)
    session = server_session(map_path, scan_path, out=folder / "pose.yaml")
    yield session
    session.hub.server.stop()


def _click(app: Session, x: float, y: float) -> None:
    app.gestures.on_click(SimpleNamespace(ray_origin=(x, y - 1.0, 10.0),
                                          ray_direction=(0.0, 0.1, -1.0), client=None))


def _notifications(app: Session, monkeypatch: pytest.MonkeyPatch) -> list[tuple[str, str, str]]:
    """Record what the app shows as notifications (no browser is connected)."""
    shown: list[tuple[str, str, str]] = []
    monkeypatch.setattr(app, "notify", lambda client, title, body, color="red": shown.append((title, body, color)))
    return shown


def test_search_finds_the_scan_pose_and_exports_it(app: Session) -> None:
    app.search_panel.run(None)
    app.worker.join(60.0)
    state = app.state
    assert len(state.candidates) >= 2 and state.selected == 0
    x, y, yaw = state.candidates[0].pose
    assert math.hypot(x - 3.0, y - 3.0) < 0.05 and abs(yaw - 0.4) < 0.02
    _, _, text = state.export_yaml()
    doc = yaml.safe_load(text)
    assert doc["pose"]["pose"]["position"]["x"] == x
    assert "ros2 topic pub --once /initialpose" in app.export_panel.md_export.content
    assert "▶#1" in app.candidates_panel.md_table.content
    why = app.candidates_panel.md_why.content  # the map's calibration state, in the closed Why fold
    assert app.candidates_panel.fold_why.visible and why.splitlines()[-1].startswith("map: ") and "calibrat" in why


def test_click_reads_map_metres_and_selects_nearest(app: Session) -> None:
    x, y, _ = app.state.candidates[1].pose
    _click(app, x + 0.05, y - 0.05)
    assert app.state.last_click == pytest.approx((x + 0.05, y - 0.05))
    assert app.state.selected == 1 and app.candidates_panel.dd_cand.value == "#2"
    assert f"{x + 0.05:.3f}" in app.map_panel.md_click.content
    assert "Candidate #2" in app.export_panel.md_summary.content  # the export text follows


def test_box_region_by_two_clicks(app: Session) -> None:
    prompt = app.search_panel.html_prompt
    app.set_mode("box", None)
    assert prompt.visible and PROMPTS["box"][0] in html.unescape(prompt.content)
    assert "cursor:crosshair" in prompt.content  # the scene's cursor says it too
    _click(app, 5.0, 4.0)
    assert prompt.visible and PROMPTS["box"][1] in html.unescape(prompt.content)
    _click(app, 1.0, 1.5)
    assert not prompt.visible
    assert app.state.region == pytest.approx((1.0, 1.5, 5.0, 4.0))
    assert app.state.settings().search.region == app.state.region
    assert app.state.mode == "select"
    assert app.search_panel.dd_region.value == "Box"


def test_manual_pose_on_a_candidate_merges_into_it(app: Session, monkeypatch: pytest.MonkeyPatch) -> None:
    shown = _notifications(app, monkeypatch)
    n = len(app.state.candidates)
    app.select(1)
    app.set_mode("pose", None)
    prompt = app.candidates_panel.html_prompt
    assert prompt.visible and PROMPTS["pose"][0] in html.unescape(prompt.content)
    _click(app, 3.1, 2.9)
    assert PROMPTS["pose"][1] in html.unescape(prompt.content)
    _click(app, 3.1 + math.cos(0.45), 2.9 + math.sin(0.45))
    assert not prompt.visible and app.state.mode == "select"
    # Refined, it lands on #1 (3, 3, 0.4): the same hypothesis, so #1 is selected, not added.
    assert len(app.state.candidates) == n and app.state.selected == 0
    assert shown and shown[-1][0] == "Same as #1" and "0.5 m and 20°" in shown[-1][1]


def test_manual_pose_elsewhere_is_refined_and_added(app: Session) -> None:
    n = len(app.state.candidates)
    app.set_mode("pose", None)
    _click(app, 3.1, 2.9)  # the same place, facing the other way: a distinct hypothesis
    _click(app, 3.1 - math.cos(0.45), 2.9 - math.sin(0.45))
    assert len(app.state.candidates) == n + 1 and app.state.selected == n
    manual = app.state.candidates[-1]
    assert manual.source == "manual"
    assert app.candidates_panel.dd_cand.value == f"#{n + 1} (manual)"
    app.state.candidates = app.state.candidates[:n]  # leave the search's candidates to the next tests
    app.select(0)
    app.refresh_candidates()


def test_unusable_map_keeps_the_old_one(app: Session) -> None:
    before = app.state.grid
    empty = OccupancyMap(np.zeros((10, 10), np.int8), 0.05, (0.0, 0.0, 0.0), source="empty")
    with pytest.raises(MapError, match="no occupied cells"):
        app.set_map(empty)
    assert app.state.grid is before and app.state.candidates


def test_edt_toggle_swaps_the_images(app: Session) -> None:
    panel = app.map_panel
    panel.cb_edt.value = True
    assert panel._edt_image is not None and panel._edt_image.visible
    assert panel._occ_images and not any(image.visible for image in panel._occ_images.values())
    panel.cb_edt.value = False
    assert [image.visible for image in panel._occ_images.values()].count(True) == 1 and not panel._edt_image.visible


def test_the_occupancy_image_shown_keeps_a_wall_at_every_zoom(app: Session) -> None:
    """Zoomed out, the image shown is min-pooled so that a one-cell wall is still black."""
    panel, res = app.map_panel, app.state.grid.resolution
    panel.show_zoom(res / 2)  # zoomed in: the map's own cells
    assert panel._pool == 1
    panel.show_zoom(res * 3)  # a cell under a third of a pixel
    assert panel._pool == 4 and panel._occ_images[4].visible and not panel._occ_images[1].visible
    data = np.zeros((9, 9), np.int8)
    data[4, :] = 100  # a wall one cell thick
    pooled = scene.occupancy_rgb(OccupancyMap(data, 0.05, (0.0, 0.0, 0.0)), 4)
    assert pooled.shape == (3, 3, 3) and (pooled[1, :, 0] == 0).all() and (pooled[0, :, 0] == 255).all()
    corridor = np.full((8, 8), -1, np.int8)
    corridor[:, 3] = 0  # a free corridor one cell wide through unknown space stays white
    assert (scene.occupancy_rgb(OccupancyMap(corridor, 0.05, (0.0, 0.0, 0.0)), 4)[:, 0, 0] == 255).all()
    assert (scene.occupancy_rgb(OccupancyMap(np.full((8, 8), -1, np.int8), 0.05, (0.0, 0.0, 0.0)), 4) == 205).all()
    panel.show_zoom(None)


def test_run_is_guarded_and_cancel_stops_the_search(
    app: Session, monkeypatch: pytest.MonkeyPatch
) -> None:
    calls, started = [], threading.Event()

    def slow_localize(*args, progress, **kwargs):
        calls.append(1)
        while progress(0.3, "coarse grid") is not False:
            started.set()
            time.sleep(0.01)
        raise SearchCancelled("search cancelled")

    monkeypatch.setattr("app.panels.search.localize", slow_localize)
    shown = _notifications(app, monkeypatch)
    panel = app.search_panel
    before = app.state.candidates
    panel.run(None)
    assert started.wait(5.0)
    assert panel.btn_run.disabled and panel.btn_cancel.visible
    panel.run(None)  # a second click while running
    assert ("Search running", "Wait for it or press Cancel.", "yellow") in shown
    assert panel.progress.value == pytest.approx(30.0)
    app.worker.cancel()  # what the Cancel button does
    app.worker.join(5.0)
    assert calls == [1]
    assert panel.md_status.content == "Search cancelled."
    assert not panel.btn_run.disabled and not panel.btn_cancel.visible
    assert app.state.candidates is before


def test_bad_settings_are_rejected_at_run(app: Session, monkeypatch: pytest.MonkeyPatch) -> None:
    shown = _notifications(app, monkeypatch)
    panel = app.search_panel
    panel.num_sr.value, panel.num_sm.value = 0.0, 0.0
    try:
        panel.run(None)
        assert shown and shown[0][0] == "Settings rejected" and "cannot both be 0" in shown[0][1]
        assert not app.worker.running
    finally:
        panel.num_sr.value, panel.num_sm.value = 0.03, 0.05
    assert app.state.inputs.sigma_r == 0.03  # the widgets write the state


def test_ambiguous_result_shows_a_warning(app: Session) -> None:
    cands = list(app.state.candidates)
    note = "candidate #2 is 80% as likely as #1: check the candidates before you choose"
    app.state.set_result(Hypotheses(cands, True, note))
    app.refresh_candidates()
    warn = app.candidates_panel.md_warn
    assert warn.visible and "⚠ Ambiguous:" in warn.content and note[1:] in warn.content
    app.state.set_result(Hypotheses(cands, False))
    app.refresh_candidates()
    assert warn.visible and "⚠" not in warn.content and "One clear answer" in warn.content


# Races and start-up, each on a fresh app of its own.


@pytest.fixture
def fresh(tmp_path: Path):
    map_path, scan_path = synthetic_inputs(tmp_path)
    session = server_session(map_path, scan_path)
    yield session
    session.worker.cancel()
    session.worker.join(10.0)
    session.hub.server.stop()


def test_map_uploads_on_two_threads_load_the_map_once(
    fresh: Session, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    yaml_path = save_map(room(0.3), tmp_path / "other" / "map.yaml")
    yaml_bytes = yaml_path.read_bytes()
    image_bytes = (yaml_path.parent / yaml.safe_load(yaml_bytes)["image"]).read_bytes()
    loaded, errors = [], []
    monkeypatch.setattr(fresh, "set_map", lambda grid: loaded.append(grid))

    pending = ("pending_yaml", "pending_image")

    class SwitchOnPending(AppState):
        """Let the other upload thread run after each read or write of a pending file."""

        def __getattribute__(self, name: str):
            value = super().__getattribute__(name)
            if name in pending:
                time.sleep(0.001)
            return value

        def __setattr__(self, name: str, value: object) -> None:
            super().__setattr__(name, value)
            if name in pending:
                time.sleep(0.001)

    monkeypatch.setattr(fresh.state, "__class__", SwitchOnPending)
    # Both files finish their checks at the same moment, then store and test the pair.
    gate = threading.Barrier(2)
    for name in ("parse_map_yaml", "decode_image"):
        real = getattr(map_panel_module, name)
        monkeypatch.setattr(map_panel_module, name, lambda *a, _real=real: (_real(*a), gate.wait(5.0))[0])

    def upload(call, *args) -> None:
        try:
            call(*args, None)
        except BaseException as err:  # an assert or a double load would land here
            errors.append(err)

    panel = fresh.map_panel
    rounds = 20
    for _ in range(rounds):
        threads = [threading.Thread(target=upload, args=(panel.upload_map_yaml, "map.yaml", yaml_bytes)),
                   threading.Thread(target=upload, args=(panel.upload_map_image, "map.pgm", image_bytes))]
        for t in threads:
            t.start()
        for t in threads:
            t.join(10.0)
    assert not errors
    assert len(loaded) == rounds  # each pair loads exactly once, whichever file comes last
    assert fresh.state.pending_yaml is None and fresh.state.pending_image is None
    assert loaded[0].origin[2] == pytest.approx(0.3)


def test_search_result_for_a_replaced_map_is_dropped(
    fresh: Session, monkeypatch: pytest.MonkeyPatch
) -> None:
    started, gate, seen = threading.Event(), threading.Event(), []

    def stale_localize(prepared, scans, settings, *, T_base_lidar, progress, profile="auto"):
        seen.append(prepared)
        started.set()
        gate.wait(10.0)  # ignores the cancel that set_map sends, as a slow kernel would
        cand = Candidate((3.0, 3.0, 0.4), 1.0, 1.0, 1.0, np.eye(3) * 1e-4, True)
        return Hypotheses([cand], False)

    monkeypatch.setattr("app.panels.search.localize", stale_localize)
    old_prepared, old_grid = fresh.state.prepared, fresh.state.grid
    fresh.search_panel.run(None)
    assert started.wait(30.0)
    assert seen == [old_prepared] and seen[0].grid is old_grid  # the grid and field of one map
    fresh.set_map(room(0.5))
    gate.set()
    fresh.worker.join(10.0)
    assert fresh.state.candidates == [] and fresh.state.selected is None
    assert "map changed" in fresh.search_panel.md_status.content
    assert not fresh.search_panel.btn_run.disabled


def test_run_waits_for_the_warm_up_and_can_be_cancelled_meanwhile(
    fresh: Session, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(warmup, "KERNELS_WARM", threading.Event())  # a warm-up still running
    monkeypatch.setattr(warmup, "expected_s", lambda: 2.0)  # the library says: a load from the cache
    calls = []
    monkeypatch.setattr("app.panels.search.localize", lambda *a, **k: calls.append(1))
    status = fresh.search_panel.md_status
    fresh.search_panel.run(None)
    deadline = time.monotonic() + 5.0
    while "Loading the search kernels" not in status.content and time.monotonic() < deadline:
        time.sleep(0.01)
    assert "Loading the search kernels (about 2 s" in status.content
    assert fresh.search_panel.progress.animated
    fresh.worker.cancel()
    fresh.worker.join(5.0)
    assert status.content == "Search cancelled." and calls == []


def test_warm_up_loads_the_kernels_and_never_raises(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    warmup.start_warm_up()  # a no-op when an app already started it
    assert warmup.KERNELS_WARM.wait(60.0)
    t0 = time.perf_counter()
    warmup.warm_up_kernels()  # the real tiny search, kernels already loaded
    assert time.perf_counter() - t0 < 5.0

    def broken(*args, **kwargs):
        raise RuntimeError("kernel cache unreadable")

    monkeypatch.setattr("localizer.api.localize", broken)
    with caplog.at_level(logging.WARNING):
        warmup.warm_up_kernels()
    assert "warm-up failed" in caplog.text
    assert warmup.KERNELS_WARM.is_set()


def test_start_up_leaves_the_distance_image_for_later(fresh: Session) -> None:
    panel = fresh.map_panel
    assert panel._edt_image is None  # no JPEG encoded until the toggle is switched on
    panel.cb_edt.value = True
    assert panel._edt_image is not None and panel._edt_image.visible


def test_export_text_without_a_selection(fresh: Session) -> None:
    fresh.select(None)
    assert fresh.export_panel.md_summary.content == "Nothing to export yet: select a candidate."
    assert fresh.export_panel.btn_export.disabled
    with pytest.raises(LocalizerError, match="no candidate selected"):
        fresh.state.export_yaml()


def test_export_of_a_candidate_without_covariance_fails(
    fresh: Session, monkeypatch: pytest.MonkeyPatch
) -> None:
    shown = _notifications(fresh, monkeypatch)
    flat = Candidate((3.0, 3.0, 0.4), 1.0, 1.0, 1.0, None, False, "flat along x")
    fresh.state.set_result(Hypotheses([flat], False))
    fresh.refresh_candidates()
    panel = fresh.export_panel
    assert panel.md_summary.content.startswith("Nothing to export: Candidate #1 is not pinned down")
    assert "flat along x" in panel.md_export.content  # the technical text, in the Details fold
    panel.export(None)
    assert len(shown) == 1 and shown[0][0] == "No covariance to export" and shown[0][2] == "red"
    assert "not pinned down" in shown[0][1] and "flat along x" not in shown[0][1]
    assert "flat along x" in fresh.messages.md_detail.content and fresh.messages.fold.visible


def test_pose_mode_without_scans_is_refused(fresh: Session, monkeypatch: pytest.MonkeyPatch) -> None:
    shown = _notifications(fresh, monkeypatch)
    fresh.state.set_scans([], "")
    fresh.set_mode("pose", None)
    assert fresh.state.mode == "select"
    assert shown == [("No scans", "Upload scans before setting a pose (Scans, below).", "red")]


# Uploads change the map and scans: these tests run last on the shared app.

STATA = Path(__file__).resolve().parents[2] / "shared/data/maps/mit_stata_basement"


def _flaser_log(n_lines: int) -> bytes:
    lines = []
    for i in range(n_lines):
        ranges = " ".join(f"{2.0 + 0.01 * ((i + b) % 7):.2f}" for b in range(181))
        lines.append(f"FLASER 181 {ranges} 1.0 2.0 0.1 1.0 2.0 0.1 {i}.5 host {i}.5")
    return ("\n".join(lines) + "\n").encode()


def test_carmen_upload_starts_with_one_scan_and_takes_a_range(app: Session) -> None:
    app.scans_panel.upload_scans("run.log", _flaser_log(25), None)
    state = app.state
    assert len(state.scans) == 25 and len(state.used_scans) == 1
    app.scans_panel.set_range(3, 7)
    assert [s.stamp for s in state.used_scans] == [3.5, 4.5, 5.5, 6.5, 7.5]
    app.scans_panel.set_range(20, 99)
    assert len(state.used_scans) == 5
    assert "25 scan(s); using 21..25" in app.scans_panel.md_scans.content  # shown 1-based, as --span
    assert (app.scans_panel.num_first.value, app.scans_panel.num_last.value) == (21, 25)
    assert "numbered **1..25**" in app.scans_panel.md_range.content


def test_bag_upload_lists_topics_and_reads_the_chosen_one(app: Session, tmp_path: Path) -> None:
    from tests.test_scans_bag import LINKS, ros1_store, ros2_store, write_bag

    bag = write_bag(tmp_path / "run.bag", "bag1", ros1_store(), ros2_store(), topics=("/scan", "/scan_rear"),
                    tf=LINKS, count=3)
    panel = app.scans_panel
    panel.upload_scans("run.bag", bag.read_bytes(), None)
    assert panel.dd_topic.visible and panel.dd_topic.options == ("/scan", "/scan_rear")
    assert len(app.state.scans) == 3
    assert app.state.mount == pytest.approx((0.2, 0.15, math.pi / 2), abs=1e-4)
    assert panel.num_lx.value == pytest.approx(0.2)
    panel.choose_topic("/scan_rear", None)
    assert "/scan_rear" in panel.md_scans.content


def test_scan_warnings_are_shown_in_yellow(app: Session, monkeypatch: pytest.MonkeyPatch) -> None:
    shown = _notifications(app, monkeypatch)
    ranges = ", ".join(["2.0"] * 100)
    odd = (f"angle_min: -1.5\nangle_max: 1.5\nangle_increment: 0.01\nrange_min: 0.1\n"
           f"range_max: 10.0\nranges: [{ranges}]\n---\n").encode()
    app.scans_panel.upload_scans("odd.yaml", odd, None)
    assert [t for t, _, _ in shown] == ["Scans loaded", "Scan warning"]
    assert "ranges length that does not match" in shown[1][1] and shown[1][2] == "yellow"
    assert app.state.scan_warnings == (shown[1][1],)


def test_bad_scan_upload_keeps_the_scans(app: Session) -> None:
    before = app.state.scans
    app.scans_panel.upload_scans("junk.yaml", b"just: text\n", None)
    assert app.state.scans is before


def test_a_lidar_mount_out_of_range_is_refused_and_the_old_one_kept(
    app: Session, monkeypatch: pytest.MonkeyPatch
) -> None:
    shown = _notifications(app, monkeypatch)
    before = app.state.mount
    panel = app.scans_panel
    panel.num_lx.value = 1e300
    panel._on_mount_edit(SimpleNamespace(client=object()))
    assert app.state.mount == before and shown and shown[-1][0] == "Lidar mount rejected"
    assert "lidar mount x and y must lie in [-100, 100] m" in shown[-1][1] and "\n" not in shown[-1][1]
    assert panel.num_lx.value == before[0]  # the widget shows the mount in use again


def test_a_map_the_page_cannot_draw_keeps_the_old_one(app: Session) -> None:
    before = app.state.prepared
    data = np.zeros((2, 100_010), np.int8)  # 100 m cells (the largest a map may have): 10 000 km wide
    data[0, :] = 100
    with pytest.raises(MapError, match="beyond the 1e\\+07 m that can be drawn"):
        app.set_map(OccupancyMap(data, 100.0, (0.0, 0.0, 0.0), source="huge.yaml"))
    assert app.state.prepared is before


def test_a_failing_callback_becomes_one_notification_line(app: Session, monkeypatch: pytest.MonkeyPatch) -> None:
    shown = _notifications(app, monkeypatch)

    def broken(_: object) -> None:
        raise OverflowError("can't serialize ints\nsecond line")

    assert app.guard(broken)(None) is None  # no exception reaches viser
    title, body, color = shown[-1]
    assert title == "Something went wrong" and color == "red"
    assert body == "The page keeps what it had. internal error (OverflowError: can't serialize ints second line)"


@pytest.mark.realdata
@pytest.mark.skipif(not STATA.is_dir(), reason="shared Stata map not available")
def test_map_upload_with_another_image_name_and_yaw(app: Session) -> None:
    panel = app.map_panel
    panel.upload_map_image("upload.png", (STATA / "basement_fixed.png").read_bytes(), None)
    assert app.state.grid.source != "basement_fixed.map.yaml"
    panel.upload_map_yaml("basement_fixed.map.yaml",
                          (STATA / "basement_fixed.map.yaml").read_bytes(), None)
    assert app.state.grid.source == "basement_fixed.map.yaml"
    assert app.state.grid.origin[2] == pytest.approx(3.14)
    assert app.state.candidates == [] and app.state.region is None
    assert "origin [25.900, 48.500, 3.140]" in panel.md_map.content


def _export_to(app: Session, out: Path, monkeypatch: pytest.MonkeyPatch,
               force: bool = False) -> list[tuple[str, str, str]]:
    """Export the selected pose with ``serve --out out`` (and ``--force``): what the page says."""
    if not app.state.candidates:
        app.search_panel.run(None)
        app.worker.join(60.0)
    app.state.selected = 0
    guard = app.hub.out_guard  # serve's own guard of its inputs (`localizer.cli.pose_guard`)
    assert guard is not None and not guard.force
    monkeypatch.setattr(app.export_panel, "out", out)
    monkeypatch.setattr(app.export_panel, "out_guard", dataclasses.replace(guard, force=force))
    shown = _notifications(app, monkeypatch)
    app.export_panel.export(None, confirmed=True)
    return shown


def test_a_guarded_export_refuses_a_foreign_file_in_one_line(
    app: Session, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    foreign = tmp_path / "notes.txt"
    foreign.write_text("my notes\n")
    ((title, body, colour),) = _export_to(app, foreign, monkeypatch)
    assert foreign.read_text() == "my notes\n"
    assert title == "Pose not saved" and colour == "red" and "\n" not in body
    assert body.startswith(f"Could not write {foreign}: exists and is not a pose file") and "--force" in body
    assert "Select a candidate" not in body
    ((title, _, colour),) = _export_to(app, foreign, monkeypatch, force=True)  # serve --force
    assert title == "Pose exported" and colour == "green" and "pose:" in foreign.read_text()
    ((title, _, _),) = _export_to(app, foreign, monkeypatch)  # now globloc's own pose file: replaced
    assert title == "Pose exported"


def test_an_export_never_replaces_an_input_of_serve(app: Session, monkeypatch: pytest.MonkeyPatch) -> None:
    guard = app.hub.out_guard
    assert guard is not None
    for flag, path in guard.inputs:  # the map YAML, its image and the scan
        before = Path(path).read_bytes()
        ((title, body, _),) = _export_to(app, Path(path), monkeypatch, force=True)
        assert title == "Pose not saved" and f"is an input of this command ({flag} {path})" in body
        assert Path(path).read_bytes() == before


def test_serve_threads_force_to_every_export(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    map_path, scan_path = synthetic_inputs(tmp_path)
    seen: dict[str, object] = {}
    monkeypatch.setattr("app.server.serve", lambda *a, **k: seen.update(k))
    monkeypatch.setattr("app.warmup.start_warm_up", lambda: None)
    out = tmp_path / "notes.txt"
    out.write_text("mine\n")
    assert cli_main(["serve", "--map", str(map_path), "--scan", str(scan_path), "--port", "0",
                     "--out", str(out), "--force"]) == 0
    guard = seen["out_guard"]
    assert isinstance(guard, Guard) and guard.force and seen["out"] == out
    assert ("--map", map_path) in guard.inputs and ("--scan", scan_path) in guard.inputs


def test_the_page_says_the_library_s_warm_up_estimate(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(kernel_cache, "cached_fraction", lambda: 0.0)
    estimate = warm_up_estimate_s()
    assert estimate == kernel_cache.LOAD_S + kernel_cache.COMPILE_S
    assert not hasattr(warmup, "COMPILE_S")  # one estimate: the library's
    monkeypatch.setattr(warmup, "expected_s", warm_up_estimate_s)
    assert f"about {estimate - 10.0:.0f} s to go" in warmup.preparing_text(10.0)
    assert f"about {estimate - 10.0:.0f} s to go" in warmup.waiting_text(10.0)
    monkeypatch.setattr(kernel_cache, "cached_fraction", lambda: 1.0)
    assert f"Preparing the search (about {kernel_cache.LOAD_S:.0f} s)" in warmup.preparing_text(0.5)
    assert "busy machine" in warmup.preparing_text(60.0)
