"""Kernels against the plain NumPy references of tests/naive.py: top-K insertion, ray casting,
quantizing (the bound and sampling kernels are checked in test_bnb.py and test_model.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from localizer.hypotheses import HypothesisConfig
from localizer.kernels.bnb import _topk_insert
from localizer.kernels.pyramid import _quantize_down
from localizer.kernels.ray import _raycast_counts

from . import naive

# --- top-K insertion of mutually distinct leaves --------------------------------------------


def _kernel_list(k_max):
    return np.full(k_max, np.inf), np.full(k_max, -1, np.int64), np.full(k_max, -1, np.int64), \
        np.full(k_max, -1, np.int64)


def _offer_all(leaves, k_max, rad2, yaw_steps, n_t):
    """Offer ``leaves`` one by one to the kernel and to the reference; compare after each."""
    kc, kr, kk, kt = _kernel_list(k_max)
    n = 0
    ref: list[tuple[float, int, int, int]] = []
    for cost, r, c, t in leaves:
        n = _topk_insert(float(cost), int(r), int(c), int(t), kc, kr, kk, kt, n, k_max, float(rad2),
                         float(yaw_steps), int(n_t))
        ref = naive.topk_insert(ref, (float(cost), int(r), int(c), int(t)), k_max, rad2, yaw_steps, n_t)
        got = [(float(kc[q]), int(kr[q]), int(kk[q]), int(kt[q])) for q in range(n)]
        assert got == ref, (cost, r, c, t)
        assert 0 <= n <= k_max
        # the kept leaves stay mutually distinct
        for a in range(n):
            for b in range(a + 1, n):
                assert not naive.same_leaf(got[a][1:], got[b][1:], rad2, yaw_steps, n_t)
    return ref


@pytest.mark.parametrize("seed", range(12))
def test_topk_insert_matches_the_reference(seed):
    rng = np.random.default_rng(seed)
    n_t = int(rng.choice([8, 12, 64]))
    k_max = int(rng.choice([1, 2, 3, 5, 8]))
    rad2 = float(rng.choice([0.5, 2.0, 4.0, 25.0, 9.5]))  # 25: (3, 4) lies exactly on the boundary
    yaw_steps = float(rng.choice([1.0, 1.5, 3.0, 6.5, n_t]))
    size = int(rng.choice([3, 6, 12]))
    n = 300
    costs = rng.integers(0, 6, n) * 0.5  # many ties
    costs[::7] = rng.uniform(0, 3, len(costs[::7]))
    rows = rng.integers(-2, size, n)
    cols = rng.integers(-2, size, n)
    heads = rng.integers(0, n_t, n)
    leaves = list(zip(costs, rows, cols, heads, strict=True))
    leaves[10:10] = [leaves[3]] * 3  # exact duplicates
    leaves[20:20] = [(costs[4], rows[4], cols[4], (heads[4] + n_t - 1) % n_t)]  # one heading back, round 0
    _offer_all(leaves, k_max, rad2, yaw_steps, n_t)


def test_topk_insert_hand_cases():
    n_t = 16
    # a better leaf at the same place replaces the worse one; a worse one is dropped
    assert _offer_all([(2.0, 0, 0, 0), (1.0, 0, 1, 1), (3.0, 1, 0, 0)], 3, 4.0, 2.0, n_t) == [(1.0, 0, 1, 1)]
    # equal cost: the kept leaf wins (no-worse covers)
    assert _offer_all([(1.0, 0, 0, 0), (1.0, 0, 1, 0)], 3, 4.0, 2.0, n_t) == [(1.0, 0, 0, 0)]
    # headings wrap: 0 and 15 are one step apart; 0 and 2 are two (not < 2)
    assert _offer_all([(1.0, 0, 0, 0), (0.5, 0, 0, 15)], 3, 4.0, 2.0, n_t) == [(0.5, 0, 0, 15)]
    assert _offer_all([(1.0, 0, 0, 0), (0.5, 0, 0, 2)], 3, 4.0, 2.0, n_t) == [(1.0, 0, 0, 0), (0.5, 0, 0, 2)]
    # distance strictly below sqrt(rad2): (3, 4) at rad2 = 25 is distinct
    assert _offer_all([(1.0, 0, 0, 0), (0.5, 3, 4, 0)], 3, 25.0, 2.0, n_t) == [(1.0, 0, 0, 0), (0.5, 3, 4, 0)]
    # the same place facing another way is distinct
    assert len(_offer_all([(1.0, 0, 0, 0), (0.5, 0, 0, 8)], 3, 4.0, 2.0, n_t)) == 2
    # a full list replaces its worst (the first of equal worst ones) only with a better leaf
    far = [(1.0, 0, 0, 0), (3.0, 10, 0, 0), (3.0, 20, 0, 0)]
    assert _offer_all([*far, (4.0, 30, 0, 0)], 3, 4.0, 2.0, n_t) == far
    assert _offer_all([*far, (2.0, 30, 0, 0)], 3, 4.0, 2.0, n_t) == [far[0], (2.0, 30, 0, 0), far[2]]
    # one new leaf can remove several kept ones it covers
    kept = [(2.0, 0, 0, 0), (2.5, 0, 2, 0), (1.0, 9, 9, 0)]
    assert _offer_all([*kept, (1.5, 0, 1, 0)], 3, 4.0, 2.0, n_t) == [(1.0, 9, 9, 0), (1.5, 0, 1, 0)]


def test_topk_rule_is_the_hypotheses_rule_in_cells():
    """`HypothesisConfig.in_cells` turns the metric rule into the kernel's units."""
    config = HypothesisConfig(nms_radius=0.5, nms_yaw=math.radians(20.0))
    res, n_t = 0.1, 72
    rad2, yaw_steps = config.in_cells(res, 2 * math.pi / n_t)
    rng = np.random.default_rng(4)
    for _ in range(300):
        a = (int(rng.integers(0, 12)), int(rng.integers(0, 12)), int(rng.integers(0, n_t)))
        b = (int(rng.integers(0, 12)), int(rng.integers(0, 12)), int(rng.integers(0, n_t)))
        poses = np.array([[(a[1] + 0.5) * res, -a[0] * res, a[2] * 2 * math.pi / n_t],
                          [(b[1] + 0.5) * res, -b[0] * res, b[2] * 2 * math.pi / n_t]])
        d = math.hypot(poses[0, 0] - poses[1, 0], poses[0, 1] - poses[1, 1])
        dyaw = abs(math.remainder(poses[0, 2] - poses[1, 2], 2 * math.pi))
        metric = d < config.nms_radius - 1e-9 and dyaw < config.nms_yaw - 1e-9
        far = d > config.nms_radius + 1e-9 or dyaw > config.nms_yaw + 1e-9
        if metric or far:  # off the boundaries, where units rounding decides
            assert naive.same_leaf(a, b, rad2, yaw_steps, n_t) == metric
            keep = config.distinct(poses, np.array([1.0, 2.0]), 2)
            assert len(keep) == (1 if metric else 2)


