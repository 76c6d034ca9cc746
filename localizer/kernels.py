"""The hot loops, JIT-compiled with Numba; the only place where they live.

Every function here is private, takes only contiguous float64/int64 arrays and scalars,
and raises nothing: `model` and `search` validate, convert and assemble around them.

Conventions shared by all kernels
---------------------------------
``dist`` is the padded distance field in image order (`field.DistanceField`). A point
``(u, v)`` in the grid frame G (metres, origin at the map's lower-left corner, axes along
the image) has fractional padded indices ``col = u/res - 0.5 + pad`` and
``row = n_rows - 0.5 - v/res + pad``; cell centres are integers. Poses given to the
kernels are poses of the robot base in G.

Loss ids: 0 Gaussian ``d²/2σ²`` (eq 10); 1 truncated ``min(d², c²σ²)/2σ²``;
2 hit/random mixture ``-log((1-w) exp(-d²/2σ²) + w) + log(1)``. All are monotone in d.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

GAUSSIAN, TRUNCATED, MIXTURE = 0, 1, 2


@njit(cache=True, inline="always")
def _sample(dist, res, pad, n_rows, outside, u, v):  # type: ignore[no-untyped-def]
    """Bilinear sample of the padded field at grid-frame point (u, v); JIT-compiled."""
    col = u / res - 0.5 + pad
    row = n_rows - 0.5 - v / res + pad
    h, w = dist.shape
    if not (col >= 0.0 and row >= 0.0 and col <= w - 1.0 and row <= h - 1.0):
        return outside
    c0 = min(int(col), w - 2)
    r0 = min(int(row), h - 2)
    fc = col - c0
    fr = row - r0
    top = dist[r0, c0] * (1.0 - fc) + dist[r0, c0 + 1] * fc
    bottom = dist[r0 + 1, c0] * (1.0 - fc) + dist[r0 + 1, c0 + 1] * fc
    return top * (1.0 - fr) + bottom * fr


@njit(cache=True, inline="always")
def _loss(d, sig2, loss_id, param):  # type: ignore[no-untyped-def]
    """Per-point cost of distance d with variance sig2; JIT-compiled."""
    z = d * d / (2.0 * sig2)
    if loss_id == GAUSSIAN:
        return z
    if loss_id == TRUNCATED:
        return min(z, 0.5 * param * param)
    # mixture: param is the random-return weight w in (0, 1)
    return -math.log((1.0 - param) * math.exp(-z) + param)


@njit(cache=True)
def _pose_cost(dist, res, pad, n_rows, outside, px, py, sig2, loss_id, param, x, y, th):  # type: ignore[no-untyped-def]
    """J(q) at one grid-frame pose (x, y, th) for base-frame points (px, py); JIT-compiled."""
    c = math.cos(th)
    s = math.sin(th)
    total = 0.0
    for i in range(px.shape[0]):
        u = x + c * px[i] - s * py[i]
        v = y + s * px[i] + c * py[i]
        d = _sample(dist, res, pad, n_rows, outside, u, v)
        total += _loss(d, sig2[i], loss_id, param)
    return total


@njit(cache=True, parallel=True)
def _batch_costs(dist, res, pad, n_rows, outside, px, py, sig2, loss_id, param, poses):  # type: ignore[no-untyped-def]
    """J(q) for each row ``(x, y, th)`` of ``poses`` (N, 3); JIT-compiled, parallel."""
    n = poses.shape[0]
    out = np.empty(n)
    for k in prange(n):
        out[k] = _pose_cost(
            dist, res, pad, n_rows, outside, px, py, sig2, loss_id, param,
            poses[k, 0], poses[k, 1], poses[k, 2],
        )
    return out


@njit(cache=True, parallel=True)
def _grid_costs(dist, res, pad, n_rows, outside, px, py, sig2, loss_id, param, positions, thetas):  # type: ignore[no-untyped-def]
    """J over the product of ``thetas`` (T,) and ``positions`` (M, 2); returns (T, M).

    The points are rotated once per heading, then translated to every position, which is
    the coarse grid of method.md §6.1. JIT-compiled, parallel over headings; each thread
    writes its own rows, so the result is deterministic.
    """
    n_t = thetas.shape[0]
    n_m = positions.shape[0]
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
                d = _sample(dist, res, pad, n_rows, outside, x + rx[i], y + ry[i])
                total += _loss(d, sig2[i], loss_id, param)
            out[t, m] = total
    return out


@njit(cache=True)
def _point_distances(dist, res, pad, n_rows, outside, px, py, x, y, th):  # type: ignore[no-untyped-def]
    """D_m(r_i(q)) for every point at one pose; JIT-compiled."""
    c = math.cos(th)
    s = math.sin(th)
    out = np.empty(px.shape[0])
    for i in range(px.shape[0]):
        out[i] = _sample(dist, res, pad, n_rows, outside, x + c * px[i] - s * py[i], y + s * px[i] + c * py[i])
    return out


@njit(cache=True)
def _raycast_counts(hits, passes, res, n_rows, ox, oy, ex, ey, valid):  # type: ignore[no-untyped-def]
    """Accumulate endpoint hits and pass-throughs of rays (ox, oy) → (ex, ey); JIT-compiled.

    ``hits`` and ``passes`` are (rows, cols) int64 counters in image order over a grid
    whose lower-left corner is the grid-frame origin. Rays with ``valid`` False (no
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
            c = int((ox[k] + t * dx) / res)
            r = n_rows - 1 - int((oy[k] + t * dy) / res)
            if r == last_r and c == last_c:
                continue
            last_r = r
            last_c = c
            if 0 <= r < h and 0 <= c < w:
                passes[r, c] += 1
        c = int(ex[k] / res)
        r = n_rows - 1 - int(ey[k] / res)
        if 0 <= r < h and 0 <= c < w:
            hits[r, c] += 1


# ---------------------------------------------------------------------------------------
# Branch-and-bound over translation (`bnb`), after Hess et al. 2016, "Real-time loop
# closure in 2D LIDAR SLAM", ICRA, doi:10.1109/ICRA.2016.7487258, §V-C (their
# FastCorrelativeScanMatcher2D maximises a score with max-pooled grids; J is minimised
# here, so the grids are min-pooled and the bounds are lower bounds).
#
# Conventions of this block
# -------------------------
# ``pyr`` (L, H, W) float32 holds the min-pooled levels k = 1..L of the padded field
# (``pyr[k - 1]``), each value rounded *down*: ``pyr[k-1, a, b] = min dist[a:a+2^k+1,
# b:b+2^k+1]`` (the window is truncated at the bottom/right edge). The extra row and
# column cover the bilinear footprint, so for every map cell (r, c) of the node whose
# top-left cell is (r0, c0) and every point i, the bilinear sample at that leaf is
# >= ``pyr[k-1, r0 + pad + dr_i, c0 + pad + dc_i]``.
#
# A translation node is (k, r0, c0): the 2^k x 2^k map cells from (r0, c0), with r0 and
# c0 multiples of 2^k. Leaves (k = 0) are single cells; the robot stands at the cell
# centre. For a heading θ the rotated point i lands at padded index
# ``(r + pad + gr_i, c + pad + gc_i)`` with ``gr_i = -ry_i/res`` and ``gc_i = rx_i/res``,
# split as ``dr_i = floor(gr_i)`` plus fraction ``fr_i`` (same for columns).
#
# ``freep`` (flat uint8) is the "any allowed cell in block" pyramid of the unpadded map:
# level k starts at ``foff[k]``, is ``fw[k]`` blocks wide and ``fh[k]`` high; level 0 is
# the allowed mask itself (free, and inside the search region).
#
# ``w2`` holds 1/(2σᵢ²) per point, so a point at distance d costs ``ρ(d² w2_i)``.
# Every loss is >= 0 and non-decreasing in d, which makes both the min-pooled bound and
# any partial sum over the points lower bounds of J: a sum stops as soon as it reaches
# the pruning threshold ``tau`` (it is then reported as is, >= tau).


@njit(cache=True, inline="always")
def _loss_z(z, loss_id, param):  # type: ignore[no-untyped-def]
    """ρ of ``z = d²/(2σ²)`` for loss ``loss_id``; JIT-compiled (same losses as `_loss`)."""
    if loss_id == GAUSSIAN:
        return z
    if loss_id == TRUNCATED:
        return min(z, 0.5 * param * param)
    return -math.log((1.0 - param) * math.exp(-z) + param)


@njit(cache=True, parallel=True)
def _round_down_f32(src, out):  # type: ignore[no-untyped-def]
    """``out`` (float32) <= ``src`` (float64) element-wise; NaN becomes 0; JIT-compiled.

    Scaling by 1 - 1e-6 before the cast absorbs float32 rounding (2^-24 relative), so
    a pooled value is never above the float64 distance it bounds.
    """
    h, w = src.shape
    for r in prange(h):
        for c in range(w):
            v = src[r, c]
            if v != v or v <= 0.0:
                out[r, c] = 0.0
            else:
                out[r, c] = np.float32(v * (1.0 - 1e-6))


@njit(cache=True, parallel=True)
def _sliding_min_cols(src, out, window):  # type: ignore[no-untyped-def]
    """``out[r, c] = min(src[r, c:c+window])``, truncated at the right edge; JIT-compiled.

    van Herk / Gil-Werman: the row is cut into blocks of ``window``; a prefix minimum
    ``g`` and a suffix minimum ``h`` per block give every window as ``min(h[c],
    g[c+window-1])`` in three comparisons per cell, whatever the window. Parallel over
    rows, each row written by one thread.
    """
    n_r, n_c = src.shape
    for r in prange(n_r):
        g = np.empty(n_c, src.dtype)
        h = np.empty(n_c, src.dtype)
        for start in range(0, n_c, window):
            end = min(start + window, n_c)
            m = src[r, start]
            g[start] = m
            for j in range(start + 1, end):
                v = src[r, j]
                if v < m:
                    m = v
                g[j] = m
            m = src[r, end - 1]
            h[end - 1] = m
            for j in range(end - 2, start - 1, -1):
                v = src[r, j]
                if v < m:
                    m = v
                h[j] = m
        for j in range(n_c):
            last = min(j + window - 1, n_c - 1)
            v = h[j]
            if last // window != j // window and g[last] < v:
                v = g[last]
            out[r, j] = v


@njit(cache=True, parallel=True)
def _sliding_min_rows(src, out, window):  # type: ignore[no-untyped-def]
    """``out[r, c] = min(src[r:r+window, c])``, truncated at the bottom; JIT-compiled.

    The same van Herk / Gil-Werman scheme as `_sliding_min_cols` down the columns, run
    on strips of 64 columns so that the inner loop stays contiguous. Parallel over
    strips; each strip is written by one thread.
    """
    n_r, n_c = src.shape
    n_strips = (n_c + 63) // 64
    for s in prange(n_strips):
        c0 = s * 64
        c1 = min(c0 + 64, n_c)
        g = np.empty((n_r, c1 - c0), src.dtype)
        h = np.empty((n_r, c1 - c0), src.dtype)
        for start in range(0, n_r, window):
            end = min(start + window, n_r)
            for c in range(c0, c1):
                g[start, c - c0] = src[start, c]
                h[end - 1, c - c0] = src[end - 1, c]
            for j in range(start + 1, end):
                for c in range(c0, c1):
                    v = src[j, c]
                    m = g[j - 1, c - c0]
                    g[j, c - c0] = v if v < m else m
            for j in range(end - 2, start - 1, -1):
                for c in range(c0, c1):
                    v = src[j, c]
                    m = h[j + 1, c - c0]
                    h[j, c - c0] = v if v < m else m
        for j in range(n_r):
            last = min(j + window - 1, n_r - 1)
            spans = last // window != j // window
            for c in range(c0, c1):
                v = h[j, c - c0]
                if spans and g[last, c - c0] < v:
                    v = g[last, c - c0]
                out[j, c] = v


@njit(cache=True, inline="always")
def _rotate_offsets(px, py, th, res, dr, dc, fr, fc):  # type: ignore[no-untyped-def]
    """Fill integer offsets and fractions of the points rotated by ``th``; JIT-compiled."""
    c = math.cos(th)
    s = math.sin(th)
    for i in range(px.shape[0]):
        gr = -(s * px[i] + c * py[i]) / res
        gc = (c * px[i] - s * py[i]) / res
        ir = math.floor(gr)
        ic = math.floor(gc)
        dr[i] = int(ir)
        dc[i] = int(ic)
        fr[i] = gr - ir
        fc[i] = gc - ic


@njit(cache=True, inline="always")
def _node_bound(pyr, level, r0, c0, pad, dr, dc, w2, loss_id, param, outside32, tau):  # type: ignore[no-untyped-def]
    """Lower bound of J over node (level, r0, c0), stopping at ``tau``; JIT-compiled.

    Returns ``(bound, lookups)``; a bound >= tau may be a partial sum.
    """
    h = pyr.shape[1]
    w = pyr.shape[2]
    size = 1 << level
    total = 0.0
    n = dr.shape[0]
    for i in range(n):
        a = r0 + pad + dr[i]
        b = c0 + pad + dc[i]
        if a >= h or b >= w or a < -size or b < -size:
            d = np.float64(outside32)
        else:
            d = np.float64(pyr[level - 1, max(a, 0), max(b, 0)])
        total += _loss_z(d * d * w2[i], loss_id, param)
        if total >= tau:
            return total, i + 1
    return total, n


@njit(cache=True, inline="always")
def _leaf_cost(dist, r, c, pad, dr, dc, fr, fc, w2, loss_id, param, outside, tau):  # type: ignore[no-untyped-def]
    """J at the centre of map cell (r, c) by bilinear sampling, stopping at ``tau``.

    The same bilinear interpolation as `_sample`, from precomputed integer offsets and
    fractions. Returns ``(cost, lookups)``; JIT-compiled.
    """
    h, w = dist.shape
    total = 0.0
    n = dr.shape[0]
    for i in range(n):
        a = r + pad + dr[i]
        b = c + pad + dc[i]
        if a < 0 or b < 0 or a > h - 2 or b > w - 2:
            d = outside
        else:
            f = fr[i]
            g = fc[i]
            top = dist[a, b] * (1.0 - g) + dist[a, b + 1] * g
            bottom = dist[a + 1, b] * (1.0 - g) + dist[a + 1, b + 1] * g
            d = top * (1.0 - f) + bottom * f
        total += _loss_z(d * d * w2[i], loss_id, param)
        if total >= tau:
            return total, i + 1
    return total, n


@njit(cache=True, inline="always")
def _has_free(freep, foff, fw, fh, level, r0, c0):  # type: ignore[no-untyped-def]
    """Whether block (level, r0, c0) holds an allowed cell; JIT-compiled."""
    br = r0 >> level
    bc = c0 >> level
    if br >= fh[level] or bc >= fw[level]:
        return False
    return freep[foff[level] + br * fw[level] + bc] != 0


@njit(cache=True)
def _bound_at(pyr, level, r0, c0, pad, px, py, th, res, w2, loss_id, param, outside32):  # type: ignore[no-untyped-def]
    """The full (never stopped) lower bound of one node at heading ``th``; JIT-compiled."""
    n = px.shape[0]
    dr = np.empty(n, np.int64)
    dc = np.empty(n, np.int64)
    fr = np.empty(n)
    fc = np.empty(n)
    _rotate_offsets(px, py, th, res, dr, dc, fr, fc)
    if level == 0:
        return np.inf
    b, _ = _node_bound(pyr, level, r0, c0, pad, dr, dc, w2, loss_id, param, outside32, np.inf)
    return b


@njit(cache=True)
def _leaf_at(dist, r, c, pad, px, py, th, res, w2, loss_id, param, outside):  # type: ignore[no-untyped-def]
    """The exact leaf cost J at the centre of map cell (r, c), heading ``th``; JIT-compiled."""
    n = px.shape[0]
    dr = np.empty(n, np.int64)
    dc = np.empty(n, np.int64)
    fr = np.empty(n)
    fc = np.empty(n)
    _rotate_offsets(px, py, th, res, dr, dc, fr, fc)
    cost, _ = _leaf_cost(dist, r, c, pad, dr, dc, fr, fc, w2, loss_id, param, outside, np.inf)
    return cost


@njit(cache=True, parallel=True)
def _bnb_roots(pyr, dist, pad, res, outside, outside32, px, py, w2, loss_id, param, thetas,
               freep, foff, fw, fh, top, root_r, root_c, n_dives):  # type: ignore[no-untyped-def]
    """Root bounds for every heading, and greedy dives to seed the threshold.

    For each heading t, ``bounds[t, m]`` is the full lower bound of root m (level
    ``top``, top-left cell ``(root_r[m], root_c[m])``). From each of the ``n_dives`` best
    roots a greedy dive descends into the child of lowest bound down to a leaf;
    ``dives[t, j]`` is ``(cost, r, c)`` of that leaf (cost inf when no dive ran).
    ``lookups[t]`` counts pooled reads plus point samples. JIT-compiled, parallel over
    headings; each thread writes its own rows.
    """
    n_t = thetas.shape[0]
    n_m = root_r.shape[0]
    n = px.shape[0]
    bounds = np.empty((n_t, n_m))
    dives = np.full((n_t, n_dives, 3), np.inf)
    lookups = np.zeros(n_t, np.int64)
    for t in prange(n_t):
        dr = np.empty(n, np.int64)
        dc = np.empty(n, np.int64)
        fr = np.empty(n)
        fc = np.empty(n)
        _rotate_offsets(px, py, thetas[t], res, dr, dc, fr, fc)
        count = 0
        for m in range(n_m):
            b, nl = _node_bound(pyr, top, root_r[m], root_c[m], pad, dr, dc, w2, loss_id,
                                param, outside32, np.inf)
            bounds[t, m] = b
            count += nl
        order = np.argsort(bounds[t], kind="mergesort")
        for j in range(min(n_dives, n_m)):
            k = top
            r0 = root_r[order[j]]
            c0 = root_c[order[j]]
            while k > 0:
                half = 1 << (k - 1)
                best = np.inf
                br = -1
                bc = -1
                for q in range(4):
                    cr = r0 + (q >> 1) * half
                    cc = c0 + (q & 1) * half
                    if not _has_free(freep, foff, fw, fh, k - 1, cr, cc):
                        continue
                    if k - 1 == 0:
                        v, nl = _leaf_cost(dist, cr, cc, pad, dr, dc, fr, fc, w2, loss_id,
                                           param, outside, np.inf)
                    else:
                        v, nl = _node_bound(pyr, k - 1, cr, cc, pad, dr, dc, w2, loss_id,
                                            param, outside32, np.inf)
                    count += nl
                    if br < 0 or v < best:
                        best = v
                        br = cr
                        bc = cc
                if br < 0:
                    break
                r0 = br
                c0 = bc
                k -= 1
            if k == 0:
                cost, _ = _leaf_cost(dist, r0, c0, pad, dr, dc, fr, fc, w2, loss_id, param,
                                     outside, np.inf)
                dives[t, j, 0] = cost
                dives[t, j, 1] = r0
                dives[t, j, 2] = c0
        lookups[t] = count
    return bounds, dives, lookups


@njit(cache=True, inline="always")
def _topk_insert(cost, r, c, kc, kr, kk, n, k_max, rad2):  # type: ignore[no-untyped-def]
    """Insert leaf (r, c) of ``cost`` into a list of mutually distinct leaves; JIT-compiled.

    A leaf within ``sqrt(rad2)`` cells of a kept leaf that is no worse is dropped; kept
    leaves within that radius of a better new leaf are removed; when the list holds
    ``k_max`` leaves, the new one replaces the worst if it is better. Returns the count.
    """
    for j in range(n):
        ddr = kr[j] - r
        ddc = kk[j] - c
        if ddr * ddr + ddc * ddc < rad2 and kc[j] <= cost:
            return n
    m = 0
    for j in range(n):
        ddr = kr[j] - r
        ddc = kk[j] - c
        if ddr * ddr + ddc * ddc < rad2:
            continue
        kc[m] = kc[j]
        kr[m] = kr[j]
        kk[m] = kk[j]
        m += 1
    if m < k_max:
        kc[m] = cost
        kr[m] = r
        kk[m] = c
        return m + 1
    worst = 0
    for j in range(1, m):
        if kc[j] > kc[worst]:
            worst = j
    if cost < kc[worst]:
        kc[worst] = cost
        kr[worst] = r
        kk[worst] = c
    return m


@njit(cache=True, parallel=True)
def _bnb_batch(pyr, dist, pad, n_rows, n_cols, res, outside, outside32, px, py, w2, loss_id,
               param, thetas, freep, foff, fw, fh, top, root_r, root_c, root_bounds, rots,
               tau0, k_max, rad2):  # type: ignore[no-untyped-def]
    """Depth-first branch and bound over translation for the headings ``rots``.

    Each heading ``thetas[rots[j]]`` is searched on its own: roots in order of their
    bound (``root_bounds[rots[j]]``), children best first, a node pruned when its bound
    reaches ``tau`` = min(``tau0``, the ``k_max``-th cost of this heading's distinct
    leaves). Returns ``(cost, rows, cols, counters)``: up to ``k_max`` mutually distinct
    leaves per heading (cost inf for unused slots) and per heading counters ``[pooled
    reads, point samples, nodes bounded, leaves scored]``. JIT-compiled, parallel over
    headings; each thread writes its own rows, so the output does not depend on the
    schedule.
    """
    nb = rots.shape[0]
    n = px.shape[0]
    n_m = root_r.shape[0]
    out_c = np.full((nb, k_max), np.inf)
    out_r = np.full((nb, k_max), -1, np.int64)
    out_k = np.full((nb, k_max), -1, np.int64)
    counters = np.zeros((nb, 4), np.int64)
    depth = 3 * top + 4
    for j in prange(nb):
        t = rots[j]
        dr = np.empty(n, np.int64)
        dc = np.empty(n, np.int64)
        fr = np.empty(n)
        fc = np.empty(n)
        _rotate_offsets(px, py, thetas[t], res, dr, dc, fr, fc)
        kc = np.full(k_max, np.inf)
        kr = np.zeros(k_max, np.int64)
        kk = np.zeros(k_max, np.int64)
        n_kept = 0
        tau = tau0
        s_lvl = np.empty(depth, np.int64)
        s_r = np.empty(depth, np.int64)
        s_c = np.empty(depth, np.int64)
        s_b = np.empty(depth)
        ch_r = np.empty(4, np.int64)
        ch_c = np.empty(4, np.int64)
        ch_b = np.empty(4)
        n_pool = 0
        n_samp = 0
        n_nodes = 0
        n_leaves = 0
        order = np.argsort(root_bounds[t], kind="mergesort")
        for m_i in range(n_m):
            m = order[m_i]
            if root_bounds[t, m] >= tau:
                break
            sp = 0
            s_lvl[0] = top
            s_r[0] = root_r[m]
            s_c[0] = root_c[m]
            s_b[0] = root_bounds[t, m]
            sp = 1
            while sp > 0:
                sp -= 1
                k = s_lvl[sp]
                r0 = s_r[sp]
                c0 = s_c[sp]
                if s_b[sp] >= tau:
                    continue
                half = 1 << (k - 1)
                nc = 0
                for q in range(4):
                    cr = r0 + (q >> 1) * half
                    cc = c0 + (q & 1) * half
                    if cr >= n_rows or cc >= n_cols:
                        continue
                    if not _has_free(freep, foff, fw, fh, k - 1, cr, cc):
                        continue
                    if k == 1:
                        v, nl = _leaf_cost(dist, cr, cc, pad, dr, dc, fr, fc, w2, loss_id,
                                           param, outside, tau)
                        n_samp += nl
                        n_leaves += 1
                        if v < tau:
                            n_kept = _topk_insert(v, cr, cc, kc, kr, kk, n_kept, k_max, rad2)
                            if n_kept == k_max:
                                worst = kc[0]
                                for q2 in range(1, n_kept):
                                    worst = max(worst, kc[q2])
                                tau = min(tau0, worst)
                    else:
                        v, nl = _node_bound(pyr, k - 1, cr, cc, pad, dr, dc, w2, loss_id,
                                            param, outside32, tau)
                        n_pool += nl
                        n_nodes += 1
                        if v < tau:
                            ch_r[nc] = cr
                            ch_c[nc] = cc
                            ch_b[nc] = v
                            nc += 1
                # push worst first so that the best child is expanded next
                for a in range(nc):
                    worst_i = a
                    for b2 in range(a + 1, nc):
                        if ch_b[b2] > ch_b[worst_i]:
                            worst_i = b2
                    tr, tcc, tb = ch_r[a], ch_c[a], ch_b[a]
                    ch_r[a], ch_c[a], ch_b[a] = ch_r[worst_i], ch_c[worst_i], ch_b[worst_i]
                    ch_r[worst_i], ch_c[worst_i], ch_b[worst_i] = tr, tcc, tb
                    s_lvl[sp] = k - 1
                    s_r[sp] = ch_r[a]
                    s_c[sp] = ch_c[a]
                    s_b[sp] = ch_b[a]
                    sp += 1
        for q in range(n_kept):
            out_c[j, q] = kc[q]
            out_r[j, q] = kr[q]
            out_k[j, q] = kk[q]
        counters[j, 0] = n_pool
        counters[j, 1] = n_samp
        counters[j, 2] = n_nodes
        counters[j, 3] = n_leaves
    return out_c, out_r, out_k, counters
