import dataclasses
import math

import numba
import numpy as np
import pytest

from localizer.api import localize
from localizer.errors import ConfigError, LocalizerError
from localizer.hypotheses import HypothesisConfig, angle_diff
from localizer.kernels.bnb import _node_value
from localizer.kernels.pyramid import _sliding_min_cols, _sliding_min_rows
from localizer.maps import FREE, OCCUPIED, OccupancyMap
from localizer.model import ModelConfig, ScanPoints, grid_costs, scan_points
from localizer.prepared import prepare
from localizer.pyramid import QUANTA_PER_CELL, build_pyramid, free_pyramid
from localizer.search import BnbConfig, SearchCancelled, SearchConfig, branch_and_bound, exhaustive_leaves
from localizer.search.headings import heading_levels, heading_tables, search_points
from localizer.search.tree import Roots, problem
from localizer.settings import Settings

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
    prepared = prepare(grid, pad_m=0.3)
    scan = raycast(grid, (2.63, 1.37, 0.4), n_beams=90, range_max=6.0, noise=0.01, seed=3)
    assert scan.valid.sum() > 80
    return prepared, prepared.field, scan


@pytest.mark.parametrize("shape", [(1, 1), (7, 13), (40, 65), (3, 130)])
@pytest.mark.parametrize("window", [1, 2, 3, 5, 17, 200])
def test_sliding_min_matches_naive(shape, window):
    rng = np.random.default_rng(11)
    a = rng.integers(0, 255, shape).astype(np.uint8)
    tmp = np.empty_like(a)
    out = np.empty_like(a)
    _sliding_min_rows(a, tmp, window)
    _sliding_min_cols(tmp, out, window)
    np.testing.assert_array_equal(out, naive.windowed_min(a, window))
    f = rng.uniform(0, 5, shape)
    f_out = np.empty_like(f)
    _sliding_min_cols(f, f_out, window)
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
    free = free_pyramid(allowed, 3)
    flat, off, widths, heights = free.flat, free.offsets, free.widths, free.heights
    for k in range(4):
        level = flat[off[k] : off[k] + heights[k] * widths[k]].reshape(heights[k], widths[k])
        np.testing.assert_array_equal(free.level(k), level)
        s = 1 << k
        for i in range(heights[k]):
            for j in range(widths[k]):
                assert level[i, j] == allowed[i * s : (i + 1) * s, j * s : (j + 1) * s].any()


def test_heading_levels_split_evenly():
    for n_min in (8, 100, 1305, 5000):
        n, top = heading_levels(n_min, 6)
        assert (n >= n_min and n % (1 << top) == 0 and (n >> top) >= 8) or top == 0


def _setup(prepared, scan, loss, points=40):
    """Search points, heading tables, pyramid and kernel bundle as `branch_and_bound` builds them."""
    field = prepared.field
    model = ModelConfig(loss=loss)
    config = BnbConfig(points=points, depth=4, heading_quantile=1.0)  # headings enough for 3 heading levels
    pts, n_t, top_j = search_points(scan_points([scan], model), config, field.resolution)
    tables = heading_tables(pts.xy[:, 0], pts.xy[:, 1], field.resolution, n_t, top_j)
    pyr = prepared.pyramid(4)
    no_roots = np.zeros(0, np.int64)  # `_node_value` reads no roots
    prob = problem(prepared, pts, tables, model, None, Roots(4, top_j, no_roots, no_roots, no_roots))
    return model, prob, pts, tables, pyr


def _kernel_value(prob, k, j, r0, c0, u):
    return _node_value(prob, k, j, r0, c0, u)