# --- ray casting ------------------------------------------------------------------------------


def _kernel_counts(shape, res, ox, oy, ex, ey, valid):
    hits = np.zeros(shape, np.int64)
    passes = np.zeros(shape, np.int64)
    _raycast_counts(hits, passes, float(res), int(shape[0]), *(np.ascontiguousarray(a, np.float64)
                                                               for a in (ox, oy, ex, ey)),
                    np.ascontiguousarray(valid, np.bool_))
    return hits, passes


@pytest.mark.parametrize("seed", range(6))
def test_raycast_counts_match_the_reference(seed):
    rng = np.random.default_rng(seed)
    shape = (int(rng.integers(1, 40)), int(rng.integers(1, 50)))
    res = float(rng.choice([0.05, 0.1, 0.37, 1.0]))
    h, w = shape[0] * res, shape[1] * res
    n = 400
    ox = rng.uniform(-0.3 * w, 1.3 * w, n)  # some start off the grid
    oy = rng.uniform(-0.3 * h, 1.3 * h, n)
    ex = rng.uniform(-0.5 * w, 1.5 * w, n)  # many leave it
    ey = rng.uniform(-0.5 * h, 1.5 * h, n)
    valid = rng.random(n) > 0.15
    ex[:20], ey[:20] = ox[:20], oy[:20]  # zero-length rays: a hit, no pass
    ex[20:40] = ox[20:40] + rng.uniform(-1.6, 1.6, 20) * res  # shorter than 1.5 cells: no pass
    ey[20:40] = oy[20:40]
    ox[40:60], oy[40:60], ex[40:60], ey[40:60] = ox[60], oy[60], ex[60], ey[60]  # duplicates count each time
    ex[60:80] = np.round(ex[60:80] / res) * res  # ends on cell edges
    ey[60:80] = np.round(ey[60:80] / res) * res
    got = _kernel_counts(shape, res, ox, oy, ex, ey, valid)
    want = naive.raycast_counts(shape, res, ox, oy, ex, ey, valid)
    np.testing.assert_array_equal(got[0], want[0])
    np.testing.assert_array_equal(got[1], want[1])
    assert got[0].sum() <= valid.sum()
    # invalid rays mark nothing
    none = _kernel_counts(shape, res, ox, oy, ex, ey, np.zeros(n, bool))
    assert not none[0].any() and not none[1].any()


