"""What every kernel shares: the argument bundles, bilinear sampling and the losses.

Conventions
-----------
``dist`` is the padded distance field in image order (`localizer.field.DistanceField`).
A point ``(u, v)`` in the grid frame G (`localizer.frames`: metres, origin at the map's
lower-left corner) has fractional padded indices ``col = u/res - 0.5 + pad`` and
``row = n_rows - 0.5 - v/res + pad``; cell centres are integers, as in
`localizer.frames.grid_to_cell`. Poses given to the kernels are robot base poses in G.

Loss ids: 0 Gaussian ``z`` (eq 10); 1 truncated ``min(z, c²/2)``; 2 hit/random mixture
``-log((1-w) exp(-z) + w)``, all of ``z = d²/(2σ²)``. All are >= 0 and non-decreasing
in d, which the branch and bound's bounds rely on.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

GAUSSIAN, TRUNCATED, MIXTURE = 0, 1, 2


class FieldView(NamedTuple):
    """The distance field as the kernels read it (`localizer.field.DistanceField.view`)."""

    dist: np.ndarray
    res: float
    pad: int
    n_rows: int
    outside: float


class PointsView(NamedTuple):
    """Base-frame scan points and their variances σᵢ² (`localizer.model.ScanPoints.view`)."""

    px: np.ndarray
    py: np.ndarray
    sig2: np.ndarray


class LossView(NamedTuple):
    """The loss: its id (`GAUSSIAN`, `TRUNCATED`, `MIXTURE`) and its one parameter."""

    loss_id: int
    param: float


@njit(cache=True, inline="always")
def _rho(z, loss_id, param):  # type: ignore[no-untyped-def]
    """ρ(z) of ``z = d²/(2σ²)`` for loss ``loss_id``: the one definition of the losses."""
    if loss_id == GAUSSIAN:
        return z
    if loss_id == TRUNCATED:
        return min(z, 0.5 * param * param)
    # mixture: param is the random-return weight w in (0, 1)
    return -math.log((1.0 - param) * math.exp(-z) + param)


@njit(cache=True, inline="always")
def _cell_containing(u, v, res, n_rows):  # type: ignore[no-untyped-def]
    """``(row, col)`` of the map cell that contains grid-frame point (u, v): the kernels'
    copy of `localizer.frames.cell_containing` (the indices may lie off the map).
    """
    return n_rows - 1 - int(math.floor(v / res)), int(math.floor(u / res))


@njit(cache=True, inline="always")
def _bilinear(dist, r0, c0, fr, fc):  # type: ignore[no-untyped-def]
    """Bilinear interpolation between cells (r0, c0) .. (r0 + 1, c0 + 1) at fractions (fr, fc)."""
    top = dist[r0, c0] * (1.0 - fc) + dist[r0, c0 + 1] * fc
    bottom = dist[r0 + 1, c0] * (1.0 - fc) + dist[r0 + 1, c0 + 1] * fc
    return top * (1.0 - fr) + bottom * fr


@njit(cache=True, inline="always")
def _sample(field, u, v):  # type: ignore[no-untyped-def]
    """Bilinear sample of the padded field at grid-frame point (u, v)."""
    dist = field.dist
    col = u / field.res - 0.5 + field.pad
    row = field.n_rows - 0.5 - v / field.res + field.pad
    h, w = dist.shape
    if not (col >= 0.0 and row >= 0.0 and col <= w - 1.0 and row <= h - 1.0):
        return field.outside
    c0 = min(int(col), w - 2)
    r0 = min(int(row), h - 2)
    return _bilinear(dist, r0, c0, row - r0, col - c0)
