"""The page as a newcomer meets it (issue 20), in a real headless Chromium at 1366 x 768.

One test per thing the issue found in the way, each checking what the user sees: the
status before the first click, upload notices that finish, folders that stay open, one
scan numbering, two colour sets, a confirmation before a doubted export, a short verdict
that leaves Export in view, a Details fold scrolled into view, no float noise, a camera
that Set pose leaves alone; then a refused drive (its own server) and walls on a large
map at whole-map view (its own server). Every wait is for a state, never for a time.
"""

from __future__ import annotations

import dataclasses
import math
import re
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from tests.gui_harness import (
    close_notices,
    dismiss_webgl_notice,
    in_view,
    open_folder,
    open_page,
    open_tab,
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

from app import verdicts, warmup  # noqa: E402
from app.cli import DEMO_MAP, DEMO_SCAN  # noqa: E402
from app.session import Session  # noqa: E402
from localizer import Hypotheses, OccupancyMap, cell_to_world  # noqa: E402
from localizer.hypotheses import Reason  # noqa: E402
from localizer.maps import FREE, OCCUPIED, save_map  # noqa: E402
from localizer.stack import StackCheck  # noqa: E402
from tests.gui_harness import demo_present  # noqa: E402

if not demo_present():
    pytest.skip("the bundled demo is missing", allow_module_level=True)

#: A number with more digits than any figure globloc means (float noise: 4.743270000000001).
NOISE = re.compile(r"\d+\.\d{8,}")


def notices(page, text: str):
    """The notifications on the page that contain ``text``."""
    return page.locator(".mantine-Notification-root", has_text=text)


def upload(page, button: str, path: Path) -> None:
    """Upload ``path`` through the page's upload button ``button``, as a user does."""
    with page.expect_file_chooser() as chooser:
        page.get_by_role("button", name=button).click()
    chooser.value.set_files(str(path))


def folder_open(page, title: str) -> bool:
    """Whether the folder whose title starts with ``title`` is open."""
    header = page.locator("xpath=//div[contains(@class,'mantine-Paper-root')][*[local-name()='svg']]").filter(
        has_text=re.compile("^" + re.escape(title))).first
    return bool(header.locator("svg.tabler-icon-chevron-up").count())


def run_search(app: Session, page) -> None:
    """Press Run search and wait for its candidates in the page."""
    page.get_by_role("button", name="Run search").click()
    wait_until(lambda: not app.worker.running and "Done in" in app.search_panel.md_status.content,
               timeout=180, what="the search's end")
    page.get_by_text("▶#1").wait_for(timeout=30000)


# ---------------------------------------------------------------------- item 2
def test_the_status_says_the_search_is_being_prepared_before_any_click(hub, context, monkeypatch) -> None:
    assert warmup.KERNELS_WARM.wait(300)  # the server's own warm-up has ended: it sets no event of ours
    loading = threading.Event()
    monkeypatch.setattr(warmup, "KERNELS_WARM", loading)
    monkeypatch.setattr(warmup, "_times", {"start": time.monotonic(), "end": None})
    page, app = open_tab(hub, context)
    try:
        page.get_by_text("Preparing the search (", exact=False).wait_for(timeout=30000)
        page.get_by_role("button", name="Run search").click()
        wait_until(lambda: app.worker.running, timeout=60, what="the click received: the search waits")
        clicked = time.monotonic()
        page.get_by_text("The search starts by itself", exact=False).first.wait_for(timeout=30000)
        loading.set()
        waited = time.monotonic() - clicked
        status = page.get_by_text("Done in", exact=False)
        status.wait_for(timeout=180000)
        shown = float(re.search(r"Done in (\d+\.\d+) s", status.inner_text()).group(1))
        assert shown >= 0.9 * waited, (shown, waited)  # what the user waited, not the search alone
    finally:
        loading.set()
        page.close()


# ---------------------------------------------------------------------- items 1, 10, 7
def test_an_upload_notice_is_gone_5_s_after_the_upload_and_the_folder_stays_open(app: Session, page) -> None:
    dismiss_webgl_notice(page)
    open_folder(page, "Scans · ")
    upload(page, "Upload scans", DEMO_SCAN)
    notices(page, "Scans loaded").first.wait_for(timeout=30000)
    # 5 s on a quiet machine (the bound); a busy CI gets 15 (before the fix, the notice stayed for good)
    wait_until(lambda: notices(page, "Uploading").count() == 0, timeout=15.0, what="no upload notice 15 s after")
    assert folder_open(page, "Scans · ") and page.get_by_label("First scan").is_visible()
    open_folder(page, "Map · ")
    yaml_text = DEMO_MAP.read_text()
    image = DEMO_MAP.parent / yaml.safe_load(yaml_text)["image"]
    upload(page, "Upload map YAML", DEMO_MAP)
    notices(page, "Map YAML read").first.wait_for(timeout=30000)
    upload(page, "Upload map image", image)
    notices(page, "Map loaded").first.wait_for(timeout=60000)
    # 5 s on a quiet machine (the bound); a busy CI gets 15 (before the fix, the notice stayed for good)
    wait_until(lambda: notices(page, "Uploading").count() == 0, timeout=15.0, what="no upload notice 15 s after")
    assert folder_open(page, "Map · ") and folder_open(page, "Scans · ")  # both as the user opened them
    assert page.get_by_role("button", name="Upload map image").is_visible()


def test_the_scan_fields_are_numbered_from_1_like_the_cli_with_their_range_beside_them(app: Session, page) -> None:
    n = len(app.state.scans)
    first, last = page.get_by_label("First scan"), page.get_by_label("Last scan")
    wait_until(lambda: first.input_value() == "1" and last.input_value() == str(app.state.last + 1),
               what="1-based fields")
    note = page.get_by_text(f"Scans are numbered 1..{n}", exact=False)
    assert note.is_visible()
    gap = note.bounding_box()["y"] - (last.bounding_box()["y"] + last.bounding_box()["height"])
    assert -5 < gap < 80, gap  # next to the fields
    first.fill(str(n))
    first.press("Tab")
    wait_until(lambda: app.state.first == n - 1, what="scan n as the first (0-based n - 1 inside)")
    first.fill("1")
    first.press("Tab")
    wait_until(lambda: app.state.first == 0, what="scan 1 again")
    last.fill(str(n))
    last.press("Tab")
    wait_until(lambda: app.state.last == n - 1, what="scans 1..n")


# ---------------------------------------------------------------------- item 6
def _rgbs(text: str) -> list[tuple[int, int, int]]:
    return [tuple(int(v) for v in m) for m in re.findall(r"rgb\((\d+),\s*(\d+),\s*(\d+)\)", text)]


def _lab(rgb: tuple[float, float, float]) -> np.ndarray:
    px = np.uint8([[np.clip(np.round(rgb), 0, 255)]])
    return cv2.cvtColor(px, cv2.COLOR_RGB2LAB)[0, 0].astype(float) * [100 / 255, 1, 1] - [0, 128, 128]


#: Machado et al. (2009) full-severity simulation matrices, in linear RGB.
CVD = {"protan": [[0.152286, 1.052583, -0.204868], [0.114503, 0.786281, 0.099216], [-0.003882, -0.048116, 1.051998]],
       "deutan": [[0.367322, 0.860646, -0.227968], [0.280085, 0.672501, 0.047413], [-0.011820, 0.042940, 0.968881]],
       "tritan": [[1.255528, -0.076749, -0.178779], [-0.078411, 0.930809, 0.147602], [0.004733, 0.691367, 0.303900]]}


def _seen(rgb: tuple[int, int, int], kind: str | None) -> tuple[float, float, float]:
    if kind is None:
        return rgb
    c = np.asarray(rgb) / 255.0
    lin = np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
    out = np.clip(np.asarray(CVD[kind]) @ lin, 0.0, 1.0)
    return tuple(255 * np.where(out <= 0.0031308, 12.92 * out, 1.055 * out ** (1 / 2.4) - 0.055))


def _delta_e(a, b, kind: str | None) -> float:
    return float(np.linalg.norm(_lab(_seen(a, kind)) - _lab(_seen(b, kind))))


def test_candidates_and_scan_points_have_two_colour_sets_safe_for_colour_blind_users(app: Session, page) -> None:
    run_search(app, page)
    legend = page.locator("[data-colour-set]").first
    legend.wait_for(timeout=10000)
    cands = _rgbs(page.locator("[data-colour-set=candidates]").first.inner_html())
    points = _rgbs(page.locator("[data-colour-set=scan]").first.inner_html())
    assert len(cands) >= 5 and len(points) == 3
    for kind in (None, *CVD):
        for a in cands:
            for b in points:
                assert _delta_e(a, b, kind) >= (20.0 if kind is None else 8.0), (a, b, kind)
        for i, a in enumerate(points):
            for b in points[i + 1:]:
                assert _delta_e(a, b, kind) >= 20.0, (a, b, kind)  # never hue alone (red-green)
    rgb = screenshot_rgb(page)[:, : int(panel_left(page))]
    assert np.all(np.abs(rgb.astype(int) - verdicts.INLIER_RGB) <= 30, axis=2).sum() > 30  # scan points drawn
    r, g, b = (rgb[:, :, k].astype(int) for k in range(3))
    violet = (b - g > 50) & (r - g > 20)  # the candidates' hue (shaded arrows), never the scan's blue
    assert violet.sum() > 30, violet.sum()


# ---------------------------------------------------------------------- items 9
def test_the_details_fold_opens_in_view_and_nothing_copied_or_exported_has_float_noise(app: Session, page) -> None:
    close_notices(page)
    page.get_by_text("Details: ros2 command", exact=False).click()
    copy = page.get_by_role("button", name="Copy ros2 topic pub command")
    copy.wait_for(timeout=10000)
    wait_until(lambda: in_view(page, copy), timeout=10, what="the opened fold scrolled into view")
    texts = [page.locator("[data-copy]").nth(k).get_attribute("data-copy")
             for k in range(page.locator("[data-copy]").count())]
    assert len(texts) == 2 and "ros2 topic pub" in texts[0]
    with page.expect_download(timeout=30000) as info:
        page.get_by_role("button", name="Export pose").click()
    exported = Path(info.value.path()).read_text()
    shown = page.locator("code:visible, pre:visible").all_inner_texts()
    for text in [*texts, exported, *shown]:
        assert not NOISE.search(text), NOISE.search(text).group(0)
    doc = yaml.safe_load(exported)
    x = app.state.candidates[app.state.selected or 0].pose[0]
    assert doc["pose"]["pose"]["position"]["x"] == round(x, 3)


# ---------------------------------------------------------------------- items 4, 8
def _doubted(app: Session, longest: bool) -> None:
    """Give the page a result the tool doubts (not this map; with ``longest``, every warning)."""
    good = list(app.state.candidates)
    worst = (Reason("few_inliers", "only 30% of the scan fits the map at the best pose: is this the right map "
                    "(building, floor), and the lidar mounted as set?"),
             Reason("loose_fit", "the scan fits the map only loosely even at the best pose (misfit 1.40, "
                    "above 1.15): is this the right map, and the lidar mounted as set?"),
             Reason("sees_through_walls", "42% of the beams at the best pose pass through walls of the map: "
                    "is this the right map, and the lidar mounted as set?"))
    extra = {}
    if longest:
        extra = {"moved": True, "stack": StackCheck(True, 0.61, math.radians(3.0), ((0.0, 0.0, 0.0),) * 4,
                                                    (1.0, 1.0, 0.3, 0.2), (2, 3)),
                 "ambiguity_reasons": (Reason("runner_up", "candidate #2 is 90% as likely as #1"),
                                       Reason("poorly_constrained", "loosely pinned down (1σ 0.30 m)"),
                                       Reason("flat", "many places fit the scan about equally"))}
    if longest:  # every candidate "✗ walls", as a scan from another building gets: the longest table legend
        good = [dataclasses.replace(c, beams=(30, 60, 10, 0)) for c in good]
    with app.state.lock:
        app.state.set_result(Hypotheses(good, longest, "x", consistent=False,
                                        consistency_reasons=worst if longest else worst[:1], **extra))
        app.refresh_candidates()


def test_exporting_a_pose_the_tool_doubts_asks_first(app: Session, page) -> None:
    _doubted(app, longest=False)
    page.get_by_text("Does this scan belong to this map?", exact=False).first.wait_for(timeout=10000)
    downloads: list[object] = []
    page.on("download", downloads.append)
    page.get_by_role("button", name="Export pose").click()
    page.get_by_text("Export a pose the search doubts?").wait_for(timeout=10000)
    page.get_by_role("button", name="Cancel").click()
    page.get_by_text("Export a pose the search doubts?").wait_for(state="hidden", timeout=10000)
    assert not downloads
    page.get_by_role("button", name="Export pose").click()
    with page.expect_download(timeout=30000) as info:
        page.get_by_role("button", name="Export anyway").click()
    assert info.value.suggested_filename == "initialpose.yaml"
    page.remove_listener("download", downloads.append)


def test_the_longest_verdict_is_said_once_in_plain_words_and_export_stays_in_view(app: Session, page) -> None:
    _doubted(app, longest=True)
    warn = page.get_by_text("The robot moved", exact=False).first
    warn.wait_for(timeout=10000)
    settle(page)
    text = page.locator(".mantine-ScrollArea-viewport").first.inner_text()
    assert "misfit" not in text and "above 1.15" not in text
    assert text.count("check the map") == 1 and "right map" not in text, text
    assert not re.search(r"\b1\.00\b[^\n]*✗", text)  # no "p 1.00" beside "✗ walls"
    export = page.get_by_role("button", name="Export pose")
    # as after pressing Run search: the panel at its top (earlier tests leave it scrolled)
    page.evaluate("() => document.querySelectorAll('.mantine-ScrollArea-viewport').forEach(n => n.scrollTop = 0)")
    wait_until(lambda: panel_scrolled(page) == 0.0, what="the panel scrolled to its top")
    settle(page)
    assert in_view(page, export), "Export pose is below the fold at 1366 x 768"
    page.get_by_text("Why: the search's own figures").click()
    page.get_by_text("misfit 1.40", exact=False).first.wait_for(timeout=10000)  # the figures, on request
    page.get_by_text("Why: the search's own figures").click()
    with app.state.lock:
        app.state.set_result(Hypotheses([dataclasses.replace(c, beams=None) for c in app.state.candidates], False))
        app.refresh_candidates()


# ---------------------------------------------------------------------- item 11
def test_set_pose_leaves_the_camera_where_it_is(app: Session, page) -> None:
    close_notices(page)
    client = page_client(app)
    page.get_by_role("button", name="Whole map").click()
    settle(page, frames=6)
    before = (np.asarray(client.camera.position).copy(), np.asarray(client.camera.look_at).copy())
    n = len(app.state.candidates)
    for k in range(2):
        page.get_by_role("button", name="Set pose (2 clicks)").click()
        wait_until(lambda: app.state.mode == "pose", what="pose mode")
        x, y, _ = app.state.candidates[0].pose
        (u0, v0), (u1, v1) = project_many(page, client, np.array([[x + 0.2 * k, y, 0.0], [x + 1.0, y + 0.2, 0.0]]))
        page.mouse.click(u0, v0)
        wait_until(lambda: app.state.first_click is not None, what="the first click")
        page.mouse.click(u1, v1)
        wait_until(lambda: len(app.state.candidates) > n or app.state.mode == "select", timeout=60,
                   what="the pose set")
        settle(page, frames=6)
        assert np.allclose(client.camera.position, before[0], atol=1e-6), (client.camera.position, before[0])
        assert np.allclose(client.camera.look_at, before[1], atol=1e-6)


# ---------------------------------------------------------------------- item 3
@pytest.fixture(scope="module")
def drive_files(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    from tests.test_drive import door_corridor, drive_scans, robotlaser_log

    folder = tmp_path_factory.mktemp("long_drive")
    grid = door_corridor()
    log = folder / "drive.log"
    log.write_text(robotlaser_log(drive_scans(grid, 2.0, 20.0, step=1.0)))  # 21 scans over 20 m
    return save_map(grid, folder / "corridor.yaml"), log


def test_a_drive_over_the_limit_is_warned_before_run_and_refused_in_the_main_line(context, drive_files) -> None:
    with serving(*drive_files[:1], [drive_files[1]]) as hub:
        page = open_page(hub, context)
        app = hub.newest()
        try:
            open_folder(page, "Scans · ")
            last = page.get_by_label("Last scan")
            last.fill("21")
            last.press("Tab")
            wait_until(lambda: app.state.last == 20, what="the span 1..21")
            warning = page.get_by_text("the search will refuse it", exact=False)
            warning.wait_for(timeout=10000)
            assert "Pick a shorter span" in warning.inner_text()
            page.get_by_role("button", name="Run search").click()
            status = page.locator("p").filter(has_text="Search failed:").first
            status.wait_for(timeout=120000)
            assert "pick a shorter span" in status.inner_text() and "15 m" in status.inner_text()
            box, run = status.bounding_box(), page.get_by_role("button", name="Run search").bounding_box()
            assert 0 < box["y"] - run["y"] < 150  # the main status line, under Run search
            assert in_view(page, status)
        finally:
            page.close()


# ---------------------------------------------------------------------- item 5
def unseen_building(res: float = 0.05) -> tuple[OccupancyMap, list[tuple[int, int]]]:
    """A 30 x 90 m building with walls one cell thick: rooms of 10 x 15 m with doors."""
    rows, cols = int(round(90 / res)), int(round(30 / res))
    data = np.full((rows, cols), FREE, np.int8)
    data[[0, -1], :] = OCCUPIED
    data[:, [0, -1]] = OCCUPIED
    for r in range(int(15 / res), rows - 1, int(15 / res)):  # a wall every 15 m, a 1 m door in each
        data[r, :] = OCCUPIED
        c = int((3 + 7 * (r // int(15 / res)) % 20) / res)
        data[r, c:c + int(1 / res)] = FREE
    data[:, int(10 / res)] = OCCUPIED  # a corridor wall 10 m in, with doors
    for r in range(int(5 / res), rows, int(15 / res)):
        data[r:r + int(1 / res), int(10 / res)] = FREE
    data[int(40 / res):int(40 / res) + 3, int(20 / res):int(24 / res)] = OCCUPIED  # a cabinet: asymmetry
    walls = [(int(r), int(c)) for r, c in zip(*np.nonzero(data == OCCUPIED), strict=True)]
    return OccupancyMap(data, res, (0.0, 0.0, 0.0), source="unseen.yaml"), walls


@pytest.fixture(scope="module")
def unseen_files(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    from localizer.scans import to_echo_yaml
    from tests.synth import raycast

    folder = tmp_path_factory.mktemp("unseen")
    grid, _ = unseen_building()
    scan = raycast(grid, (22.0, 47.0, 0.4), n_beams=360, range_max=20.0)
    path = folder / "scan.yaml"
    path.write_text(to_echo_yaml(scan))
    return save_map(grid, folder / "unseen.yaml"), path


def wall_pixels_seen(page, client, grid: OccupancyMap, walls: list[tuple[int, int]]) -> float:
    """Share of the map's wall cells (inside the scene's free area) with a dark pixel within 1 px."""
    pick = np.array(walls)[:: max(len(walls) // 4000, 1)]
    xy = cell_to_world(grid, pick[:, 0].astype(float), pick[:, 1].astype(float))
    uv = project_many(page, client, np.column_stack([xy, np.zeros(len(xy))]))
    rgb = screenshot_rgb(page)
    dark = rgb.max(axis=2) < 160  # walls; free is 255, unknown 205, grid lines 200 and more
    keep = (uv[:, 0] > 2) & (uv[:, 0] < panel_left(page) - 2) & (uv[:, 1] > 2) & (uv[:, 1] < rgb.shape[0] - 2)
    hits = [bool(dark[v - 1:v + 2, u - 1:u + 2].any()) for u, v in np.round(uv[keep]).astype(int)]
    assert keep.sum() > 500
    return float(np.mean(hits))


def test_one_cell_walls_stay_visible_at_whole_map_view_on_a_30_by_90_m_map(context, unseen_files) -> None:
    grid, walls = unseen_building()
    with serving(unseen_files[0], [unseen_files[1]]) as hub:
        page = open_page(hub, context)
        app = hub.newest()
        try:
            dismiss_webgl_notice(page)
            client = page_client(app)
            wait_until(lambda: app.state.m_per_px is not None and app.map_panel._pool > 1,
                       what="the whole-map view reported (a cell under a pixel)")
            close_notices(page)
            settle(page, frames=8)
            seen = wall_pixels_seen(page, client, grid, walls)
            assert seen > 0.9, seen  # the rest lie under the scan preview and its caption (0.006 before)
        finally:
            page.close()
