import math

import numpy as np
import pytest
from scipy.ndimage import map_coordinates

from localizer.errors import ConfigError, ScanError
from localizer.field import build_field
from localizer.frames import poses_grid_to_map, poses_map_to_grid
from localizer.model import (
    ModelConfig,
    ScanPoints,
    costs,
    grid_costs,
    inlier_fraction,
    scan_points,
)
from localizer.scans import LaserScan

from .synth import room_map


def naive_costs(field, points, model, poses_map):
    """Plain NumPy J(q): transform, bilinear sample with scipy, apply the loss."""
    out = []
    grid_poses = poses_map_to_grid(field.frame, poses_map)
    for x, y, th in grid_poses:
        c, s = math.cos(th), math.sin(th)
        u = x + c * points.xy[:, 0] - s * points.xy[:, 1]
        v = y + s * points.xy[:, 0] + c * points.xy[:, 1]
        col = u / field.resolution - 0.5 + field.pad
        row = field.n_rows - 0.5 - v / field.resolution + field.pad
        h, w = field.distance.shape
        inside = (col >= 0) & (row >= 0) & (col <= w - 1) & (row <= h - 1)
        d = np.full(len(u), field.outside)
        d[inside] = map_coordinates(field.distance, [row[inside], col[inside]], order=1)
        z = d**2 / (2 * points.sigma2)
        if model.loss == "truncated":
            z = np.minimum(z, 0.5 * model.truncation**2)
        elif model.loss == "mixture":
            z = -np.log((1 - model.random_weight) * np.exp(-z) + model.random_weight)
        out.append(z.sum())
    return np.array(out)


@pytest.fixture(scope="module")
def setup():
    grid = room_map(origin=(2.0, -1.0, 0.6))
    field = build_field(grid, pad_m=1.0)
    rng = np.random.default_rng(7)
    ranges = rng.uniform(0.3, 6.0, 120)
    ranges[::17] = np.inf
    ranges[5] = np.nan
    scan = LaserScan(ranges, -math.pi, 2 * math.pi / 120, 0.1, 5.5)
    return grid, field, scan, rng


@pytest.mark.parametrize("loss", ["gaussian", "truncated", "mixture"])
def test_kernel_costs_match_naive_reference(setup, loss):
    grid, field, scan, rng = setup
    model = ModelConfig(loss=loss)
    points = scan_points([scan], model)
    poses = np.column_stack([rng.uniform(0, 14, 50), rng.uniform(-4, 10, 50), rng.uniform(-4, 4, 50)])
    poses[0] = (1e4, -1e4, 0.0)  # far off the map: every point reads `outside`
    np.testing.assert_allclose(costs(field, points, model, poses), naive_costs(field, points, model, poses), rtol=1e-9)


def test_grid_costs_equal_batch_costs(setup):
    grid, field, scan, rng = setup
    model = ModelConfig()
    points = scan_points([scan], model)
    positions = rng.uniform(0, 8, (30, 2))
    thetas = np.array([0.0, 1.0, -2.5])
    J = grid_costs(field, points, model, positions, thetas)
    poses = np.array([[u, v, t] for t in thetas for u, v in positions])
    expected = costs(field, points, model, poses_grid_to_map(field.frame, poses)).reshape(3, 30)
    np.testing.assert_allclose(J, expected, rtol=1e-9)


def test_sigma2_follows_eqs_11_to_13_and_invalid_beams_are_dropped(setup):
    _, _, scan, _ = setup
    model = ModelConfig(sigma_r=0.02, sigma_theta=0.01, sigma_map=0.05)
    pts = scan_points([scan], model)
    r = scan.ranges[scan.valid]
    np.testing.assert_allclose(pts.sigma2, 0.02**2 + (r * 0.01) ** 2 + 0.05**2)
    assert len(pts) == scan.valid.sum()
    assert np.all(np.isfinite(pts.xy))
    assert np.all(r <= 5.5)


def test_lidar_mount_and_stacking_scans():
    scan = LaserScan(np.array([1.0]), 0.0, 0.1, 0.0, 10.0)
    pts = scan_points([scan, scan], ModelConfig(), T_base_lidar=(0.5, 0.0, math.pi / 2))
    np.testing.assert_allclose(pts.xy, [[0.5, 1.0], [0.5, 1.0]], atol=1e-12)


def test_all_nan_scan_is_a_clear_error():
    scan = LaserScan(np.full(10, np.nan), 0.0, 0.1, 0.0, 10.0, source="nan.yaml")
    with pytest.raises(ScanError, match="nan.yaml: no valid ranges"):
        scan_points([scan], ModelConfig())
    with pytest.raises(ScanError, match="no scans"):
        scan_points([], ModelConfig())


def test_inlier_fraction_counts_points_near_walls(setup):
    grid, field, _, _ = setup
    model = ModelConfig()
    from .synth import raycast

    pose = (poses_grid_to_map(field.frame, np.array([[3.0, 3.0, 0.2]]))[0])
    scan = raycast(grid, tuple(pose), n_beams=90, range_max=15)
    pts = scan_points([scan], model)
    assert inlier_fraction(field, pts, model, tuple(pose)) > 0.95
    shifted = (pose[0] + 0.7, pose[1], pose[2] + 0.3)
    assert inlier_fraction(field, pts, model, shifted) < 0.6


def test_pose_frame_round_trip(setup):
    _, field, _, rng = setup
    poses = np.column_stack([rng.uniform(-5, 5, 20), rng.uniform(-5, 5, 20), rng.uniform(-3, 3, 20)])
    back = poses_grid_to_map(field.frame, poses_map_to_grid(field.frame, poses))
    np.testing.assert_allclose(back, poses, atol=1e-12)


def test_decimate_and_inflate():
    pts = ScanPoints(np.zeros((100, 2)), np.arange(100.0), np.ones(100))
    assert len(pts.decimate(10)) == 10
    assert pts.decimate(1000) is pts
    infl = pts.inflated(0.1, 0.01)
    np.testing.assert_allclose(infl.sigma2, 1 + 0.01 + (np.arange(100.0) * 0.01) ** 2)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"sigma_r": -1.0}, "sigma_r"),
        ({"sigma_map": math.nan}, "sigma_map"),
        ({"sigma_r": 0.0, "sigma_map": 0.0}, "both be 0"),
        ({"loss": "huber"}, "loss must be one of"),
        ({"truncation": 0.0}, "truncation"),
        ({"random_weight": 1.0}, "random_weight"),
    ],
)
def test_bad_model_config(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        ModelConfig(**kwargs)


@pytest.mark.parametrize("mount", [(math.nan, 0.0, 0.0), (0.0, math.inf, 0.0), (0.0, 0.0)])
def test_bad_lidar_pose_is_rejected(mount):
    scan = LaserScan(np.array([1.0]), 0.0, 0.1, 0.0, 10.0)
    with pytest.raises(ConfigError, match="lidar pose"):
        scan_points([scan], ModelConfig(), T_base_lidar=mount)
