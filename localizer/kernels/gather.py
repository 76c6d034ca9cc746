"""A plain gather: the memory-bound floor the branch and bound's bounds are measured against.

`localizer.bench.throughput` reads the same pooled level and heading-table rows as
`bnb._joint_bound`, at random node origins, with the same loss, but none of the tree's
logic (no footprint levels, no partial-sum stop, no children, no stack): lookups per
second of this loop are what the machine gives for these reads.
"""

from __future__ import annotations

import numpy as np

from .common import _rho
from .threads import share, split


def _plain_gather(levels: np.ndarray, lvl: int, quantum: float, lo_r: np.ndarray, lo_c: np.ndarray, w2: np.ndarray,
                  origins_r: np.ndarray, origins_c: np.ndarray, loss_id: int, param: float) -> np.ndarray:
    """Sum of ρ over the points at each origin, from pooled level ``lvl``; one read per point."""
    out = np.empty(origins_r.shape[0])
    split(_gather_share, origins_r.shape[0], levels, int(lvl), float(quantum), lo_r, lo_c, w2, origins_r, origins_c,
          int(loss_id), float(param), out)
    return out


@share
def _gather_share(start, stride, levels, lvl, quantum, lo_r, lo_c, w2, origins_r, origins_c, loss_id, param,
                  out):  # type: ignore[no-untyped-def]
    """The origins ``start, start + stride, ...`` of `_plain_gather`."""
    n_o = origins_r.shape[0]
    n = w2.shape[0]
    h = levels.shape[1]
    w = levels.shape[2]
    for q in range(start, n_o, stride):
        row = q % lo_r.shape[0]
        total = 0.0
        for i in range(n):
            a = min(max(origins_r[q] + lo_r[row, i], 0), h - 1)
            b = min(max(origins_c[q] + lo_c[row, i], 0), w - 1)
            d = np.float64(levels[lvl - 1, a, b]) * quantum
            total += _rho(d * d * w2[i], loss_id, param)
        out[q] = total
