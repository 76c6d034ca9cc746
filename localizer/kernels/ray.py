"""Ray casting through an occupancy grid; JIT-compiled.

`_raycast_counts` builds maps from logs (`localizer.mapping`); `_ray_counts` and
`_beam_classes` are the ray model that ranks poses (`localizer.rank`).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .common import FieldView, _cell_containing, _sample
from .threads import share, split


@njit(cache=True)
def _raycast_counts(hits, passes, res, n_rows, ox, oy, ex, ey, valid):  # type: ignore[no-untyped-def]
    """Accumulate endpoint hits and pass-throughs of rays (ox, oy) → (ex, ey); JIT-compiled.

    ``hits`` and ``passes`` are (rows, cols) int64 counters in image order over a grid
    whose lower-left corner is the grid-frame origin; a point counts in the cell that
    contains it (`localizer.frames.cell_containing`). Rays with ``valid`` False (no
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
            r, c = _cell_containing(ox[k] + t * dx, oy[k] + t * dy, res, n_rows)
            if r == last_r and c == last_c:
                continue
            last_r = r
            last_c = c
            if 0 <= r < h and 0 <= c < w:
                passes[r, c] += 1
        r, c = _cell_containing(ex[k], ey[k], res, n_rows)
        if 0 <= r < h and 0 <= c < w:
            hits[r, c] += 1


# ---------------------------------------------------------------------------------------
# The ray model (`localizer.rank`): what each beam says about a pose beyond its endpoint.
#
# ``cells`` (n_rows, n_cols) uint8 is the map: 0 free, 1 occupied, 2 unknown, in image
# order; a point belongs to the cell that contains it, and off the map is unknown. A beam
# runs from its lidar's origin to its endpoint. It *sees through* a wall when its ray
# crosses an occupied cell (the segment meets the cell's square) more than ``skip``
# metres before its endpoint; otherwise it is an *inlier* when its endpoint lies within
# sqrt(``far2[i]``) of an occupied cell (the distance field, sampled as J samples it), or
# an unexplained return in *free* space or in *unknown* space. The ray is walked cell by
# cell (Amanatides & Woo 1987, "A fast voxel traversal algorithm"), so no cell it
# crosses is skipped.

BEAM_INLIER, BEAM_THROUGH, BEAM_FREE, BEAM_UNKNOWN = 0, 1, 2, 3


@njit(cache=True, inline="always")
def _class_at(cells, col, k):  # type: ignore[no-untyped-def]
    """Class of cell column ``col``, row ``k`` counted from the bottom; 2 off the map."""
    n_rows, n_cols = cells.shape
    r = n_rows - 1 - k
    if r < 0 or r >= n_rows or col < 0 or col >= n_cols:
        return 2
    return cells[r, col]


@njit(cache=True)
def _first_wall(cells, res, ax, ay, ex, ey, skip):  # type: ignore[no-untyped-def]
    """The first occupied cell that segment (ax, ay) → (ex, ey), less its last ``skip`` metres,
    meets, as a flat index ``row * n_cols + col`` in image order; -1 when it meets none.
    """
    dx = ex - ax
    dy = ey - ay
    length = math.sqrt(dx * dx + dy * dy)
    stop = length - skip
    if stop <= 0.0:
        return -1
    ux = dx / length
    uy = dy / length
    col = int(math.floor(ax / res))
    k = int(math.floor(ay / res))
    step_c = 1 if ux > 0.0 else -1
    step_k = 1 if uy > 0.0 else -1
    next_c = (col + (1 if ux > 0.0 else 0)) * res
    next_k = (k + (1 if uy > 0.0 else 0)) * res
    t_c = (next_c - ax) / ux if ux != 0.0 else np.inf
    t_k = (next_k - ay) / uy if uy != 0.0 else np.inf
    dt_c = res / abs(ux) if ux != 0.0 else np.inf
    dt_k = res / abs(uy) if uy != 0.0 else np.inf
    t = 0.0
    n_rows, n_cols = cells.shape
    while t < stop:
        if _class_at(cells, col, k) == 1:
            return (n_rows - 1 - k) * n_cols + col
        if t_c < t_k:
            t = t_c
            t_c += dt_c
            col += step_c
        else:
            t = t_k
            t_k += dt_k
            k += step_k
    return -1


@njit(cache=True, inline="always")
def _crosses_wall(cells, res, ax, ay, ex, ey, skip):  # type: ignore[no-untyped-def]
    """Whether segment (ax, ay) → (ex, ey), less its last ``skip`` metres, meets an occupied cell."""
    return _first_wall(cells, res, ax, ay, ex, ey, skip) >= 0


@njit(cache=True, inline="always")
def _beam_class(field, cells, ax, ay, ex, ey, far2, skip):  # type: ignore[no-untyped-def]
    """Class of one beam from grid-frame lidar origin (ax, ay) to endpoint (ex, ey)."""
    res = field.res
    if _crosses_wall(cells, res, ax, ay, ex, ey, skip):
        return BEAM_THROUGH
    d = _sample(field, ex, ey)
    if d * d <= far2:
        return BEAM_INLIER
    if _class_at(cells, int(math.floor(ex / res)), int(math.floor(ey / res))) == 0:
        return BEAM_FREE
    return BEAM_UNKNOWN


@njit(cache=True, inline="always")
def _beam_ends(x, y, c, s, ox, oy, px, py):  # type: ignore[no-untyped-def]
    """A base-frame beam (origin (ox, oy), endpoint (px, py)) at grid-frame pose (x, y) with
    cos/sin of its heading (c, s): its origin and endpoint in the grid frame.
    """
    return x + c * ox - s * oy, y + s * ox + c * oy, x + c * px - s * py, y + s * px + c * py


@njit(cache=True)
def _pose_beams(field, cells, x, y, th, ox, oy, px, py, far2, skip, out, row):  # type: ignore[no-untyped-def]
    """Classify every beam at grid-frame pose (x, y, th); count into ``out[row]``."""
    c = math.cos(th)
    s = math.sin(th)
    for i in range(px.shape[0]):
        ax, ay, ex, ey = _beam_ends(x, y, c, s, ox[i], oy[i], px[i], py[i])
        out[row, _beam_class(field, cells, ax, ay, ex, ey, far2[i], skip)] += 1


def _ray_counts(field: FieldView, cells: np.ndarray, poses: np.ndarray, ox: np.ndarray, oy: np.ndarray, px: np.ndarray,
                py: np.ndarray, far2: np.ndarray, skip: float) -> np.ndarray:
    """Beams per class (inlier, through, free, unknown) at each grid-frame pose; (P, 4).

    Base-frame beams: lidar origins (ox, oy), endpoints (px, py). Shared over poses
    between threads.
    """
    out = np.zeros((poses.shape[0], 4), np.int64)
    split(_ray_poses, poses.shape[0], field, cells, poses, ox, oy, px, py, far2, float(skip), out, min_share=4)
    return out


@share
def _ray_poses(start, stride, field, cells, poses, ox, oy, px, py, far2, skip, out):  # type: ignore[no-untyped-def]
    """The poses ``start, start + stride, ...`` of `_ray_counts`."""
    for k in range(start, poses.shape[0], stride):
        _pose_beams(field, cells, poses[k, 0], poses[k, 1], poses[k, 2], ox, oy, px, py, far2, skip, out, k)


@njit(cache=True)
def _beam_classes(field, cells, x, y, th, ox, oy, px, py, far2, skip):  # type: ignore[no-untyped-def]
    """The class of every beam at one grid-frame pose; (N,) int64."""
    c = math.cos(th)
    s = math.sin(th)
    out = np.empty(px.shape[0], np.int64)
    for i in range(px.shape[0]):
        ax, ay, ex, ey = _beam_ends(x, y, c, s, ox[i], oy[i], px[i], py[i])
        out[i] = _beam_class(field, cells, ax, ay, ex, ey, far2[i], skip)
    return out


@njit(cache=True)
def _through_cells(cells, res, x, y, th, ox, oy, px, py, skip):  # type: ignore[no-untyped-def]
    """For every beam at one grid-frame pose, the first wall it sees through (`_first_wall`); (N,) int64.

    -1 for a beam that sees through none: exactly the beams `_beam_class` calls BEAM_THROUGH
    have an index here. A map's calibration learns which walls its own scans see through
    (glass, doors open while it was mapped), and the verdicts then do not count them.
    """
    c = math.cos(th)
    s = math.sin(th)
    out = np.empty(px.shape[0], np.int64)
    for i in range(px.shape[0]):
        ax, ay, ex, ey = _beam_ends(x, y, c, s, ox[i], oy[i], px[i], py[i])
        out[i] = _first_wall(cells, res, ax, ay, ex, ey, skip)
    return out
