"""The local grid descent of `localizer.search.common.refine_grid`, one seed per item; JIT-compiled.

Each seed moves to the best of its 3×3×3 neighbourhood, level by level, until it stays
put, exactly as the NumPy loop it replaces did (the same J, `cost._pose_cost`, the same
neighbour order and first-minimum tie-break, the same rule for allowed cells). One call
runs the whole descent: the loop in NumPy paid about 20 array calls per move, several
milliseconds per query. Seeds are independent, so the result does not depend on the
thread count.
"""

from __future__ import annotations

import math

import numpy as np

from .common import FieldView, LossView, PointsView, _cell_containing
from .cost import _pose_cost
from .threads import share, split


def _descend(field: FieldView, px: np.ndarray, py: np.ndarray, sig2: np.ndarray, loss: LossView, steps: np.ndarray,
             allowed: np.ndarray, res: float, max_moves: int, poses: np.ndarray, evals: np.ndarray) -> None:
    """Descend every row of ``poses`` (N, 3; grid frame) in place.

    ``steps`` (L, 2) holds each level's (xy, yaw) step and ``sig2`` (L, P) its σ²;
    ``allowed`` (rows, cols) bool is where a pose may stand (the cell that contains it).
    ``evals[n]`` counts the J evaluations of seed n (27 per move tried).
    """
    split(_descend_share, poses.shape[0], field, px, py, sig2, loss, steps, allowed, float(res), int(max_moves),
          poses, evals)


@share
def _descend_share(start, stride, field, px, py, sig2, loss, steps, allowed, res, max_moves, poses,
                   evals):  # type: ignore[no-untyped-def]
    """The seeds ``start, start + stride, ...`` of `_descend`."""
    n_rows = allowed.shape[0]
    n_cols = allowed.shape[1]
    for n in range(start, poses.shape[0], stride):
        x = poses[n, 0]
        y = poses[n, 1]
        th = poses[n, 2]
        count = 0
        for lvl in range(steps.shape[0]):
            pts = PointsView(px, py, sig2[lvl])
            for _ in range(max_moves):
                best = np.inf
                best_q = 0
                bx = x
                by = y
                bt = th
                q = 0
                for di in (-1.0, 0.0, 1.0):
                    for dj in (-1.0, 0.0, 1.0):
                        for dk in (-1.0, 0.0, 1.0):
                            tx = x + di * steps[lvl, 0]
                            ty = y + dj * steps[lvl, 0]
                            tt = th + dk * steps[lvl, 1]
                            row, col = _cell_containing(tx, ty, res, n_rows)
                            if 0 <= row < n_rows and 0 <= col < n_cols and allowed[row, col]:
                                j = _pose_cost(field, pts, loss, tx, ty, tt)
                                if j < best:
                                    best = j
                                    best_q = q
                                    bx = tx
                                    by = ty
                                    bt = tt
                            q += 1
                count += 27
                if best_q == 13 or not math.isfinite(best):
                    break
                x = bx
                y = by
                th = bt
        poses[n, 0] = x
        poses[n, 1] = y
        poses[n, 2] = th
        evals[n] = count
