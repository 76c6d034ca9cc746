"""J(q) of method.md eq 10 at poses and over grids of poses; JIT-compiled.

J sums ``ρ(d_i²/(2σ_i²))`` over the points, with ``d_i`` the bilinear sample of the
distance field under point i (`common`). Parallel kernels write their own output rows
only, so the results do not depend on the thread count.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .common import FieldView, LossView, PointsView, _rho, _sample
from .threads import share, split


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


def _batch_costs(field: FieldView, pts: PointsView, loss: LossView, poses: np.ndarray) -> np.ndarray:
    """J(q) for each row ``(x, y, th)`` of ``poses`` (N, 3); shared over poses between threads."""
    out = np.empty(poses.shape[0])
    split(_pose_costs, poses.shape[0], field, pts, loss, poses, out, min_share=32)
    return out


@share
def _pose_costs(start, stride, field, pts, loss, poses, out):  # type: ignore[no-untyped-def]
    """The rows ``start, start + stride, ...`` of `_batch_costs`."""
    for k in range(start, poses.shape[0], stride):
        out[k] = _pose_cost(field, pts, loss, poses[k, 0], poses[k, 1], poses[k, 2])


def _grid_costs(field: FieldView, pts: PointsView, loss: LossView, positions: np.ndarray,
                thetas: np.ndarray) -> np.ndarray:
    """J over the product of ``thetas`` (T,) and ``positions`` (M, 2); returns (T, M).

    The points are rotated once per heading, then translated to every position: the
    coarse grid of method.md §6.1. Shared over headings between threads.
    """
    out = np.empty((thetas.shape[0], positions.shape[0]))
    split(_heading_costs, thetas.shape[0], field, pts, loss, positions, thetas, out)
    return out


@share
def _heading_costs(start, stride, field, pts, loss, positions, thetas, out):  # type: ignore[no-untyped-def]
    """The headings ``start, start + stride, ...`` of `_grid_costs`."""
    n_t = thetas.shape[0]
    n_m = positions.shape[0]
    px = pts.px
    py = pts.py
    n_p = px.shape[0]
    for t in range(start, n_t, stride):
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


@njit(cache=True)
def _point_distances(field, px, py, x, y, th):  # type: ignore[no-untyped-def]
    """D_m(r_i(q)) for every point at one grid-frame pose."""
    c = math.cos(th)
    s = math.sin(th)
    out = np.empty(px.shape[0])
    for i in range(px.shape[0]):
        out[i] = _sample(field, x + c * px[i] - s * py[i], y + s * px[i] + c * py[i])
    return out
