import math

import numpy as np
import pytest

from localizer.api import localize
from localizer.covariance import covariance_from_hessian, fd_hessian
from localizer.errors import ConfigError
from localizer.field import build_field
from localizer.maps import FREE, OCCUPIED, OccupancyMap
from localizer.model import ModelConfig, ScanPoints
from localizer.search import SearchConfig
from localizer.settings import Settings

from .synth import corridor_map, raycast


def _wall_map():
    data = np.full((200, 200), FREE, np.int8)
    data[100, :] = OCCUPIED  # a horizontal wall across the whole map
    return OccupancyMap(data, 0.05, (0.0, 0.0, 0.0))


def test_hessian_of_a_wall_matches_the_analytic_value():
    """Points 0.2 m above a long wall: J = sum d²/2σ², so J_yy = N/σ² and J_xx = 0."""
    grid = _wall_map()
    field = build_field(grid, pad_m=1.0)
    wall_y = (200 - 100 - 0.5) * 0.05
    xs = np.linspace(-2.0, 2.0, 41)
    pts = np.stack([xs, np.full_like(xs, -0.2)], axis=1)  # 0.2 m below the base
    sigma = 0.05
    points = ScanPoints(pts, np.hypot(xs, 0.2), np.full(len(xs), sigma**2))
    model = ModelConfig(loss="gaussian")
    pose = (5.0, wall_y + 0.2, 0.0)
    H = fd_hessian(field, points, model, pose, (0.05, 0.05, math.radians(1)))
    assert H[1, 1] == pytest.approx(len(xs) / sigma**2, rel=0.02)
    assert abs(H[0, 0]) < 1e-6 * H[1, 1]
    # sum of x_i² / σ² for the yaw curvature (a rotation moves point i by x_i in y)
    assert H[2, 2] == pytest.approx(np.sum(xs**2) / sigma**2, rel=0.05)
    result = covariance_from_hessian(H)
    assert not result.ok and result.covariance is None
    assert "not positive definite" in result.reason


def test_endless_corridor_is_flagged_and_closed_corridor_is_long_along_its_axis():
    model = ModelConfig()
    settings = Settings(model=model, search=SearchConfig(top_k=1))
    # ends far beyond the 8 m lidar range: nothing fixes x
    endless = corridor_map(60.0)
    scan = raycast(endless, (30.0, 1.0, 0.0), range_max=8.0)
    hyps = localize(endless, [scan], Settings(model=model, search=SearchConfig(top_k=1, region=(28, 0, 32, 2))))
    best = hyps.best
    assert (not best.covariance_ok) or best.sigmas[0] > 20 * best.sigmas[1]
    # a 12 m corridor seen whole: x is fixed, but far less well than y
    closed = corridor_map(12.0)
    scan = raycast(closed, (6.0, 1.0, 0.0), range_max=20.0)
    best = localize(closed, [scan], settings).best
    assert best.covariance_ok
    sx, sy, _ = best.sigmas
    assert sx > 2 * sy


def test_covariance_of_a_clean_pd_hessian_is_its_inverse():
    H = np.array([[4.0, 1.0, 0.0], [1.0, 3.0, 0.5], [0.0, 0.5, 2.0]])
    result = covariance_from_hessian(H)
    assert result.ok
    np.testing.assert_allclose(result.covariance @ H, np.eye(3), atol=1e-12)


@pytest.mark.parametrize("bad", [np.diag([1.0, -1.0, 1.0]), np.full((3, 3), np.nan), np.zeros((3, 3))])
def test_indefinite_or_broken_hessian_gives_a_flag_not_garbage(bad):
    result = covariance_from_hessian(bad)
    assert not result.ok
    assert result.covariance is None
    assert result.reason


def test_fd_steps_must_be_positive():
    grid = _wall_map()
    field = build_field(grid, pad_m=1.0)
    points = ScanPoints(np.zeros((1, 2)), np.ones(1), np.ones(1))
    with pytest.raises(ConfigError, match="steps"):
        fd_hessian(field, points, ModelConfig(), (1.0, 1.0, 0.0), (0.0, 0.05, 0.01))


def test_a_hessian_rough_at_one_cell_is_taken_again_over_wider_steps(monkeypatch):
    """J with kinks at cell edges can curve the wrong way over one cell and clearly over two:
    `pose_covariance` then takes the Hessian over 2x (then 4x) the steps; a direction flat at
    every scale stays without a covariance, and a positive definite one is never retaken."""
    import localizer.covariance as cov

    grid = _wall_map()
    field = build_field(grid, pad_m=1.0)
    points = ScanPoints(np.array([[1.0, 0.0]]), np.array([1.0]), np.array([0.01]))
    config = cov.CovarianceConfig(calibration="none")
    seen = []

    def fake(curved_from):
        def hessian(field_, points_, model_, pose_, steps):
            seen.append(steps[0] / field.resolution)
            return np.diag([400.0, 400.0, 900.0]) if steps[0] >= curved_from * field.resolution - 1e-12 \
                else np.diag([400.0, -5.0, 900.0])
        return hessian

    monkeypatch.setattr(cov, "fd_hessian", fake(2.0))
    got = cov.pose_covariance(field, points, ModelConfig(), (5.0, 4.0, 0.0), config)
    assert got.ok and got.covariance is not None and seen == [1.0, 2.0]
    assert got.covariance[1, 1] == pytest.approx(1 / 400.0)
    seen.clear()
    monkeypatch.setattr(cov, "fd_hessian", fake(math.inf))  # flat at every scale: a corridor
    got = cov.pose_covariance(field, points, ModelConfig(), (5.0, 4.0, 0.0), config)
    assert not got.ok and got.covariance is None and "not positive definite" in got.reason and seen == [1.0, 2.0, 4.0]
    seen.clear()
    monkeypatch.setattr(cov, "fd_hessian", fake(0.0))  # curved at once: one Hessian only
    assert cov.pose_covariance(field, points, ModelConfig(), (5.0, 4.0, 0.0), config).ok and seen == [1.0]
