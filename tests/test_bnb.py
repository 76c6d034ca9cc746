import dataclasses
import math

import numba
import numpy as np
import pytest

from localizer import kernels
from localizer.api import localize
from localizer.bnb import (
    QUANTA_PER_CELL,
    branch_and_bound,
    build_pyramid,
    free_pyramid,
    heading_levels,
    heading_tables,
    search_points,
)
from localizer.errors import ConfigError, LocalizerError
from localizer.field import build_field
from localizer.hypotheses import angle_diff
from localizer.maps import FREE, OCCUPIED, OccupancyMap
from localizer.model import ModelConfig, ScanPoints, grid_costs, scan_points
from localizer.search import SearchCancelled, SearchConfig

from . import naive
from .synth import raycast, room_map

LOSSES = ["truncated", "gaussian", "mixture"]


def _small_map(origin=(0.0, 0.0, 0.0)):
    """A 3 m x 2 m room at 10 cm with two inner blocks (hand-checkable, asymmetric)."""
    data = np.full((22, 32), OCCUPIED, np.int8)
    data[1:-1, 1:-1] = FREE
    data[5:9, 20:23] = OCCUPIED
    data[14:16, 6:14] = OCCUPIED
    return OccupancyMap(data, 0.1, origin)


@pytest.fixture(scope="module")
def small():
    grid = _small_map()
    field = build_field(grid, pad_m=0.3)
    scan = raycast(grid, (2.63, 1.37, 0.4), n_beams=90, range_max=6.0, noise=0.01, seed=3)
    assert scan.valid.sum() > 80
    return grid, field, scan


@pytest.mark.parametrize("shape", [(1, 1), (7, 13), (40, 65), (3, 130)])
@pytest.mark.parametrize("window", [1, 2, 3, 5, 17, 200])
def test_sliding_min_matches_naive(shape, window):
    rng = np.random.default_rng(11)
    a = rng.integers(0, 255, shape).astype(np.uint8)
    tmp = np.empty_like(a)
    out = np.empty_like(a)
    kernels._sliding_min_rows(a, tmp, window)
    kernels._sliding_min_cols(tmp, out, window)
    np.testing.assert_array_equal(out, naive.windowed_min(a, window))
    f = rng.uniform(0, 5, shape)
    f_out = np.empty_like(f)
    kernels._sliding_min_cols(f, f_out, window)
    expected = np.array([[f[r, c : c + window].min() for c in range(shape[1])] for r in range(shape[0])])
    np.testing.assert_array_equal(f_out, expected)


def test_pyramid_matches_naive_with_inf_and_nan(small):
    _, field, _ = small
    distance = field.distance.copy()
    distance[0, 0] = np.nan
    distance[5, 7] = np.inf
    distance[-1, -1] = np.nan
    odd = dataclasses.replace(field, distance=distance)
    pyr = build_pyramid(odd, 4)
    quantum = field.resolution / QUANTA_PER_CELL
    assert pyr.quantum == quantum
    np.testing.assert_array_equal(pyr.levels, naive.pyramid_levels(distance, quantum, 4))
    # every pooled value is a lower bound of the field it pools
    finite = np.nan_to_num(distance, nan=0.0)
    assert np.all(pyr.levels[0].astype(float) * quantum <= finite + 1e-12)
    with pytest.raises(LocalizerError, match="depth"):
        build_pyramid(field, 0)


def test_free_pyramid_is_any_of_the_block():
    rng = np.random.default_rng(5)
    allowed = rng.random((13, 22)) < 0.05
    flat, off, widths, heights = free_pyramid(allowed, 3)
    for k in range(4):
        level = flat[off[k] : off[k] + heights[k] * widths[k]].reshape(heights[k], widths[k])
        s = 1 << k
        for i in range(heights[k]):
            for j in range(widths[k]):
                assert level[i, j] == allowed[i * s : (i + 1) * s, j * s : (j + 1) * s].any()


def test_heading_levels_split_evenly():
    for n_min in (8, 100, 1305, 5000):
        n, top = heading_levels(n_min, 6)
        assert (n >= n_min and n % (1 << top) == 0 and (n >> top) >= 8) or top == 0


def _setup(field, scan, loss, points=40):
    """Search points, heading tables and pyramid as `branch_and_bound` builds them."""
    model = ModelConfig(loss=loss)
    config = SearchConfig(bnb_points=points, bnb_depth=4)
    pts, n_t, top_j = search_points(scan_points([scan], model), config, field.resolution)
    tables = heading_tables(pts.xy[:, 0], pts.xy[:, 1], field.resolution, n_t, top_j)
    pyr = build_pyramid(field, 4)
    return model, config, pts, tables, pyr


