"""J(q) of method.md eq 10 at poses and over grids of poses; JIT-compiled.

J sums ``ρ(d_i²/(2σ_i²))`` over the points, with ``d_i`` the bilinear sample of the
distance field under point i (`common`). Parallel kernels write their own output rows
only, so the results do not depend on the thread count.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from .common import _rho, _sample


@njit(cache=True)
def _pose_cost(field, pts, loss, x, y, th):  # type: ignore[no-untyped-def]
    """J(q) at one grid-frame pose (x, y, th)."""
    c = math.cos(th)
    s = math.sin(th)
    px = pts.px
    py = pts.py
    total = 0.0
    for i in range(px.shape[0]):
        u = x + c * px[i] - s * py[i]
        v = y + s * px[i] + c * py[i]
        d = _sample(field, u, v)
        total += _rho(d * d / (2.0 * pts.sig2[i]), loss.loss_id, loss.param)
    return total


@njit(cache=True, parallel=True)
def _batch_costs(field, pts, loss, poses):  # type: ignore[no-untyped-def]
    """J(q) for each row ``(x, y, th)`` of ``poses`` (N, 3); parallel over poses."""
    n = poses.shape[0]
    out = np.empty(n)
    for k in prange(n):
        out[k] = _pose_cost(field, pts, loss, poses[k, 0], poses[k, 1], poses[k, 2])
    return out


@njit(cache=True, parallel=True)
def _grid_costs(field, pts, loss, positions, thetas):  # type: ignore[no-untyped-def]
    """J over the product of ``thetas`` (T,) and ``positions`` (M, 2); returns (T, M).

    The points are rotated once per heading, then translated to every position: the
    coarse grid of method.md §6.1. Parallel over headings.
    """
    n_t = thetas.shape[0]
    n_m = positions.shape[0]
    px = pts.px
    py = pts.py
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
                d = _sample(field, x + rx[i], y + ry[i])
                total += _rho(d * d / (2.0 * pts.sig2[i]), loss.loss_id, loss.param)
            out[t, m] = total
    return out


@njit(cache=True)
def _point_distances(field, px, py, x, y, th):  # type: ignore[no-untyped-def]
    """D_m(r_i(q)) for every point at one grid-frame pose."""
    c = math.cos(th)
    s = math.sin(th)
    out = np.empty(px.shape[0])
    for i in range(px.shape[0]):
        out[i] = _sample(field, x + c * px[i] - s * py[i], y + s * px[i] + c * py[i])
    return out
