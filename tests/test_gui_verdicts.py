"""The verdicts on the page, in a real headless Chromium (issue 8, item 7): by what the user sees.

One server (the demo) and one page at 1366 x 768, in file order: the table's fit words
and the one-line verdict, the selected candidate's scan coloured by fit with its legend,
and a stack of scans from a moving robot: the page names the scans that moved and its
button searches the first one alone.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tests.gui_harness import (
    close_notices,
    demo_present,
    fit_colour_near,
    in_view,
    open_folder,
    page_client,
    panel_left,
    project_many,
    screenshot_rgb,
    settle,
)

pytestmark = pytest.mark.e2e

from app.cli import DEMO_MAP  # noqa: E402
from app.session import Session  # noqa: E402
from localizer import load_map  # noqa: E402
from localizer.api import beam_fit  # noqa: E402
from localizer.rank import BEAM_THROUGH  # noqa: E402
from localizer.scans import to_echo_yaml  # noqa: E402
from tests.synth import raycast  # noqa: E402

if not demo_present():
    pytest.skip("the bundled demo is missing", allow_module_level=True)


def _row(page, k: int) -> str:
    """The text of candidate ``k``'s table row (1-based, as the page numbers them)."""
    cell = page.get_by_role("cell", name=f"#{k}", exact=True).or_(page.get_by_role("cell", name=f"▶#{k}"))
    return cell.first.locator("xpath=..").inner_text().replace("\xa0", " ")


def test_the_table_says_how_each_candidate_fits(app: Session, page) -> None:
    page.get_by_role("button", name="Run search").click()
    page.get_by_text("▶#1").wait_for(timeout=60000)
    verdict = page.get_by_text("One clear answer", exact=False)
    assert verdict.is_visible() and in_view(page, verdict)
    assert "✓ good" in _row(page, 1)
    bad = [k for k in range(2, len(app.state.candidates) + 1) if "✗ walls" in _row(page, k)]
    assert bad, "the demo's runners-up see through walls, and the table should say so"
    explained = page.get_by_text("many beams would pass through walls", exact=False)
    assert explained.is_visible()
    assert in_view(page, page.get_by_role("button", name="Export pose"))


def test_the_selected_scan_is_coloured_by_fit_with_a_legend(app: Session, page) -> None:
    close_notices(page)
    page.keyboard.press("2")
    page.get_by_text("▶#2").wait_for(timeout=10000)
    pose = app.state.candidates[1].pose
    pts, classes = beam_fit(app.state.prepared, app.state.used_scans, pose, T_base_lidar=app.state.mount)
    n_through = int((classes == BEAM_THROUGH).sum())
    assert n_through > 10
    legend = page.get_by_text("Scan at #2, ", exact=False)
    legend.wait_for(timeout=10000)
    assert f"{n_through} through a wall" in legend.inner_text()
    client = page_client(app)
    settle(page)
    uv = project_many(page, client, np.column_stack([pts, np.full(len(pts), 0.03)]))
    keep = (uv[:, 0] > 320) & (uv[:, 0] < panel_left(page)) & (uv[:, 1] > 160) & (uv[:, 1] < 768)
    rgb = screenshot_rgb(page)
    assert keep.sum() > 30, f"the scan is not in view: camera {client.camera.position}, {client.camera.look_at}"
    assert fit_colour_near(rgb, uv[keep], classes[keep]) > 0.7
    through = keep & (classes == BEAM_THROUGH)
    assert fit_colour_near(rgb, uv[through], classes[through]) > 0.7  # the red points are where they fit worst
    page.keyboard.press("1")
    page.get_by_text("▶#1").wait_for(timeout=10000)


def _moving_stack(folder: Path) -> Path:
    """Four scans of the demo map: two where the demo scan was, then 0.6 m and 1.2 m on."""
    grid = load_map(DEMO_MAP)
    poses = [(4.71, -0.35, -0.05), (4.71, -0.35, -0.05), (5.31, -0.35, -0.05), (5.91, -0.35, -0.05)]
    text = "".join(to_echo_yaml(raycast(grid, p, n_beams=360, noise=0.01, seed=k)) for k, p in enumerate(poses))
    path = folder / "moving.yaml"
    path.write_text(text)
    return path


def test_a_moving_stack_names_the_scans_and_offers_the_first_alone(app: Session, page, tmp_path: Path) -> None:
    open_folder(page, "Scans · ")
    with page.expect_file_chooser() as chooser:
        page.get_by_role("button", name="Upload scans").click()
    chooser.value.set_files(str(_moving_stack(tmp_path)))
    page.locator(".mantine-Notification-root", has_text="Scans loaded").wait_for(timeout=20000)
    assert len(app.state.used_scans) == 4
    close_notices(page)
    page.get_by_role("button", name="Run search").click()
    moved = page.get_by_text("The robot moved", exact=False).last
    moved.wait_for(timeout=60000)
    line = page.locator("p", has_text="while these scans were taken").first.inner_text()
    assert "scans 3, 4 sit up to" in line and "from scan 1." in line  # 1-based, as the CLI's --span
    button = page.get_by_role("button", name="Use only scan 1")
    assert button.is_visible() and in_view(page, button)
    button.click()
    page.get_by_text("One clear answer", exact=False).wait_for(timeout=60000)
    assert not button.is_visible()
    assert (app.state.first, app.state.last) == (0, 0) and not app.state.verdict.moved
    x, y, _ = app.state.candidates[0].pose
    assert np.hypot(x - 4.71, y + 0.35) < 0.25
