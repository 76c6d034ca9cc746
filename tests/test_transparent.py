"""The walls a map's own scans see through (issue 17): a glass wall drawn in the map is
learned from the log, and a later scan through it is not "seeing through walls"; the
profile keeps the cells as short text that is refused in one line when damaged."""

from __future__ import annotations

import base64
import dataclasses
import math
import zlib

import numpy as np
import pytest

from localizer.api import measure_at
from localizer.calibrate import calibrate_map
from localizer.calibrate_io import ProfileError, parse_profile, profile_text
from localizer.hypotheses import Candidate
from localizer.kernels.ray import _first_wall
from localizer.maps import OCCUPIED, OccupancyMap
from localizer.prepared import prepare
from localizer.profile import MAX_TRANSPARENT, pack_cells, seen_fit, unpack_cells

from .synth import raycast, room_map

GLASS_ROW = 60  # image row of the glass wall: y = (rows - 1 - 60 + 0.5) * 0.05 above the origin


def _with_glass(grid: OccupancyMap) -> OccupancyMap:
    data = grid.data.copy()
    data[GLASS_ROW, 40:120] = OCCUPIED  # a wall the lidar sees through (glass), drawn in the map
    return OccupancyMap(data, grid.resolution, grid.origin)


def test_the_first_wall_a_ray_crosses_is_named_by_its_cell():
    cells = np.zeros((10, 10), np.uint8)
    cells[:, 6] = 1  # a wall at column 6, every row
    # from the middle of cell (col 1, row 5 from the bottom) to beyond the wall
    index = _first_wall(cells, 1.0, 1.5, 5.5, 9.5, 5.5, 0.25)
    assert index == (10 - 1 - 5) * 10 + 6
    assert _first_wall(cells, 1.0, 1.5, 5.5, 6.1, 5.5, 0.25) == -1  # ends on the wall: not through
    assert _first_wall(cells, 1.0, 1.5, 5.5, 4.5, 5.5, 0.25) == -1  # short of it


def test_a_glass_wall_is_learned_and_not_counted_as_seeing_through():
    clear = room_map(pillar=False)
    grid = _with_glass(clear)
    prepared = prepare(grid)
    poses = [(1.0 + 0.6 * k % 8.0, 1.0 + (0.47 * k) % 4.0, (0.9 * k) % 6.0 - 3.0) for k in range(30)]
    scans = [dataclasses.replace(raycast(clear, p, n_beams=180, noise=0.01, seed=k), reference_pose=p)
             for k, p in enumerate(poses)]
    profile = calibrate_map(prepared, scans, source="glass log", n_scans=30, n_global=3)
    rows, cols = np.divmod(np.asarray(profile.transparent), grid.data.shape[1])
    assert len(profile.transparent) > 20 and np.all(rows == GLASS_ROW) and np.all((cols >= 40) & (cols < 120))
    assert "see through" in profile.summary()
    # a later scan through the glass: seen through uncalibrated, not with the map's own walls known
    query = raycast(clear, (3.0, 4.6, -1.2), n_beams=180, noise=0.01, seed=99)
    at = measure_at(prepared, [query], (3.0, 4.6, -1.2))
    assert at.see_through > 0.05
    misfit, through, inliers = profile.fit(at)
    assert through < at.see_through / 3 and misfit < at.misfit and inliers == at.inlier_fraction
    back = parse_profile(profile_text(profile), "p.yaml")
    assert back.transparent == profile.transparent


def test_seen_fit_discounts_only_the_known_walls():
    cand = Candidate(pose=(0.0, 0.0, 0.0), cost=1.0, probability=1.0, inlier_fraction=0.9, covariance=None,
                     covariance_ok=False, beams=(80, 20, 0, 0), inlier_rms=0.3,
                     through_cells=np.array([5, 5, 7, 9] + [11] * 16))
    misfit, through, _ = seen_fit(cand, np.array([5, 9, 12]))
    assert through == pytest.approx(17 / 100) and misfit == pytest.approx(0.3 + 1.5 * 0.17)
    assert seen_fit(cand, np.array([], np.int64)) == (cand.misfit, cand.see_through, 0.9)
    assert seen_fit(dataclasses.replace(cand, through_cells=None), np.array([5])) == (cand.misfit, 0.2, 0.9)