@pytest.mark.parametrize("loss", LOSSES)
def test_bound_matches_naive_and_is_admissible(small, loss):
    prepared, field, scan = small
    model, prob, pts, tables, pyr = _setup(prepared, scan, loss)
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
        got = _kernel_value(prob, k, j, r0, c0, u)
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
    prepared, field, scan = small
    model, prob, pts, tables, pyr = _setup(prepared, scan, loss)
    rng = np.random.default_rng(8)
    for _ in range(40):
        r = int(rng.integers(-3, field.n_rows + 3))
        c = int(rng.integers(-3, field.n_cols + 3))
        t = int(rng.integers(0, tables.n_headings))
        got = _kernel_value(prob, 0, 0, r, c, t)
        pose = naive.cell_poses(field.n_rows, field.resolution, [r], [c], [t * tables.step])
        want = naive.pose_costs(field.distance, field.pad, field.n_rows, field.resolution, field.outside,
                                pts.xy[:, 0], pts.xy[:, 1], pts.sigma2, loss, model.loss_param, pose)[0]
        assert got == pytest.approx(want, rel=1e-9)


@pytest.mark.parametrize("loss", LOSSES)
@pytest.mark.parametrize("origin", [(0.0, 0.0, 0.0), (2.0, -1.0, 2.5)])
def test_bnb_finds_the_exhaustive_grid_minimum(loss, origin):
    grid = _small_map(origin)
    prepared = prepare(grid, pad_m=0.3)
    field = prepared.field
    ox, oy, oyaw = origin
    c, s = math.cos(oyaw), math.sin(oyaw)
    truth = (ox + c * 0.75 - s * 1.55, oy + s * 0.75 + c * 1.55, oyaw + 2.2)
    scan = raycast(grid, truth, n_beams=90, range_max=6.0, noise=0.01, seed=4)
    model = ModelConfig(loss=loss)
    cfg = Settings(model=model).replace(bnb_points=40, bnb_depth=4, bnb_margin=math.inf, top_k=3)
    points = scan_points([scan], model)
    found = branch_and_bound(prepared, points, model, cfg.search, cfg.bnb, cfg.hypotheses)
    # exhaustive: every free cell centre times every heading, with the same points
    pts, n_t, _ = search_points(points, cfg.bnb, field.resolution)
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
    prepared, field, scan = small
    model = ModelConfig()
    cfg = Settings.from_options(bnb_points=60, bnb_depth=4, bnb_margin=math.inf)
    points = scan_points([scan], model)
    old = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        one = branch_and_bound(prepared, points, model, cfg.search, cfg.bnb, cfg.hypotheses)
        numba.set_num_threads(old)
        many = branch_and_bound(prepared, points, model, cfg.search, cfg.bnb, cfg.hypotheses)
    finally:
        numba.set_num_threads(old)
    np.testing.assert_array_equal(one.poses, many.poses)
    np.testing.assert_array_equal(one.cost, many.cost)


@pytest.mark.parametrize("region", [None, (0.5, 0.4, 1.9, 1.6)])
@pytest.mark.parametrize("origin", [(0.0, 0.0, 0.0), (2.0, -1.0, 2.5)])
def test_bnb_best_leaf_equals_exhaustive_leaves(origin, region):
    grid = _small_map(origin)
    prepared = prepare(grid, pad_m=0.3)
    ox, oy, oyaw = origin
    c, s = math.cos(oyaw), math.sin(oyaw)
    truth = (ox + c * 2.35 - s * 0.65, oy + s * 2.35 + c * 0.65, oyaw - 1.1)
    scan = raycast(grid, truth, n_beams=90, range_max=6.0, noise=0.01, seed=9)
    model = ModelConfig()
    if region is not None:  # the region is given in the map's own frame
        corners = np.array([[region[0], region[1]], [region[2], region[3]], [region[0], region[3]],
                            [region[2], region[1]]])
        x = ox + c * corners[:, 0] - s * corners[:, 1]
        y = oy + s * corners[:, 0] + c * corners[:, 1]
        region = (float(x.min()), float(y.min()), float(x.max()), float(y.max()))
    cfg = Settings(model=model).replace(bnb_points=40, bnb_depth=4, region=region)
    points = scan_points([scan], model)
    found = branch_and_bound(prepared, points, model, cfg.search, cfg.bnb, cfg.hypotheses)
    pose, cost, lookups = exhaustive_leaves(prepared, points, model, cfg.search, cfg.bnb)
    assert found.cost[0] == pytest.approx(cost, rel=1e-12, abs=1e-12)
    pts, n_t, _ = search_points(points, cfg.bnb, prepared.frame.resolution)
    assert lookups == n_t * int(prepared.allowed(cfg.search.region).sum()) * len(pts)
    assert found.stats.headings == n_t and found.stats.best_cost == found.cost[0]
    # the exhaustive pose is a leaf: a cell centre in the grid frame
    np.testing.assert_allclose(pose[:2] % prepared.frame.resolution, prepared.frame.resolution / 2, atol=1e-9)


