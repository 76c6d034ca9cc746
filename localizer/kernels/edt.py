"""The exact Euclidean distance transform of a binary grid (Felzenszwalb and Huttenlocher 2012).

OpenCV's ``DIST_MASK_PRECISE`` gives float32 values that differ in the last bit from call
to call on the same image, so two runs on one map could rank poses differently. This one
works on exact integer squared distances in float64 and is the same on every call; like
OpenCV's it is linear in the number of cells, one row or column per thread.
"""

from __future__ import annotations

import numpy as np

from .threads import share, split


def _column_pass(obstacle: np.ndarray, out: np.ndarray) -> None:
    """``out[r, c]``: squared distance in cells to the nearest obstacle in column c, or a
    value larger than any squared distance in the grid when the column has none. Columns go
    in blocks of 64, swept row by row, so that memory is read in order; a block per share.
    """
    split(_column_blocks, (obstacle.shape[1] + 63) // 64, obstacle, out)


@share
def _column_blocks(start, stride, obstacle, out):  # type: ignore[no-untyped-def]
    """The column blocks ``start, start + stride, ...`` of `_column_pass`."""
    rows, cols = obstacle.shape
    far = float(rows + cols)
    for b in range(start, (cols + 63) // 64, stride):
        c0, c1 = b * 64, min(cols, b * 64 + 64)
        d = np.full(c1 - c0, far)
        for r in range(rows):
            for c in range(c0, c1):
                d[c - c0] = 0.0 if obstacle[r, c] else min(d[c - c0] + 1.0, far)
                out[r, c] = d[c - c0]
        d[:] = far
        for r in range(rows - 1, -1, -1):
            for c in range(c0, c1):
                d[c - c0] = 0.0 if obstacle[r, c] else min(d[c - c0] + 1.0, far)
                out[r, c] = min(out[r, c], d[c - c0]) ** 2


def _row_pass(f2: np.ndarray, out: np.ndarray) -> None:
    """The lower envelope of the parabolas ``(q - p)² + f2[r, p]`` along each row."""
    split(_row_envelopes, f2.shape[0], f2, out)


@share
def _row_envelopes(start, stride, f2, out):  # type: ignore[no-untyped-def]
    """The rows ``start, start + stride, ...`` of `_row_pass`."""
    rows, cols = f2.shape
    for r in range(start, rows, stride):
        f = f2[r]
        v = np.empty(cols, np.int64)
        z = np.empty(cols + 1)
        k = 0
        v[0] = 0
        z[0] = -np.inf
        z[1] = np.inf
        for q in range(1, cols):
            while True:
                p = v[k]
                s = ((f[q] + q * q) - (f[p] + p * p)) / (2.0 * (q - p))
                if s > z[k] or k == 0:
                    break
                k -= 1
            if s <= z[k]:  # k == 0 and the new parabola hides the first one everywhere
                v[0] = q
                z[1] = np.inf
                continue
            k += 1
            v[k] = q
            z[k] = s
            z[k + 1] = np.inf
        k = 0
        for q in range(cols):
            while z[k + 1] < q:
                k += 1
            p = v[k]
            out[r, q] = (q - p) * (q - p) + f[p]


def squared_distances(obstacle: np.ndarray) -> np.ndarray:
    """Exact squared distances [cells²] from every cell to the nearest True cell of ``obstacle``."""
    obstacle = np.ascontiguousarray(obstacle, dtype=np.bool_)
    columns = np.empty(obstacle.shape, np.float64)
    _column_pass(obstacle, columns)
    out = np.empty(obstacle.shape, np.float64)
    _row_pass(columns, out)
    return out