@pytest.mark.parametrize("text, words", [
    ("x", None),  # the packing of no cells, and of some: fine
    ("!!!not base64", "base64"),
    (base64.b64encode(b"not zlib").decode(), "zlib"),
    (base64.b64encode(zlib.compress(b"\x00" * (4 * MAX_TRANSPARENT + 4))).decode(), "more than"),
    (base64.b64encode(zlib.compress(np.array([3, 0, 1], "<u4").tobytes())[:-3]).decode(), "truncated"),
    (base64.b64encode(zlib.compress(np.array([3, 0, 1], "<u4").tobytes())).decode(), "rise"),
    (base64.b64encode(zlib.compress(b"\x01\x02\x03")).decode(), "truncated"),
    ("A" * (4 * MAX_TRANSPARENT + 1), "short"),
    (base64.b64encode(zlib.compress(np.array([3, 1], "<u4").tobytes()) + b"tail").decode(), "truncated"),
    ("", "empty"),
])
def test_damaged_transparent_cells_are_refused_in_one_line(text, words):
    if words is None:
        assert unpack_cells(pack_cells(np.array([], np.int64))) == ()
        assert unpack_cells(pack_cells(np.array([0, 4, 2**31 + 7]))) == (0, 4, 2**31 + 7)
        return
    with pytest.raises(ValueError) as err:
        unpack_cells(text)
    assert words in str(err.value) and "\n" not in str(err.value)


def test_a_profile_with_damaged_cells_is_refused_not_crashed(tmp_path):
    clear = room_map(pillar=False)
    prepared = prepare(clear)
    poses = [(1.0 + 0.6 * k % 8.0, 1.0 + (0.47 * k) % 4.0, 0.3 * k) for k in range(12)]
    scans = [dataclasses.replace(raycast(clear, p, n_beams=90, seed=k), reference_pose=p) for k, p in enumerate(poses)]
    profile = calibrate_map(prepared, scans, n_scans=12, n_global=1)
    text = profile_text(profile)
    assert "transparent:" in text
    bad = "\n".join(line if not line.startswith("transparent:") else "transparent: '@@@'" for line in text.splitlines())
    with pytest.raises(ProfileError) as err:
        parse_profile(bad, "p.yaml")
    assert "transparent" in str(err.value) and "\n" not in str(err.value)
    assert math.isfinite(profile.fit(measure_at(prepared, [scans[0]], poses[0]))[0])


def test_an_own_scan_is_measured_without_its_own_crossings():
    """A wall cell that only this scan and one other see through is not transparent for this scan."""
    from localizer.calibrate import WallCrossings

    crossings = WallCrossings(np.array([3, 7, 9]), np.array([2, 3, 1]), {10: np.array([3, 9]), 11: np.array([7])})
    assert list(crossings.transparent()) == [3, 7]
    assert list(crossings.transparent(without=10)) == [7]  # cell 3 has one other scan left
    assert list(crossings.transparent(without=11)) == [3, 7]  # 7 still has two others
    assert list(crossings.transparent(without=99)) == [3, 7]  # a scan that was not walked


def test_a_clicked_pose_carries_the_walls_it_sees_through_like_a_searched_one():
    """`measure_at` (what the page refines a click with) gives beams and their walls from one set of points."""
    clear = room_map(pillar=False)
    prepared = prepare(_with_glass(clear))
    query = raycast(clear, (3.0, 4.6, -1.2), n_beams=180, noise=0.01, seed=5)
    at = measure_at(prepared, [query], (3.05, 4.55, -1.18), base_poses=[(0.0, 0.0, 0.0)])
    assert at.beams is not None and at.through_cells is not None
    assert len(at.through_cells) == at.beams[1] > 0