def test_given_incumbents_keep_the_best_leaf_exact_and_only_change_the_work(small):
    prepared, _, scan = small
    model = ModelConfig()
    cfg = Settings(model=model).replace(bnb_points=40, bnb_depth=4)
    points = scan_points([scan], model)
    found = branch_and_bound(prepared, points, model, cfg.search, cfg.bnb, cfg.hypotheses)
    at_best = branch_and_bound(prepared, points, model, cfg.search, cfg.bnb, cfg.hypotheses,
                               incumbents=found.poses[:1])
    assert at_best.cost[0] == found.cost[0] and at_best.stats.sub_lookups == 0
    np.testing.assert_array_equal(at_best.poses[0], found.poses[0])
    assert at_best.stats.incumbent == found.cost[0]  # J*'s own pose: the least threshold
    far = found.poses[-1:] + np.array([[0.0, 0.0, math.pi]])  # a poor incumbent: more work, same answer
    worse = branch_and_bound(prepared, points, model, cfg.search, cfg.bnb, cfg.hypotheses, incumbents=far)
    assert worse.cost[0] == found.cost[0] and worse.lookups >= at_best.lookups
    for bad in (np.array([[-50.0, 0.5, 0.0]]), np.array([[np.nan, 0.5, 0.0]]), np.empty((0, 3)), np.zeros((1, 2))):
        with pytest.raises(LocalizerError, match="incumbent"):
            branch_and_bound(prepared, points, model, cfg.search, cfg.bnb, cfg.hypotheses, incumbents=bad)


@pytest.mark.parametrize("truth", [(2.3, 2.1, 0.4), (8.6, 1.4, -2.6)])
def test_localize_with_bnb_finds_the_true_pose(truth):
    grid = room_map()
    scan = raycast(grid, truth, n_beams=180, noise=0.01)
    hyps = localize(grid, [scan], Settings.from_options(method="bnb"))
    best = hyps.best.pose
    assert math.hypot(best[0] - truth[0], best[1] - truth[1]) < 0.06
    assert abs(float(angle_diff(best[2], truth[2]))) < math.radians(1.0)
    assert hyps.best.covariance_ok
    assert hyps.stats.lookups > 0
    tree = hyps.stats.bnb
    assert tree is not None
    assert tree.searched_roots <= tree.roots * tree.rounds


def test_bnb_keeps_distinct_runners_up_in_a_symmetric_room():
    grid = room_map(pillar=False)
    scan = raycast(grid, (3.0, 2.0, 0.3), n_beams=180)
    hyps = localize(grid, [scan], Settings.from_options(method="bnb"))
    assert len(hyps.candidates) >= 2
    a, b = hyps.candidates[0].pose, hyps.candidates[1].pose
    assert math.hypot(a[0] - b[0], a[1] - b[1]) > 0.5 or abs(float(angle_diff(a[2], b[2]))) > 0.3
    assert hyps.ambiguous


def test_bnb_region_and_cancel():
    grid = room_map()
    scan = raycast(grid, (2.3, 2.1, 0.4), n_beams=120)
    box = (5.5, 0.5, 9.5, 5.5)
    boxed = localize(grid, [scan], Settings.from_options(method="bnb", region=box))
    for cand in boxed.candidates:
        x, y, _ = cand.pose
        assert box[0] - 0.2 <= x <= box[2] + 0.2 and box[1] - 0.2 <= y <= box[3] + 0.2
    with pytest.raises(SearchCancelled):
        localize(grid, [scan], Settings.from_options(method="bnb"), progress=lambda f, stage: False)
    with pytest.raises(LocalizerError, match="no free cells inside the search region"):
        localize(grid, [scan], Settings.from_options(method="bnb", region=(100, 100, 101, 101)))


