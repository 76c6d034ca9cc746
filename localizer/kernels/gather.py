"""A plain gather: the memory-bound floor the branch and bound's bounds are measured against.

`localizer.bench.throughput` reads the same pooled level and heading-table rows as
`bnb._joint_bound`, at random node origins, with the same loss, but none of the tree's
logic (no footprint levels, no partial-sum stop, no children, no stack): lookups per
second of this loop are what the machine gives for these reads.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from .common import _rho


@njit(cache=True, parallel=True)
def _plain_gather(levels, lvl, quantum, lo_r, lo_c, w2, origins_r, origins_c, loss_id, param):  # type: ignore[no-untyped-def]
    """Sum of ρ over the points at each origin, from pooled level ``lvl``; one read per point."""
    n_o = origins_r.shape[0]
    n = w2.shape[0]
    h = levels.shape[1]
    w = levels.shape[2]
    out = np.empty(n_o)
    for q in prange(n_o):
        row = q % lo_r.shape[0]
        total = 0.0
        for i in range(n):
            a = min(max(origins_r[q] + lo_r[row, i], 0), h - 1)
            b = min(max(origins_c[q] + lo_c[row, i], 0), w - 1)
            d = np.float64(levels[lvl - 1, a, b]) * quantum
            total += _rho(d * d * w2[i], loss_id, param)
        out[q] = total
    return out