def test_raycast_hand_cases():
    # along row 0 of a 1 x 10 grid from the centre of cell 0 to the centre of cell 5
    hits, passes = _kernel_counts((1, 10), 1.0, [0.5], [0.5], [5.5], [0.5], [True])
    assert passes[0].tolist() == [1, 1, 1, 1, 1, 0, 0, 0, 0, 0]  # the wall cell is never passed
    assert hits[0].tolist() == [0, 0, 0, 0, 0, 1, 0, 0, 0, 0]
    # image order: v up is row up; a ray up column 1 of a 4 x 3 grid ends in row 0
    hits, passes = _kernel_counts((4, 3), 1.0, [1.5], [0.5], [1.5], [3.5], [True])
    assert hits[:, 1].tolist() == [1, 0, 0, 0] and passes[:, 1].tolist() == [0, 1, 1, 1]
    # floor, not truncation: an end half a cell left of (or below) the grid hits nothing
    hits, passes = _kernel_counts((1, 4), 1.0, [3.5], [0.5], [-0.5], [0.5], [True])
    assert not hits.any() and passes[0].tolist() == [0, 1, 1, 1]  # samples stop one cell short
    hits, _ = _kernel_counts((2, 2), 1.0, [0.5], [1.5], [0.5], [-0.5], [True])
    assert not hits.any()
    # a zero-length ray is a hit where it stands
    hits, passes = _kernel_counts((2, 2), 1.0, [1.5], [1.5], [1.5], [1.5], [True])
    assert hits.tolist() == [[0, 1], [0, 0]] and not passes.any()
    for got in (hits, passes):
        assert got.dtype == np.int64


def test_raycast_counts_add_up():
    hits = np.full((3, 3), 5, np.int64)
    passes = np.full((3, 3), 7, np.int64)
    _raycast_counts(hits, passes, 1.0, 3, np.array([0.5]), np.array([1.5]), np.array([2.5]), np.array([1.5]),
                    np.array([True]))
    assert hits[1].tolist() == [5, 5, 6] and passes[1].tolist() == [8, 8, 7]


# --- quantizing ---------------------------------------------------------------------------


@pytest.mark.parametrize("quantum", [0.1 / 8, 0.05 / 8, 0.37 / 8, 1.0 / 8, 0.025 / 8, 0.3])
def test_quantize_down_matches_the_reference(quantum):
    rng = np.random.default_rng(int(quantum * 1e6))
    d = rng.uniform(-1, 300 * quantum, (17, 23))
    d[0, :5] = [np.nan, np.inf, -np.inf, 0.0, -0.0]
    d[1, :6] = np.arange(6) * quantum  # exact multiples
    d[2, :3] = [255 * quantum, 254.999 * quantum, 1e300]
    out = np.empty(d.shape, np.uint8)
    _quantize_down(d, out, quantum, 255)
    np.testing.assert_array_equal(out, naive.quantize_down(d, quantum))
    # every value stays a lower bound, q quantum <= d, at most one below the largest such q
    finite = np.isfinite(d)
    q = out.astype(float)
    assert np.all(q[finite] * quantum <= np.maximum(d[finite], 0.0))
    above = np.minimum(q + 2, 255) * quantum
    assert np.all(((above > d) | (q + 2 > 255))[~np.isnan(d)])
    assert out[0, 0] == 0 and out[0, 1] == 255 and out[0, 2] == 0
    assert out[2, 0] == 255 and out[2, 2] == 255
