"""The hot loops, JIT-compiled with Numba; the only place where they live.

Every function here is private, takes only contiguous float64/int64 arrays and scalars,
and raises nothing: `model` and `search` validate, convert and assemble around them.

Conventions shared by all kernels
---------------------------------
``dist`` is the padded distance field in image order (`field.DistanceField`). A point
``(u, v)`` in the grid frame G (metres, origin at the map's lower-left corner, axes along
the image) has fractional padded indices ``col = u/res - 0.5 + pad`` and
``row = n_rows - 0.5 - v/res + pad``; cell centres are integers. Poses given to the
kernels are poses of the robot base in G.

Loss ids: 0 Gaussian ``d²/2σ²`` (eq 10); 1 truncated ``min(d², c²σ²)/2σ²``;
2 hit/random mixture ``-log((1-w) exp(-d²/2σ²) + w) + log(1)``. All are monotone in d.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

GAUSSIAN, TRUNCATED, MIXTURE = 0, 1, 2


@njit(cache=True, inline="always")
def _sample(dist, res, pad, n_rows, outside, u, v):  # type: ignore[no-untyped-def]
    """Bilinear sample of the padded field at grid-frame point (u, v); JIT-compiled."""
    col = u / res - 0.5 + pad
    row = n_rows - 0.5 - v / res + pad
    h, w = dist.shape
    if not (col >= 0.0 and row >= 0.0 and col <= w - 1.0 and row <= h - 1.0):
        return outside
    c0 = min(int(col), w - 2)
    r0 = min(int(row), h - 2)
    fc = col - c0
    fr = row - r0
    top = dist[r0, c0] * (1.0 - fc) + dist[r0, c0 + 1] * fc
    bottom = dist[r0 + 1, c0] * (1.0 - fc) + dist[r0 + 1, c0 + 1] * fc
    return top * (1.0 - fr) + bottom * fr


@njit(cache=True, inline="always")
def _loss(d, sig2, loss_id, param):  # type: ignore[no-untyped-def]
    """Per-point cost of distance d with variance sig2; JIT-compiled."""
    z = d * d / (2.0 * sig2)
    if loss_id == GAUSSIAN:
        return z
    if loss_id == TRUNCATED:
        return min(z, 0.5 * param * param)
    # mixture: param is the random-return weight w in (0, 1)
    return -math.log((1.0 - param) * math.exp(-z) + param)


@njit(cache=True)
def _pose_cost(dist, res, pad, n_rows, outside, px, py, sig2, loss_id, param, x, y, th):  # type: ignore[no-untyped-def]
    """J(q) at one grid-frame pose (x, y, th) for base-frame points (px, py); JIT-compiled."""
    c = math.cos(th)
    s = math.sin(th)
    total = 0.0
    for i in range(px.shape[0]):
        u = x + c * px[i] - s * py[i]
        v = y + s * px[i] + c * py[i]
        d = _sample(dist, res, pad, n_rows, outside, u, v)
        total += _loss(d, sig2[i], loss_id, param)
    return total


@njit(cache=True, parallel=True)
def _batch_costs(dist, res, pad, n_rows, outside, px, py, sig2, loss_id, param, poses):  # type: ignore[no-untyped-def]
    """J(q) for each row ``(x, y, th)`` of ``poses`` (N, 3); JIT-compiled, parallel."""
    n = poses.shape[0]
    out = np.empty(n)
    for k in prange(n):
        out[k] = _pose_cost(
            dist, res, pad, n_rows, outside, px, py, sig2, loss_id, param,
            poses[k, 0], poses[k, 1], poses[k, 2],
        )
    return out


@njit(cache=True, parallel=True)
def _grid_costs(dist, res, pad, n_rows, outside, px, py, sig2, loss_id, param, positions, thetas):  # type: ignore[no-untyped-def]
    """J over the product of ``thetas`` (T,) and ``positions`` (M, 2); returns (T, M).

    The points are rotated once per heading, then translated to every position, which is
    the coarse grid of method.md §6.1. JIT-compiled, parallel over headings; each thread
    writes its own rows, so the result is deterministic.
    """
    n_t = thetas.shape[0]
    n_m = positions.shape[0]
    n_p = px.shape[0]
    out = np.empty((n_t, n_m))
    for t in prange(n_t):
        c = math.cos(thetas[t])
        s = math.sin(thetas[t])
        rx = np.empty(n_p)
        ry = np.empty(n_p)
        for i in range(n_p):
            rx[i] = c * px[i] - s * py[i]
            ry[i] = s * px[i] + c * py[i]
        for m in range(n_m):
            x = positions[m, 0]
            y = positions[m, 1]
            total = 0.0
            for i in range(n_p):
                d = _sample(dist, res, pad, n_rows, outside, x + rx[i], y + ry[i])
                total += _loss(d, sig2[i], loss_id, param)
            out[t, m] = total
    return out


@njit(cache=True)
def _point_distances(dist, res, pad, n_rows, outside, px, py, x, y, th):  # type: ignore[no-untyped-def]
    """D_m(r_i(q)) for every point at one pose; JIT-compiled."""
    c = math.cos(th)
    s = math.sin(th)
    out = np.empty(px.shape[0])
    for i in range(px.shape[0]):
        out[i] = _sample(dist, res, pad, n_rows, outside, x + c * px[i] - s * py[i], y + s * px[i] + c * py[i])
    return out


@njit(cache=True)
def _raycast_counts(hits, passes, res, n_rows, ox, oy, ex, ey, valid):  # type: ignore[no-untyped-def]
    """Accumulate endpoint hits and pass-throughs of rays (ox, oy) → (ex, ey); JIT-compiled.

    ``hits`` and ``passes`` are (rows, cols) int64 counters in image order over a grid
    whose lower-left corner is the grid-frame origin. Rays with ``valid`` False (no
    return) mark nothing. Free cells are sampled every half cell up to one cell short of
    the endpoint, so the wall cell itself is never counted as passed.
    """
    h, w = hits.shape
    for k in range(ex.shape[0]):
        if not valid[k]:
            continue
        dx = ex[k] - ox[k]
        dy = ey[k] - oy[k]
        length = math.sqrt(dx * dx + dy * dy)
        n = int((length - res) / (0.5 * res))
        last_r = -1
        last_c = -1
        for j in range(max(n, 0)):
            t = (j * 0.5 * res) / length
            c = int((ox[k] + t * dx) / res)
            r = n_rows - 1 - int((oy[k] + t * dy) / res)
            if r == last_r and c == last_c:
                continue
            last_r = r
            last_c = c
            if 0 <= r < h and 0 <= c < w:
                passes[r, c] += 1
        c = int(ex[k] / res)
        r = n_rows - 1 - int(ey[k] / res)
        if 0 <= r < h and 0 <= c < w:
            hits[r, c] += 1
