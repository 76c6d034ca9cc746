import math

import numpy as np
import pytest

from localizer.api import localize, refine_pose
from localizer.errors import ConfigError, LocalizerError
from localizer.hypotheses import angle_diff, non_maximum_suppression, probabilities
from localizer.search import SearchCancelled
from localizer.settings import Settings

from .synth import raycast, room_map


def _err(pose, truth):
    return math.hypot(pose[0] - truth[0], pose[1] - truth[1]), abs(float(angle_diff(pose[2], truth[2])))


@pytest.mark.parametrize("method", ["grid", "bnb"])
@pytest.mark.parametrize("origin", [(0.0, 0.0, 0.0), (3.0, -2.0, 3.14)])
@pytest.mark.parametrize("truth_grid", [(2.3, 2.1, 0.4), (8.6, 1.4, -2.6)])
def test_search_finds_the_true_pose(origin, truth_grid, method):
    grid = room_map(origin=origin)
    # the truth is given in the map's own frame: rotate through the origin
    ox, oy, oyaw = origin
    c, s = math.cos(oyaw), math.sin(oyaw)
    tx, ty, tt = truth_grid
    truth = (ox + c * tx - s * ty, oy + s * tx + c * ty, float(angle_diff(tt + oyaw, 0.0)))
    scan = raycast(grid, truth, n_beams=180, noise=0.01)
    hyps = localize(grid, [scan], Settings.from_options(method=method))
    dxy, dyaw = _err(hyps.best.pose, truth)
    assert dxy < 0.08 and dyaw < math.radians(1.5)
    assert hyps.best.covariance_ok
    assert hyps.best.inlier_fraction > 0.9
    probs = [c.probability for c in hyps.candidates]
    assert probs == sorted(probs, reverse=True)
    assert sum(probs) == pytest.approx(1.0)


def test_search_is_deterministic_and_respects_the_region():
    grid = room_map()
    truth = (2.3, 2.1, 0.4)
    scan = raycast(grid, truth, n_beams=120)
    a = localize(grid, [scan])
    b = localize(grid, [scan])
    assert [c.pose for c in a.candidates] == [c.pose for c in b.candidates]
    box = (5.5, 0.5, 9.5, 5.5)  # excludes the truth
    boxed = localize(grid, [scan], Settings.from_options(region=box))
    for cand in boxed.candidates:
        x, y, _ = cand.pose
        assert box[0] - 0.3 <= x <= box[2] + 0.3 and box[1] - 0.3 <= y <= box[3] + 0.3


def test_symmetric_room_is_flagged_ambiguous():
    grid = room_map(pillar=False)
    scan = raycast(grid, (3.0, 2.0, 0.3), n_beams=180)
    hyps = localize(grid, [scan])
    assert hyps.ambiguous
    assert "as likely" in hyps.ambiguity_note
    assert len(hyps.candidates) >= 2


def test_progress_reports_and_cancel():
    grid = room_map()
    scan = raycast(grid, (2.3, 2.1, 0.4), n_beams=60)
    seen = []
    localize(grid, [scan], progress=lambda f, stage: seen.append(f))
    assert seen == sorted(seen) and seen[-1] == 1.0
    with pytest.raises(SearchCancelled):
        localize(grid, [scan], progress=lambda f, stage: False)


def test_refine_pose_from_a_rough_guess():
    grid = room_map()
    truth = (8.6, 1.4, -2.6)
    scan = raycast(grid, truth, n_beams=180)
    cand = refine_pose(grid, [scan], (8.9, 1.2, -2.45))
    dxy, dyaw = _err(cand.pose, truth)
    assert dxy < 0.06 and dyaw < math.radians(1.0)
    assert cand.source == "manual" and cand.covariance_ok


def test_region_without_free_space_is_an_error():
    grid = room_map()
    scan = raycast(grid, (2.3, 2.1, 0.4), n_beams=60)
    with pytest.raises(LocalizerError, match="no free cells inside the search region"):
        localize(grid, [scan], Settings.from_options(region=(100, 100, 101, 101)))


