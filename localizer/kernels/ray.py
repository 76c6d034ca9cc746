"""Ray casting through an occupancy grid; JIT-compiled."""

from __future__ import annotations

import math

from numba import njit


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
            c = int(math.floor((ox[k] + t * dx) / res))
            r = n_rows - 1 - int(math.floor((oy[k] + t * dy) / res))
            if r == last_r and c == last_c:
                continue
            last_r = r
            last_c = c
            if 0 <= r < h and 0 <= c < w:
                passes[r, c] += 1
        c = int(math.floor(ex[k] / res))
        r = n_rows - 1 - int(math.floor(ey[k] / res))
        if 0 <= r < h and 0 <= c < w:
            hits[r, c] += 1