def _kernel_value(field, pyr, tables, pts, model, k, j, r0, c0, u):
    return kernels._node_value(
        pyr.levels, field.distance, field.pad, field.outside, pyr.outside, tables.offsets, tables.lo_r,
        tables.lo_c, tables.span, tables.fr, tables.fc, np.ascontiguousarray(0.5 / pts.sigma2),
        model.loss_id, float(model.loss_param), k, j, r0, c0, u, pyr.quantum,
    )


@pytest.mark.parametrize("loss", LOSSES)
def test_bound_matches_naive_and_is_admissible(small, loss):
    grid, field, scan = small
    model, _, pts, tables, pyr = _setup(field, scan, loss)
    assert len(pts) == 40 and tables.top >= 3
    rng = np.random.default_rng(2024)
    w2 = 0.5 / pts.sigma2
    n_t = tables.n_headings
    thetas = np.arange(n_t) * tables.step
    checked = 0
    for _ in range(60):
        k = int(rng.integers(0, 4))
        j = int(rng.integers(0, min(tables.top, 3) + 1))
        if k == 0 and j == 0:
            k = 1
        size = 1 << k
        r0 = int(rng.integers(-1, field.n_rows // size + 2)) * size  # some nodes hang off the map
        c0 = int(rng.integers(-1, field.n_cols // size + 2)) * size
        u = int(rng.integers(0, n_t >> j))
        got = _kernel_value(field, pyr, tables, pts, model, k, j, r0, c0, u)
        want = naive.node_bound(pyr.levels, pyr.quantum, int(pyr.outside), field.pad, pts.xy[:, 0],
                                pts.xy[:, 1], w2, loss, model.loss_param, field.resolution, n_t, k, j, r0, c0, u)
        assert got == pytest.approx(want, rel=1e-12, abs=1e-12)
        rows = np.arange(r0, r0 + size)
        cols = np.arange(c0, c0 + size)
        rr, cc = np.meshgrid(rows, cols, indexing="ij")
        heads = thetas[u << j : (u + 1) << j]
        poses = naive.cell_poses(field.n_rows, field.resolution, rr.ravel(), cc.ravel(), heads)
        exact = naive.pose_costs(field.distance, field.pad, field.n_rows, field.resolution, field.outside,
                                 pts.xy[:, 0], pts.xy[:, 1], pts.sigma2, loss, model.loss_param, poses)
        assert got <= exact.min() + 1e-9, (k, j, r0, c0, u)
        checked += 1
    assert checked == 60


@pytest.mark.parametrize("loss", LOSSES)
def test_leaf_cost_is_the_bilinear_J(small, loss):
    grid, field, scan = small
    model, _, pts, tables, pyr = _setup(field, scan, loss)
    rng = np.random.default_rng(8)
    for _ in range(40):
        r = int(rng.integers(-3, field.n_rows + 3))
        c = int(rng.integers(-3, field.n_cols + 3))
        t = int(rng.integers(0, tables.n_headings))
        got = _kernel_value(field, pyr, tables, pts, model, 0, 0, r, c, t)
        pose = naive.cell_poses(field.n_rows, field.resolution, [r], [c], [t * tables.step])
        want = naive.pose_costs(field.distance, field.pad, field.n_rows, field.resolution, field.outside,
                                pts.xy[:, 0], pts.xy[:, 1], pts.sigma2, loss, model.loss_param, pose)[0]
        assert got == pytest.approx(want, rel=1e-9)


@pytest.mark.parametrize("loss", LOSSES)
@pytest.mark.parametrize("origin", [(0.0, 0.0, 0.0), (2.0, -1.0, 2.5)])
def test_bnb_finds_the_exhaustive_grid_minimum(loss, origin):
    grid = _small_map(origin)
    field = build_field(grid, pad_m=0.3)
    ox, oy, oyaw = origin
    c, s = math.cos(oyaw), math.sin(oyaw)
    truth = (ox + c * 0.75 - s * 1.55, oy + s * 0.75 + c * 1.55, oyaw + 2.2)
    scan = raycast(grid, truth, n_beams=90, range_max=6.0, noise=0.01, seed=4)
    model = ModelConfig(loss=loss)
    config = SearchConfig(bnb_points=40, bnb_depth=4, bnb_margin=math.inf, top_k=3)
    points = scan_points([scan], model)
    found = branch_and_bound(field, points, model, config)
    # exhaustive: every free cell centre times every heading, with the same points
    pts, n_t, _ = search_points(points, config, field.resolution)
    rows, cols = np.nonzero(field.free)
    positions = np.column_stack([(cols + 0.5) * field.resolution, (field.n_rows - rows - 0.5) * field.resolution])
    J = grid_costs(field, pts, model, positions, np.arange(n_t) * (2 * math.pi / n_t))
    assert found.cost[0] == pytest.approx(J.min(), rel=1e-9, abs=1e-12)
    t_best, m_best = np.unravel_index(np.argmin(J), J.shape)
    best = found.poses[0]
    assert math.hypot(best[0] - positions[m_best, 0], best[1] - positions[m_best, 1]) < 1e-9 or (
        J.min() == pytest.approx(found.cost[0])
    )
    assert abs(float(angle_diff(best[2], t_best * 2 * math.pi / n_t))) < 1e-9 or J.min() == pytest.approx(
        found.cost[0]
    )
    # with an infinite margin every returned hypothesis is exact: its J is the grid's J there
    assert found.n_exact == len(found.cost)
    for pose, cost in zip(found.poses, found.cost, strict=False):
        m = np.argmin(np.hypot(positions[:, 0] - pose[0], positions[:, 1] - pose[1]))
        t = int(round(pose[2] / (2 * math.pi / n_t))) % n_t
        assert cost == pytest.approx(J[t, m], rel=1e-9)
    assert np.all(np.diff(found.cost) >= 0)


def test_bnb_is_deterministic_across_thread_counts(small):
    grid, field, scan = small
    model = ModelConfig()
    config = SearchConfig(bnb_points=60, bnb_depth=4, bnb_margin=math.inf)
    points = scan_points([scan], model)
    old = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        one = branch_and_bound(field, points, model, config)
        numba.set_num_threads(old)
        many = branch_and_bound(field, points, model, config)
    finally:
        numba.set_num_threads(old)
    np.testing.assert_array_equal(one.poses, many.poses)
    np.testing.assert_array_equal(one.cost, many.cost)


@pytest.mark.parametrize("truth", [(2.3, 2.1, 0.4), (8.6, 1.4, -2.6)])
def test_localize_with_bnb_finds_the_true_pose(truth):
    grid = room_map()
    scan = raycast(grid, truth, n_beams=180, noise=0.01)
    hyps = localize(grid, [scan], search=SearchConfig(method="bnb"))
    best = hyps.best.pose
    assert math.hypot(best[0] - truth[0], best[1] - truth[1]) < 0.06
    assert abs(float(angle_diff(best[2], truth[2]))) < math.radians(1.0)
    assert hyps.best.covariance_ok
    assert hyps.timing["lookups"] > 0
    assert hyps.timing["bnb_searched_roots"] <= hyps.timing["bnb_roots"] * hyps.timing["bnb_rounds"]


def test_bnb_keeps_distinct_runners_up_in_a_symmetric_room():
    grid = room_map(pillar=False)
    scan = raycast(grid, (3.0, 2.0, 0.3), n_beams=180)
    hyps = localize(grid, [scan], search=SearchConfig(method="bnb"))
    assert len(hyps.candidates) >= 2
    a, b = hyps.candidates[0].pose, hyps.candidates[1].pose
    assert math.hypot(a[0] - b[0], a[1] - b[1]) > 0.5 or abs(float(angle_diff(a[2], b[2]))) > 0.3
    assert hyps.ambiguous


def test_bnb_region_and_cancel():
    grid = room_map()
    scan = raycast(grid, (2.3, 2.1, 0.4), n_beams=120)
    box = (5.5, 0.5, 9.5, 5.5)
    boxed = localize(grid, [scan], search=SearchConfig(method="bnb", region=box))
    for cand in boxed.candidates:
        x, y, _ = cand.pose
        assert box[0] - 0.2 <= x <= box[2] + 0.2 and box[1] - 0.2 <= y <= box[3] + 0.2
    with pytest.raises(SearchCancelled):
        localize(grid, [scan], search=SearchConfig(method="bnb"), progress=lambda f, stage: False)
    with pytest.raises(LocalizerError, match="no free cells inside the search region"):
        localize(grid, [scan], search=SearchConfig(method="bnb", region=(100, 100, 101, 101)))


def test_bnb_rejects_points_that_are_not_finite(small):
    _, field, _ = small
    bad = ScanPoints(np.array([[1.0, np.nan]]), np.array([1.0]), np.array([0.01]))
    with pytest.raises(LocalizerError, match="finite"):
        branch_and_bound(field, bad, ModelConfig(), SearchConfig())


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"bnb_points": 0}, "bnb_points"),
        ({"bnb_depth": 0}, "bnb_depth"),
        ({"bnb_margin": -1.0}, "bnb_margin"),
        ({"bnb_margin": math.nan}, "bnb_margin"),
        ({"bnb_tau_start": 0.0}, "bnb_tau_start"),
        ({"bnb_dives": -1}, "bnb_dives"),
        ({"bnb_refine_levels": 13}, "bnb_refine_levels"),
        ({"method": "fast"}, "method must be one of"),
    ],
)
def test_bad_bnb_config(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        SearchConfig(**kwargs)


def test_bnb_is_the_default_method():
    assert SearchConfig().method == "bnb"