def test_nms_keeps_same_place_facing_another_way():
    poses = np.array([[0, 0, 0], [0.1, 0, 0.05], [0, 0, math.pi], [3, 0, 0]], float)
    keep = non_maximum_suppression(poses, np.array([1.0, 2.0, 3.0, 4.0]), 0.5, 0.3, 10)
    assert keep.tolist() == [0, 2, 3]


def test_probabilities_are_tempered_and_normalised():
    p = probabilities(np.array([10.0, 10.0, 500.0]), n_points=100, effective_points=10)
    assert p[0] == pytest.approx(p[1]) and p[2] < 1e-10 and p.sum() == pytest.approx(1.0)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"method": "magic"}, "method must be one of"),
        ({"xy_step": 0.0}, "xy_step"),
        ({"levels": 40}, "levels"),
        ({"top_k": 0}, "top_k"),
        ({"region": (1, 1, 0, 2)}, "region"),
        ({"region": (0, 0, math.nan, 2)}, "region"),
        ({"ambiguity_ratio": 0.0}, "ambiguity_ratio"),
    ],
)
def test_bad_search_config(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        Settings.from_options(**kwargs)


def test_coarse_positions_never_lie_in_a_wall_that_splits_a_block():
    from localizer.maps import FREE, OCCUPIED, OccupancyMap
    from localizer.prepared import prepare
    from localizer.search import candidate_positions

    data = np.full((10, 10), FREE, np.int8)
    data[:, 4:6] = OCCUPIED  # the block's centroid would fall in this wall
    prepared = prepare(OccupancyMap(data, 0.1, (0.0, 0.0, 0.0)), pad_m=0.2)
    positions = candidate_positions(prepared.frame, 1.0, prepared.allowed(None))
    cols = np.floor(positions[:, 0] / 0.1).astype(int)
    rows = 10 - 1 - np.floor(positions[:, 1] / 0.1).astype(int)
    assert np.all(data[rows, cols] == FREE)


def test_grid_refinement_stays_inside_the_region():
    grid = room_map()
    scan = raycast(grid, (2.3, 2.1, 0.4), n_beams=120)
    box = (2.6, 2.4, 4.0, 4.0)  # the truth lies just outside its lower-left corner
    hyps = localize(grid, [scan], Settings.from_options(method="grid", region=box))
    for cand in hyps.candidates:
        x, y, _ = cand.pose
        assert box[0] - 0.05 <= x <= box[2] + 0.05 and box[1] - 0.05 <= y <= box[3] + 0.05


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"fd_steps": (0.05, 0.05)}, "fd_steps"),
        ({"fd_steps": (0.05, 0.05, 0.0)}, "fd_steps"),
        ({"yaw_step": 1e-9}, "yaw_step must be >="),
        ({"region": (0.0, 0.0, 1.0)}, "region"),
    ],
)
def test_more_bad_search_config(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        Settings.from_options(**kwargs)


@pytest.mark.parametrize("method", ["grid", "bnb"])
def test_timing_holds_seconds_and_stats_hold_the_counters(method):
    grid = room_map()
    scan = raycast(grid, (2.3, 2.1, 0.4), n_beams=60)
    hyps = localize(grid, [scan], Settings.from_options(method=method, top_k=3))
    assert hyps.timing and all(k.endswith("_s") and v >= 0.0 for k, v in hyps.timing.items())
    assert {"edt_s", "search_s", "covariance_s", "total_s"} <= set(hyps.timing)
    stats = hyps.stats
    assert stats.evaluations > 0 and stats.lookups > 0
    assert (stats.bnb is None) == (method == "grid")
    doc = hyps.to_dict()
    assert doc["stats"] == stats.to_dict()
    assert doc["stats"]["evaluations"] == stats.evaluations and doc["stats"]["lookups"] == stats.lookups
    if stats.bnb is not None:
        assert doc["stats"]["headings"] == stats.bnb.headings and doc["stats"]["roots"] == stats.bnb.roots
        assert isinstance(doc["stats"]["nodes_per_level"], list)
        assert stats.bnb.nodes > 0 and stats.bnb.leaves > 0
        assert stats.bnb.heading_step == pytest.approx(2 * math.pi / stats.bnb.headings)