def test_bnb_rejects_points_that_are_not_finite(small):
    prepared, _, _ = small
    bad = ScanPoints(np.array([[1.0, np.nan]]), np.array([1.0]), np.array([0.01]))
    with pytest.raises(LocalizerError, match="finite"):
        branch_and_bound(prepared, bad, ModelConfig(), SearchConfig(), BnbConfig(), HypothesisConfig())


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
        Settings.from_options(**kwargs)


def test_bnb_is_the_default_method():
    assert SearchConfig().method == "bnb"


def test_returns_beyond_the_whole_map_do_not_set_the_heading_step():
    """A few 900 m readings (valid up to 1 km) land off the map at every pose: same T, same answer."""
    grid = room_map()
    scan = raycast(grid, (2.3, 2.1, 0.4), n_beams=240)
    far = scan.ranges.copy()
    far[:4] = 900.0
    far_scan = dataclasses.replace(scan, ranges=far, range_max=1000.0)
    a, b = localize(grid, [scan]), localize(grid, [far_scan])
    assert b.stats.to_dict()["headings"] == a.stats.to_dict()["headings"]
    assert math.hypot(b.best.pose[0] - a.best.pose[0], b.best.pose[1] - a.best.pose[1]) < 0.05


def test_heading_step_follows_the_median_range_not_the_farthest_return():
    from localizer.search.headings import heading_count

    ranges = np.concatenate([np.full(99, 2.0), [40.0]])
    angles = np.linspace(-math.pi, math.pi, 100, endpoint=False)
    xy = np.column_stack([ranges * np.cos(angles), ranges * np.sin(angles)])
    pts = ScanPoints(xy, ranges, np.full(100, 0.01), np.zeros((100, 2)))
    assert heading_count(pts, 0.05, quantile=0.5) == math.ceil(2 * math.pi * 2.0 / 0.05)  # 252, not 5027
    assert heading_count(pts, 0.05, quantile=1.0) == math.ceil(2 * math.pi * 40.0 / 0.05)
    _, n_t, _ = search_points(pts, BnbConfig(points=100, depth=4), 0.05)
    assert n_t < 300


def test_a_better_leaf_lowers_the_ray_models_threshold(small):
    """The threshold J(q0) + extra(q0) of the ray model's pool drops to J(q) + extra(q) for each
    better leaf q found; the best leaf stays the exact one, and the margin stays searched.
    """
    prepared, field, scan = small
    model = ModelConfig()
    cfg = Settings.from_options(bnb_points=60, bnb_depth=4)
    points = scan_points([scan], model)
    margin = cfg.hypotheses.default_margin

    def wide(pts: ScanPoints, poses: np.ndarray) -> float:
        return 2.0 * len(pts)  # the incumbent, and every leaf after it, look bad to the rays

    asked: list[int] = []

    def narrowing(pts: ScanPoints, poses: np.ndarray) -> float:
        asked.append(1)
        return 2.0 * len(pts) if len(asked) == 1 else 0.0  # only the incumbent looks bad

    plain = branch_and_bound(prepared, points, model, cfg.search, cfg.bnb, cfg.hypotheses, pool=20, extra=wide,
                             extra_cap=10.0)
    narrowed = branch_and_bound(prepared, points, model, cfg.search, cfg.bnb, cfg.hypotheses, pool=20,
                                extra=narrowing, extra_cap=10.0)
    n = len(narrowed.points)
    assert len(asked) >= 2  # the search asked again at a leaf it found
    np.testing.assert_array_equal(plain.poses[0], narrowed.poses[0])
    assert plain.cost[0] == narrowed.cost[0]
    assert narrowed.exact_below >= narrowed.cost[0] + margin * n * (1 - 1e-9)
    assert narrowed.exact_below < plain.exact_below
    assert narrowed.lookups < plain.lookups
