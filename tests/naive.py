"""Plain NumPy references for the kernels (slow, written for clarity).

Each function restates a definition from `localizer.kernels`, `localizer.pyramid` or
`localizer.search.bnb` without the tricks the kernels use (van Herk blocks, heading
tables, early exits, in-place compaction): the tests compare the kernels against these
on seeded random inputs.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.ndimage import map_coordinates


def windowed_min(a: np.ndarray, window: int) -> np.ndarray:
    """``out[r, c] = min(a[r:r+window, c:c+window])``, windows cut at the far edges."""
    out = np.empty_like(a)
    h, w = a.shape
    for r in range(h):
        for c in range(w):
            out[r, c] = a[r : r + window, c : c + window].min()
    return out


def quantize_down(d: np.ndarray, quantum: float, cap: int = 255) -> np.ndarray:
    """``floor(d / quantum)``, one less while that times ``quantum`` is above d, as uint8.

    ``cap`` from ``cap * quantum`` up (+inf included); NaN and d <= 0 give 0. Where
    ``d / quantum`` rounds to just below an integer k with ``k * quantum == d`` this is
    k - 1, not the largest q: still a lower bound, as the kernel's.
    """
    d = np.where(np.isnan(d), 0.0, d)
    q = np.floor(np.minimum(d, cap * quantum) / quantum)
    q = np.where(q * quantum > d, q - 1, q)
    q = np.where(d >= cap * quantum, cap, q)
    return np.clip(q, 0, cap).astype(np.uint8)


def pyramid_levels(distance: np.ndarray, quantum: float, depth: int) -> np.ndarray:
    """Level p = 1..depth: minimum over windows of 2^p + 1 cells of the quantized field."""
    base = quantize_down(distance, quantum)
    return np.stack([windowed_min(base, (1 << p) + 1) for p in range(1, depth + 1)])


def rotated_cells(px: np.ndarray, py: np.ndarray, res: float, theta: float) -> tuple[np.ndarray, np.ndarray]:
    """Cell offsets (rows down, columns right) of the points rotated by ``theta``."""
    c, s = math.cos(theta), math.sin(theta)
    return -(s * px + c * py) / res, (c * px - s * py) / res


def node_bound(
    levels: np.ndarray,
    quantum: float,
    outside_q: int,
    pad: int,
    px: np.ndarray,
    py: np.ndarray,
    w2: np.ndarray,
    loss: str,
    param: float,
    res: float,
    n_headings: int,
    k: int,
    j: int,
    r0: int,
    c0: int,
    u: int,
) -> float:
    """The lower bound of J over node (k, j, r0, c0, u), from its definition.

    Point i's footprint over the node (its 2^k cells plus its movement over the node's
    headings, plus the bilinear cell) is covered by one pooled window of the node's level
    when it fits, else by 2 x 2 windows of the level below the one that would fit; the
    point adds the loss of the least pooled value (0 when no level is high enough).
    """
    step = 2 * math.pi / n_headings
    width = 1 << j
    mid = (u * width + 0.5 * (width - 1)) * step
    alpha = 0.5 * (width - 1) * step
    gr, gc = rotated_cells(px, py, res, mid)
    m = np.hypot(px, py) * alpha / res * (1 + 1e-9) + 1e-9 if j > 0 else np.zeros(len(px))
    lo_r, lo_c = np.floor(gr - m), np.floor(gc - m)
    span = np.maximum(np.floor(gr + m) - lo_r, np.floor(gc + m) - lo_c)
    foot = (1 << k) + span  # the footprint spans foot + 1 cells in each direction
    base = max(k, 1)
    n_lvl, h, w = levels.shape

    def pooled(lvl: int, a: int, b: int) -> int:
        size = 1 << lvl
        if a >= h or b >= w or a < -size or b < -size:
            return outside_q
        return int(levels[lvl - 1, max(a, 0), max(b, 0)])

    total = 0.0
    for i in range(len(px)):
        a = int(r0 + pad + lo_r[i])
        b = int(c0 + pad + lo_c[i])
        f = int(foot[i])
        if f <= 1 << base:  # one window of the base level covers it
            q = pooled(base, a, b)
        else:  # the smallest level p with 2^p >= f, then two windows per direction of level p - 1
            lvl = base
            while (1 << lvl) < f:
                lvl += 1
            lvl -= 1
            if lvl > n_lvl:
                continue
            shift = f - (1 << lvl)
            q = min(pooled(lvl, a + da, b + db) for da in (0, shift) for db in (0, shift))
        total += point_loss(float(q) * quantum, w2[i], loss, param)
    return total


def point_loss(d: float | np.ndarray, w2: float | np.ndarray, loss: str, param: float) -> np.ndarray:
    """ρ(d² w2) for the named loss (`model.ModelConfig.loss`)."""
    z = np.asarray(d, dtype=np.float64) ** 2 * w2
    if loss == "gaussian":
        return z
    if loss == "truncated":
        return np.minimum(z, 0.5 * param**2)
    return -np.log((1 - param) * np.exp(-z) + param)


def pose_costs(distance: np.ndarray, pad: int, n_rows: int, res: float, outside: float,
               px: np.ndarray, py: np.ndarray, sigma2: np.ndarray, loss: str, param: float,
               poses_grid: np.ndarray) -> np.ndarray:
    """J at grid-frame poses: rotate, translate, bilinear sample (scipy), sum the losses."""
    out = []
    h, w = distance.shape
    for x, y, th in poses_grid:
        c, s = math.cos(th), math.sin(th)
        u = x + c * px - s * py
        v = y + s * px + c * py
        col = u / res - 0.5 + pad
        row = n_rows - 0.5 - v / res + pad
        inside = (col >= 0) & (row >= 0) & (col <= w - 1) & (row <= h - 1)
        d = np.full(len(u), outside)
        d[inside] = map_coordinates(distance, [row[inside], col[inside]], order=1)
        out.append(point_loss(d, 0.5 / sigma2, loss, param).sum())
    return np.array(out)


def cell_poses(n_rows: int, res: float, rows: np.ndarray, cols: np.ndarray, thetas: np.ndarray) -> np.ndarray:
    """Grid-frame poses at the centres of cells (rows, cols) for every heading in ``thetas``."""
    u = (np.asarray(cols) + 0.5) * res
    v = (n_rows - np.asarray(rows) - 0.5) * res
    uu, tt = np.meshgrid(np.arange(len(u)), thetas, indexing="ij")
    return np.column_stack([u[uu.ravel()], v[uu.ravel()], tt.ravel()])


def same_leaf(a: tuple[int, int, int], b: tuple[int, int, int], rad2: float, yaw_steps: float, n_t: int) -> bool:
    """Whether leaves ``(row, col, heading)`` are one hypothesis (`HypothesisConfig.distinct`).

    Closer than ``sqrt(rad2)`` cells *and* than ``yaw_steps`` headings, the headings
    counted the short way round the circle of ``n_t``.
    """
    d2 = (a[0] - b[0]) ** 2 + (a[1] - b[1]) ** 2
    dt = min((a[2] - b[2]) % n_t, (b[2] - a[2]) % n_t)
    return d2 < rad2 and dt < yaw_steps


def topk_insert(kept: list[tuple[float, int, int, int]], leaf: tuple[float, int, int, int], k_max: int,
                rad2: float, yaw_steps: float, n_t: int) -> list[tuple[float, int, int, int]]:
    """The list of mutually distinct leaves ``(cost, row, col, heading)`` after offering ``leaf``.

    - a kept leaf that is the same hypothesis and no worse drops the new one;
    - otherwise every kept leaf that is the same hypothesis goes, the others keep their
      order, and the new leaf goes at the end if there is room;
    - on a full list it replaces the worst kept leaf (the first of equal worst ones) if
      it is better, else it is dropped.
    """
    cost, *where = leaf
    cell = (where[0], where[1], where[2])
    if any(same_leaf((r, c, t), cell, rad2, yaw_steps, n_t) and kc <= cost for kc, r, c, t in kept):
        return list(kept)
    out = [k for k in kept if not same_leaf((k[1], k[2], k[3]), cell, rad2, yaw_steps, n_t)]
    if len(out) < k_max:
        return [*out, leaf]
    costs = [k[0] for k in out]
    worst = costs.index(max(costs))
    if cost < out[worst][0]:
        out[worst] = leaf
    return out


def raycast_counts(shape: tuple[int, int], res: float, ox: np.ndarray, oy: np.ndarray, ex: np.ndarray,
                   ey: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Hit and pass counts of rays (ox, oy) -> (ex, ey) in the grid frame (`mapping.build_map`).

    Each valid ray samples its segment every half cell from its start, up to (not
    including) one cell short of its end; each cell it samples (counted once per run of
    samples in it) is passed, the cell of its end is hit. A point belongs to the cell that
    contains it (`frames.cell_containing`); cells off the grid count nowhere.
    """
    n_rows, n_cols = shape
    hits = np.zeros(shape, np.int64)
    passes = np.zeros(shape, np.int64)

    def cell(u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return n_rows - 1 - np.floor(v / res).astype(np.int64), np.floor(u / res).astype(np.int64)

    def count(into: np.ndarray, r: np.ndarray, c: np.ndarray) -> None:
        on = (r >= 0) & (r < n_rows) & (c >= 0) & (c < n_cols)
        np.add.at(into, (r[on], c[on]), 1)

    for k in np.flatnonzero(valid):
        dx, dy = ex[k] - ox[k], ey[k] - oy[k]
        length = math.sqrt(dx * dx + dy * dy)
        n = int((length - res) / (0.5 * res))
        if n > 0:
            t = (np.arange(n) * 0.5 * res) / length
            r, c = cell(ox[k] + t * dx, oy[k] + t * dy)
            new = np.ones(n, bool)
            new[1:] = (r[1:] != r[:-1]) | (c[1:] != c[:-1])
            count(passes, r[new], c[new])
        r, c = cell(np.array([ex[k]]), np.array([ey[k]]))
        count(hits, r, c)
    return hits, passes


def segment_meets_square(ax: float, ay: float, bx: float, by: float, x0: float, y0: float, size: float) -> bool:
    """Whether segment (a, b) meets the closed square [x0, x0+size] x [y0, y0+size] (slabs)."""
    t0, t1 = 0.0, 1.0
    for a, d, lo in ((ax, bx - ax, x0), (ay, by - ay, y0)):
        if d == 0.0:
            if not lo <= a <= lo + size:
                return False
            continue
        ta, tb = (lo - a) / d, (lo + size - a) / d
        t0, t1 = max(t0, min(ta, tb)), min(t1, max(ta, tb))
        if t0 > t1:
            return False
    return True


def beam_classes(cells: np.ndarray, distance: np.ndarray, pad: int, res: float, outside: float,
                 pose: tuple[float, float, float], origins: np.ndarray, points: np.ndarray,
                 far2: np.ndarray, skip: float) -> np.ndarray:
    """The ray model's class of every beam (`kernels.ray`), by brute force.

    0 inlier, 1 through (the segment from the lidar, short of its last ``skip`` metres,
    meets an occupied cell's square: tested against every occupied cell), 2 unexplained in
    a free cell, 3 unexplained in unknown space or off the map.
    """
    n_rows, n_cols = cells.shape
    x, y, th = pose
    c, s = math.cos(th), math.sin(th)
    occ_r, occ_c = np.nonzero(cells == 1)
    out = np.empty(len(points), np.int64)
    for i, ((ox, oy), (px, py)) in enumerate(zip(origins, points, strict=True)):
        ax, ay = x + c * ox - s * oy, y + s * ox + c * oy
        ex, ey = x + c * px - s * py, y + s * px + c * py
        length = math.hypot(ex - ax, ey - ay)
        through = False
        if length > skip:
            f = (length - skip) / length
            bx, by = ax + f * (ex - ax), ay + f * (ey - ay)
            through = any(
                segment_meets_square(ax, ay, bx, by, cc * res, (n_rows - 1 - rr) * res, res)
                for rr, cc in zip(occ_r, occ_c, strict=True)
            )
        if through:
            out[i] = 1
            continue
        d = pose_costs_distance(distance, pad, n_rows, res, outside, ex, ey)
        if d * d <= far2[i]:
            out[i] = 0
            continue
        col, row = math.floor(ex / res), n_rows - 1 - math.floor(ey / res)
        on_map = 0 <= row < n_rows and 0 <= col < n_cols
        out[i] = 2 if on_map and cells[row, col] == 0 else 3
    return out


def pose_costs_distance(distance: np.ndarray, pad: int, n_rows: int, res: float, outside: float,
                        u: float, v: float) -> float:
    """The distance field at one grid-frame point, bilinear (scipy), ``outside`` off the padded grid."""
    h, w = distance.shape
    col = u / res - 0.5 + pad
    row = n_rows - 0.5 - v / res + pad
    if not (0 <= col <= w - 1 and 0 <= row <= h - 1):
        return outside
    return float(map_coordinates(distance, [[row], [col]], order=1)[0])
