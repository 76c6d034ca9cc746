import math

import numpy as np
import pytest

from localizer.errors import ConfigError, MapError
from localizer.maps import FREE, OCCUPIED, OccupancyMap
from localizer.simulate import ScanSimConfig, random_free_poses, simulate_scan


def _box(res=0.1, origin=(0.0, 0.0, 0.0)):
    """A 4 m x 4 m room with one-cell walls."""
    data = np.full((40, 40), OCCUPIED, np.int8)
    data[1:-1, 1:-1] = FREE
    return OccupancyMap(data, res, origin)


CLEAN = ScanSimConfig(n_beams=8, sigma_r=0.0, p_missing=0.0, n_obstacles=0)


def test_ranges_to_the_walls_of_a_box():
    scan = simulate_scan(_box(), (2.0, 2.0, 0.0), CLEAN)
    # walls at 0.1 and 3.9 m: axis beams see 1.9 m, diagonal beams about 1.9 * sqrt(2)
    axis = scan.ranges[::2]
    diag = scan.ranges[1::2]
    np.testing.assert_allclose(axis, 1.9, atol=0.05)
    np.testing.assert_allclose(diag, 1.9 * math.sqrt(2), atol=0.08)
    assert scan.reference_pose == (2.0, 2.0, 0.0)
    assert scan.angle_increment == pytest.approx(2 * math.pi / 8)


def test_map_origin_and_lidar_mount_are_honoured():
    grid = _box(origin=(10.0, -5.0, math.pi / 2))
    # the grid's (1.0, 2.0) in the map frame: rotate by the origin yaw
    pose = (10.0 - 2.0, -5.0 + 1.0, 0.0)
    scan = simulate_scan(grid, pose, ScanSimConfig(n_beams=4, sigma_r=0, p_missing=0, n_obstacles=0),
                         T_base_lidar=(0.5, 0.0, 0.0))
    # lidar at grid (1.0, 2.5): beam 0 points along map -x = grid -y... distances to walls
    assert np.all(np.isfinite(scan.ranges))
    assert sorted(np.round(scan.ranges, 1).tolist()) == sorted([0.9, 2.9, 1.4, 2.4])
    assert scan.T_base_lidar == (0.5, 0.0, 0.0)


def test_noise_missing_returns_and_range_limit():
    cfg = ScanSimConfig(n_beams=720, sigma_r=0.02, p_missing=0.1, n_obstacles=0, range_max=2.5)
    scan = simulate_scan(_box(), (2.0, 2.0, 0.3), cfg, seed=1)
    missing = ~np.isfinite(scan.ranges)
    assert 0.1 < missing.mean() < 0.6  # random drops plus corners beyond 2.5 m
    assert np.all(scan.ranges[~missing] <= 2.5)
    again = simulate_scan(_box(), (2.0, 2.0, 0.3), cfg, seed=1)
    np.testing.assert_array_equal(scan.ranges, again.ranges)


def test_unmapped_obstacles_shorten_some_beams():
    base = simulate_scan(_box(), (2.0, 2.0, 0.0), ScanSimConfig(sigma_r=0, p_missing=0, n_obstacles=0))
    cfg = ScanSimConfig(sigma_r=0, p_missing=0, n_obstacles=2, obstacle_distance=(0.3, 0.8))
    cluttered = simulate_scan(_box(), (2.0, 2.0, 0.0), cfg, seed=3)
    shorter = cluttered.ranges < base.ranges - 0.05
    assert 0 < shorter.sum() < len(base.ranges) // 2
    assert np.all(cluttered.ranges <= base.ranges + 1e-9)


def test_random_free_poses_keep_clear_of_walls():
    grid = _box()
    poses = random_free_poses(grid, 20, seed=2, clearance=0.5)
    for x, y, yaw in poses:
        assert 0.5 <= x <= 3.6 and 0.5 <= y <= 3.6 and -math.pi <= yaw <= math.pi
    assert poses == random_free_poses(grid, 20, seed=2, clearance=0.5)
    with pytest.raises(MapError, match="no free cell"):
        random_free_poses(grid, 3, clearance=5.0)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"n_beams": 0}, "n_beams"),
        ({"fov": 0.0}, "fov"),
        ({"range_max": 0.0}, "range_min < range_max"),
        ({"sigma_r": -1.0}, "sigma_r"),
        ({"p_missing": 1.0}, "p_missing"),
        ({"n_obstacles": -1}, "n_obstacles"),
        ({"obstacle_radius": (0.0, 0.1)}, "obstacle_radius"),
        ({"obstacle_distance": (2.0, 1.0)}, "obstacle_distance"),
    ],
)
def test_bad_sim_config(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        ScanSimConfig(**kwargs)
