"""The ray model: beam classes against a brute-force reference, counts, costs and settings."""

import math

import numpy as np
import pytest

from localizer import Settings, frames, localize, prepare
from localizer.errors import ConfigError
from localizer.maps import FREE, OCCUPIED, UNKNOWN, OccupancyMap
from localizer.model import ModelConfig, ScanPoints, scan_points
from localizer.rank import BEAM_FREE, BEAM_INLIER, BEAM_THROUGH, BEAM_UNKNOWN, RankConfig, RayRanker

from . import naive
from .synth import raycast, room_map


def _maze(seed=3):
    """A 3 x 2.4 m map at 10 cm: walls, free space, an unknown corner and loose blocks."""
    rng = np.random.default_rng(seed)
    data = np.full((24, 30), FREE, np.int8)
    data[[0, -1], :] = OCCUPIED
    data[:, [0, -1]] = OCCUPIED
    data[rng.random(data.shape) < 0.06] = OCCUPIED
    data[2:7, 20:27] = UNKNOWN
    return OccupancyMap(data, 0.1, (0.4, -0.7, 0.6))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_beam_classes_match_the_brute_force_reference(seed):
    grid = _maze(seed)
    prepared = prepare(grid, pad_m=0.5)
    model = ModelConfig()
    rng = np.random.default_rng(seed)
    n = 120
    points = rng.uniform(-3.0, 3.0, (n, 2))
    origins = rng.uniform(-0.3, 0.3, (n, 2))
    ranker = RayRanker(prepared, model, RankConfig())
    pts = ScanPoints(points, np.hypot(points[:, 0], points[:, 1]),
                                                np.full(n, 0.01), origins)
    f = prepared.field
    for _ in range(8):
        pose = (rng.uniform(0.2, 2.8), rng.uniform(0.2, 2.2), rng.uniform(-math.pi, math.pi))
        got = ranker.beam_classes(pts, pose)
        want = naive.beam_classes(prepared.cells, f.distance, f.pad, f.resolution, f.outside, pose, origins,
                                  points, model.inlier_sigmas**2 * pts.sigma2, RankConfig().see_through_m)
        np.testing.assert_array_equal(got, want)
        counts = ranker.counts(pts, np.array([pose]))[0]
        assert counts.tolist() == np.bincount(want, minlength=4).tolist()
        assert {BEAM_INLIER, BEAM_THROUGH, BEAM_FREE, BEAM_UNKNOWN} >= set(got.tolist())


def test_the_true_pose_sees_through_few_walls_and_a_wrong_one_many():
    grid = room_map()
    truth = (2.3, 2.1, 0.4)
    scan = raycast(grid, truth, n_beams=180, noise=0.005)
    prepared = prepare(grid)
    model = ModelConfig()
    ranker = RayRanker(prepared, model, RankConfig())
    pts = scan_points([scan], model)
    poses = frames.poses_map_to_grid(prepared.frame, np.array([truth, (7.5, 3.5, 2.0)]))
    counts = ranker.counts(pts, poses)
    share = counts[:, BEAM_THROUGH] / counts.sum(axis=1)
    assert share[0] < 0.05 and share[1] > max(0.1, 4 * share[0])
    extra = ranker.extra_cost(counts)
    assert extra[0] == RankConfig().see_through_weight * counts[0, BEAM_THROUGH]


def test_a_beam_that_stops_before_the_skip_never_sees_through():
    data = np.full((10, 10), FREE, np.int8)
    data[:, 5] = OCCUPIED
    prepared = prepare(OccupancyMap(data, 0.1, (0.0, 0.0, 0.0)), pad_m=0.2)
    model = ModelConfig()
    ranker = RayRanker(prepared, model, RankConfig(see_through_m=0.25))
    # from x = 0.15 to just past the wall at 0.5..0.6: the wall lies within 0.25 m of the end
    pts = ScanPoints(np.array([[0.55, 0.0], [0.95, 0.0]]), np.array([0.4, 0.8]),
                                                np.full(2, 0.01))
    classes = ranker.beam_classes(pts, (0.15, 0.55, 0.0))
    assert classes.tolist() == [BEAM_INLIER, BEAM_THROUGH]


def test_ranking_reports_beams_and_combined_cost():
    grid = room_map()
    scan = raycast(grid, (2.3, 2.1, 0.4), n_beams=180, noise=0.005)
    hyps = localize(grid, [scan])
    best = hyps.best
    assert best.beams is not None and sum(best.beams) == hyps.n_points
    assert best.ranked_cost == pytest.approx(best.cost + RankConfig().see_through_weight * best.beams[1])
    costs = [c.ranked_cost for c in hyps.candidates]
    assert costs == sorted(costs)
    off = localize(grid, [scan], Settings.from_options(rank_pool=0))
    assert off.best.beams is None and off.best.ranked_cost == off.best.cost
    assert math.isnan(off.best.see_through)


@pytest.mark.parametrize("kwargs, match", [
    ({"rank_pool": -1}, "rank_pool"),
    ({"rank_see_through_m": 0.0}, "rank_see_through_m"),
    ({"rank_see_through_weight": -1.0}, "rank_see_through_weight"),
    ({"rank_free_weight": math.nan}, "rank_free_weight"),
    ({"rank_max_margin": -0.1}, "rank_max_margin"),
])
def test_bad_rank_config(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        Settings.from_options(**kwargs)
