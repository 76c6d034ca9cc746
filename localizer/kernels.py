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
# Branch and bound over translation and heading (`bnb`), after the multi-level search of
# Hess et al. 2016, "Real-time loop closure in 2D LIDAR SLAM", ICRA,
# doi:10.1109/ICRA.2016.7487258, §V (their FastCorrelativeScanMatcher2D maximises a score
# with max-pooled grids; J is minimised here, so the grids are min-pooled and the bounds
# are lower bounds; headings are branched on too, not only enumerated).
#
# Conventions of this block
# -------------------------
# ``pyr`` (L, H, W) uint8 holds the min-pooled levels p = 1..L of the padded field
# (``pyr[p - 1]``) in multiples of ``quantum`` metres, rounded *down* and capped at 255:
# ``pyr[p-1, a, b] * quantum <= min dist[a:a+2^p+1, b:b+2^p+1]`` (windows truncated at
# the bottom/right edge). ``outside32`` is ``outside`` in the same units.
#
# Headings are ``t * dtheta``, t = 0..T-1, with T a multiple of 2^J. A node is
# (k, j, r0, c0, u): the 2^k x 2^k map cells from (r0, c0) (multiples of 2^k) times the
# 2^j headings from ``u * 2^j``. Leaves (k = j = 0) are one cell centre and one heading.
# Point i at heading t and cell (r, c) lands at padded index
# ``(r + pad + gr_i(t), c + pad + gc_i(t))`` with ``gr = -ry/res``, ``gc = rx/res``.
#
# Heading tables (`_heading_tables`): row ``toff[j] + u`` describes the heading node
# (j, u) of mid heading θm and half-width α = (2^j - 1) dtheta / 2. Over the node the
# point stays within ``m_i = |p_i| α / res`` cells of its position at θm, so the cells
# that bilinear sampling reads over the whole node (k, j, r0, c0, u) lie in rows
# ``r0 + pad + lo_r .. r0 + pad + lo_r + F`` (columns alike), with ``F = 2^k + span``,
# ``lo_r = floor(gr(θm) - m)`` and ``span = max(floor(gr + m) - floor(gr - m), same for
# columns)``. When F <= 2^max(k,1), one window of that level covers the footprint;
# otherwise, with p the smallest level where 2^p >= F, four windows of level p - 1 (at
# offsets 0 and F - 2^(p-1) in each direction) cover it, and the point reads the least
# of them: half as wide as one window of level p, so a tighter bound for points that
# move over the node's headings, for reads that mostly share cache lines. A point with
# no level high enough adds 0. For j = 0, ``lo_r`` is floor(gr) and ``fr``/``fc`` hold
# the bilinear fractions of each heading.
#
# ``freep`` (flat uint8) is the "any allowed cell in block" pyramid of the unpadded map:
# level k starts at ``foff[k]``, is ``fw[k]`` blocks wide and ``fh[k]`` high; level 0 is
# the allowed mask itself (free, and inside the search region).
#
# Unlike the kernels above, the pyramid is uint8 and the heading tables int32: a
# pooled read is a cache miss more often than not, so the smaller the planes the better
# (the values stay exact lower bounds, see `_quantize_down`).
#
# ``w2`` holds 1/(2σᵢ²) per point, so a point at distance d costs ``ρ(d² w2_i)``. Every
# loss is >= 0 and non-decreasing in d, which makes both the min-pooled bound and any
# partial sum over the points lower bounds of J: a sum stops as soon as it reaches the
# pruning threshold ``tau`` (it is then reported as is, >= tau).


@njit(cache=True, inline="always")
def _loss_z(z, loss_id, param):  # type: ignore[no-untyped-def]
    """ρ of ``z = d²/(2σ²)`` for loss ``loss_id``; JIT-compiled (same losses as `_loss`)."""
    if loss_id == GAUSSIAN:
        return z
    if loss_id == TRUNCATED:
        return min(z, 0.5 * param * param)
    return -math.log((1.0 - param) * math.exp(-z) + param)


@njit(cache=True, parallel=True)
def _quantize_down(src, out, quantum, cap):  # type: ignore[no-untyped-def]
    """``out`` = the largest integer q <= ``cap`` with ``q * quantum <= src``; JIT-compiled.

    NaN and values <= 0 become 0, +inf becomes ``cap``: ``out * quantum`` is never above
    ``src``, so every pooled value stays a lower bound.
    """
    h, w = src.shape
    for r in prange(h):
        for c in range(w):
            v = src[r, c]
            if v != v or v <= 0.0:
                out[r, c] = 0
            elif v >= cap * quantum:
                out[r, c] = cap
            else:
                q = int(math.floor(v / quantum))
                while q > 0 and q * quantum > v:
                    q -= 1
                out[r, c] = q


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
        for start in range(0, n_c, window):
            end = min(start + window, n_c)
            out[r, start] = h[start]
            for j in range(start + 1, end):
                last = min(j + window - 1, n_c - 1)
                v = h[j]
                if last >= end and g[last] < v:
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
            spans = last >= (j // window + 1) * window
            for c in range(c0, c1):
                v = h[j, c - c0]
                if spans and g[last, c - c0] < v:
                    v = g[last, c - c0]
                out[j, c] = v


@njit(cache=True, parallel=True)
def _heading_tables(px, py, res, dtheta, toff, lo_r, lo_c, span, fr, fc):  # type: ignore[no-untyped-def]
    """Fill the heading tables of every heading node (see the block comment); JIT-compiled.

    ``toff`` (J + 2,) gives the first row of each level j and the total row count;
    ``lo_r``, ``lo_c``, ``span`` are (rows, N) int32; ``fr``, ``fc`` (T, N) float64.
    Parallel over rows, each row written by one thread.
    """
    n = px.shape[0]
    n_lvl = toff.shape[0] - 1
    for row in prange(toff[n_lvl]):
        j = 0
        while j + 1 < n_lvl and row >= toff[j + 1]:
            j += 1
        u = row - toff[j]
        width = 1 << j
        mid = (u * width + 0.5 * (width - 1)) * dtheta
        alpha = 0.5 * (width - 1) * dtheta
        c = math.cos(mid)
        s = math.sin(mid)
        scale = alpha / res * (1.0 + 1e-9)
        for i in range(n):
            gr = -(s * px[i] + c * py[i]) / res
            gc = (c * px[i] - s * py[i]) / res
            m = 0.0
            if j > 0:
                m = math.sqrt(px[i] * px[i] + py[i] * py[i]) * scale + 1e-9
            r_lo = math.floor(gr - m)
            c_lo = math.floor(gc - m)
            lo_r[row, i] = int(r_lo)
            lo_c[row, i] = int(c_lo)
            span[row, i] = int(max(math.floor(gr + m) - r_lo, math.floor(gc + m) - c_lo))
            if j == 0:
                fr[u, i] = gr - r_lo
                fc[u, i] = gc - c_lo


@njit(cache=True, inline="always")
def _joint_bound(pyr, k, r0, c0, pad, lo_r, lo_c, span, w2, loss_id, param, outside32, tau, quantum):  # type: ignore[no-untyped-def]
    """Lower bound of J over a node from its heading-table row; stops at ``tau``.

    ``lo_r``, ``lo_c``, ``span`` are the (N,) rows of the node's heading node. Returns
    ``(bound, pooled reads)``; a bound >= tau may be a partial sum. JIT-compiled.
    """
    n_lvl = pyr.shape[0]
    h = pyr.shape[1]
    w = pyr.shape[2]
    base = 1 << k
    start = max(k, 1)
    total = 0.0
    reads = 0
    for i in range(lo_r.shape[0]):
        foot = base + span[i]
        lvl = start
        while (1 << lvl) < foot:
            lvl += 1
        a = r0 + pad + lo_r[i]
        b = c0 + pad + lo_c[i]
        if lvl > start:
            # two windows of the level below cover the footprint in each direction
            lvl -= 1
            if lvl > n_lvl:
                continue
            size = 1 << lvl
            shift = foot - size
            d_min = np.inf
            for ra in (a, a + shift):
                for cb in (b, b + shift):
                    if ra >= h or cb >= w or ra < -size or cb < -size:
                        v = np.float64(outside32)
                    else:
                        v = np.float64(pyr[lvl - 1, max(ra, 0), max(cb, 0)])
                    if v < d_min:
                        d_min = v
                    reads += 1
            d = d_min * quantum
        else:
            if lvl > n_lvl:
                continue
            size = 1 << lvl
            if a >= h or b >= w or a < -size or b < -size:
                d = np.float64(outside32) * quantum
            else:
                d = np.float64(pyr[lvl - 1, max(a, 0), max(b, 0)]) * quantum
            reads += 1
        total += _loss_z(d * d * w2[i], loss_id, param)
        if total >= tau:
            return total, reads
    return total, reads


@njit(cache=True, inline="always")
def _leaf_cost(dist, r, c, pad, dr, dc, fr, fc, w2, loss_id, param, outside, tau):  # type: ignore[no-untyped-def]
    """J at the centre of map cell (r, c) by bilinear sampling, stopping at ``tau``.

    The same bilinear interpolation as `_sample`, from the integer offsets ``dr``,
    ``dc`` and fractions ``fr``, ``fc`` of one heading. Returns ``(cost, samples)``;
    JIT-compiled.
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
def _node_value(pyr, dist, pad, outside, outside32, toff, lo_r, lo_c, span, fr, fc, w2, loss_id, param,
                k, j, r0, c0, u, quantum):  # type: ignore[no-untyped-def]
    """The full bound of node (k, j, r0, c0, u), or the exact J when it is a leaf; JIT-compiled."""
    row = toff[j] + u
    if k == 0 and j == 0:
        v, _ = _leaf_cost(dist, r0, c0, pad, lo_r[row], lo_c[row], fr[u], fc[u], w2, loss_id, param,
                          outside, np.inf)
        return v
    v, _ = _joint_bound(pyr, k, r0, c0, pad, lo_r[row], lo_c[row], span[row], w2, loss_id, param,
                        outside32, np.inf, quantum)
    return v


@njit(cache=True, inline="always")
def _children(k, j, r0, c0, u, n_rows, n_cols, freep, foff, fw, fh, ck, cj, cr, cc, cu):  # type: ignore[no-untyped-def]
    """Write the children of a node that hold allowed cells; returns their count; JIT-compiled."""
    nk = k - 1 if k > 0 else 0
    nj = j - 1 if j > 0 else 0
    n_tr = 4 if k > 0 else 1
    n_ang = 2 if j > 0 else 1
    half = 1 << nk if k > 0 else 0
    count = 0
    for q in range(n_tr):
        rr = r0 + (q >> 1) * half
        c2 = c0 + (q & 1) * half
        if rr >= n_rows or c2 >= n_cols:
            continue
        if not _has_free(freep, foff, fw, fh, nk, rr, c2):
            continue
        for a in range(n_ang):
            ck[count] = nk
            cj[count] = nj
            cr[count] = rr
            cc[count] = c2
            cu[count] = u * 2 + a if j > 0 else u
            count += 1
    return count


@njit(cache=True, parallel=True)
def _bnb_dives(pyr, dist, pad, n_rows, n_cols, outside, outside32, toff, lo_r, lo_c, span, fr, fc, w2,
               loss_id, param, freep, foff, fw, fh, top_k, top_j, root_r, root_c, root_u, picks, quantum):  # type: ignore[no-untyped-def]
    """Bounds of the roots ``picks``, and a greedy dive from each of them.

    Root m is node ``(top_k, top_j, root_r[m], root_c[m], root_u[m])``. A dive descends
    into the child of lowest bound down to a leaf. Returns ``(bounds, leaves, reads)``
    per pick: ``leaves[q] = (cost, r, c, t)`` of the dive's leaf (cost inf if it found
    none) and the pooled reads plus point samples. JIT-compiled, parallel over picks;
    each thread writes its own rows.
    """
    n_m = picks.shape[0]
    bounds = np.empty(n_m)
    leaves = np.full((n_m, 4), np.inf)
    reads = np.zeros(n_m, np.int64)
    n = w2.shape[0]
    for q_m in prange(n_m):
        m = picks[q_m]
        row = toff[top_j] + root_u[m]
        b, nl = _joint_bound(pyr, top_k, root_r[m], root_c[m], pad, lo_r[row], lo_c[row], span[row], w2,
                             loss_id, param, outside32, np.inf, quantum)
        bounds[q_m] = b
        count = nl
        ck = np.empty(8, np.int64)
        cj = np.empty(8, np.int64)
        cr = np.empty(8, np.int64)
        cc = np.empty(8, np.int64)
        cu = np.empty(8, np.int64)
        k, j, r0, c0, u = top_k, top_j, root_r[m], root_c[m], root_u[m]
        best = np.inf
        while k > 0 or j > 0:
            nc = _children(k, j, r0, c0, u, n_rows, n_cols, freep, foff, fw, fh, ck, cj, cr, cc, cu)
            if nc == 0:
                break
            best = np.inf
            pick = 0
            for q in range(nc):
                row = toff[cj[q]] + cu[q]
                if ck[q] == 0 and cj[q] == 0:
                    v, nl = _leaf_cost(dist, cr[q], cc[q], pad, lo_r[row], lo_c[row], fr[cu[q]], fc[cu[q]],
                                       w2, loss_id, param, outside, np.inf)
                else:
                    v, nl = _joint_bound(pyr, ck[q], cr[q], cc[q], pad, lo_r[row], lo_c[row], span[row],
                                         w2, loss_id, param, outside32, np.inf, quantum)
                count += nl
                if q == 0 or v < best:
                    best = v
                    pick = q
            k, j, r0, c0, u = ck[pick], cj[pick], cr[pick], cc[pick], cu[pick]
        if k == 0 and j == 0 and n > 0:
            leaves[q_m, 0] = best
            leaves[q_m, 1] = r0
            leaves[q_m, 2] = c0
            leaves[q_m, 3] = u
        reads[q_m] = count
    return bounds, leaves, reads


@njit(cache=True, inline="always")
def _topk_insert(cost, r, c, t, kc, kr, kk, kt, n, k_max, rad2, yaw_steps, n_t):  # type: ignore[no-untyped-def]
    """Insert leaf (r, c, t) of ``cost`` into a list of mutually distinct leaves; JIT-compiled.

    Two leaves are the same hypothesis when they are closer than ``sqrt(rad2)`` cells
    *and* ``yaw_steps`` headings (as `hypotheses.non_maximum_suppression`). A new leaf
    that a no-worse kept leaf covers is dropped; kept leaves that a better new leaf
    covers are removed; a full list (``k_max``) replaces its worst leaf if the new one is
    better. Returns the new count.
    """
    for q in range(n):
        ddr = kr[q] - r
        ddc = kk[q] - c
        dt = abs(kt[q] - t) % n_t
        dt = min(dt, n_t - dt)
        if ddr * ddr + ddc * ddc < rad2 and dt < yaw_steps and kc[q] <= cost:
            return n
    m = 0
    for q in range(n):
        ddr = kr[q] - r
        ddc = kk[q] - c
        dt = abs(kt[q] - t) % n_t
        dt = min(dt, n_t - dt)
        if ddr * ddr + ddc * ddc < rad2 and dt < yaw_steps:
            continue
        kc[m] = kc[q]
        kr[m] = kr[q]
        kk[m] = kk[q]
        kt[m] = kt[q]
        m += 1
    if m < k_max:
        kc[m] = cost
        kr[m] = r
        kk[m] = c
        kt[m] = t
        return m + 1
    worst = 0
    for q in range(1, m):
        if kc[q] > kc[worst]:
            worst = q
    if cost < kc[worst]:
        kc[worst] = cost
        kr[worst] = r
        kk[worst] = c
        kt[worst] = t
    return m


@njit(cache=True, parallel=True)
def _bnb_batch(pyr, dist, pad, n_rows, n_cols, outside, outside32, toff, lo_r, lo_c, span, fr, fc, w2,
               loss_id, param, freep, foff, fw, fh, top_k, top_j, root_r, root_c, root_u, tasks,
               tau0, margin, k_max, rad2, yaw_steps, quantum):  # type: ignore[no-untyped-def]
    """Depth-first branch and bound below the roots ``tasks``, each on its own.

    The root's own bound is computed first, and a root that reaches ``tau0`` is done.
    Children are expanded best first; a node is pruned when its bound reaches ``tau`` =
    min(``tau0``, the ``k_max``-th cost of the root's distinct leaves, the root's best
    leaf + ``margin``). Returns ``(cost, rows, cols, headings, counters)``: up to
    ``k_max`` mutually distinct leaves per task (cost inf in unused slots), and per task
    ``[pooled reads, point samples, nodes bounded, leaves scored, nodes at level
    k = 0..top_k]``. JIT-compiled, parallel over chunks of tasks; each task writes its own
    rows and depends on nothing but ``tau0``, so the output does not depend on the schedule.
    """
    nb = tasks.shape[0]
    n_t = fr.shape[0]
    levels = max(top_k, top_j) + 1
    depth = 8 * (levels + 1)
    out_c = np.full((nb, k_max), np.inf)
    out_r = np.full((nb, k_max), -1, np.int64)
    out_k = np.full((nb, k_max), -1, np.int64)
    out_t = np.full((nb, k_max), -1, np.int64)
    counters = np.zeros((nb, 4 + top_k + 1), np.int64)
    # chunks of consecutive tasks, each with its own work arrays (allocated once per chunk)
    n_chunks = min(nb, 512)
    for ch in prange(n_chunks):
        kc = np.empty(k_max)
        kr = np.empty(k_max, np.int64)
        kk = np.empty(k_max, np.int64)
        kt = np.empty(k_max, np.int64)
        s_k = np.empty(depth, np.int64)
        s_j = np.empty(depth, np.int64)
        s_r = np.empty(depth, np.int64)
        s_c = np.empty(depth, np.int64)
        s_u = np.empty(depth, np.int64)
        s_b = np.empty(depth)
        ck = np.empty(8, np.int64)
        cj = np.empty(8, np.int64)
        cr = np.empty(8, np.int64)
        cc = np.empty(8, np.int64)
        cu = np.empty(8, np.int64)
        cb = np.empty(8)
        for jb in range(ch * nb // n_chunks, (ch + 1) * nb // n_chunks):
            m = tasks[jb]
            n_kept = 0
            best = np.inf
            tau = tau0
            n_pool = 0
            n_samp = 0
            n_nodes = 0
            n_leaves = 0
            row = toff[top_j] + root_u[m]
            b0, nl = _joint_bound(pyr, top_k, root_r[m], root_c[m], pad, lo_r[row], lo_c[row], span[row], w2,
                                  loss_id, param, outside32, tau, quantum)
            n_pool += nl
            n_nodes += 1
            s_k[0] = top_k
            s_j[0] = top_j
            s_r[0] = root_r[m]
            s_c[0] = root_c[m]
            s_u[0] = root_u[m]
            s_b[0] = b0
            sp = 1 if b0 < tau else 0
            while sp > 0:
                sp -= 1
                if s_b[sp] >= tau:
                    continue
                nc = _children(s_k[sp], s_j[sp], s_r[sp], s_c[sp], s_u[sp], n_rows, n_cols, freep, foff, fw, fh,
                               ck, cj, cr, cc, cu)
                keep = 0
                for q in range(nc):
                    row = toff[cj[q]] + cu[q]
                    if ck[q] == 0 and cj[q] == 0:
                        v, nl = _leaf_cost(dist, cr[q], cc[q], pad, lo_r[row], lo_c[row], fr[cu[q]], fc[cu[q]], w2,
                                           loss_id, param, outside, tau)
                        n_samp += nl
                        n_leaves += 1
                        if v < tau:
                            n_kept = _topk_insert(v, cr[q], cc[q], cu[q], kc, kr, kk, kt, n_kept, k_max, rad2,
                                                  yaw_steps, n_t)
                            best = min(best, v)
                            tau = min(tau0, best + margin)
                            if n_kept == k_max:
                                worst = kc[0]
                                for q2 in range(1, n_kept):
                                    worst = max(worst, kc[q2])
                                tau = min(tau, worst)
                    else:
                        v, nl = _joint_bound(pyr, ck[q], cr[q], cc[q], pad, lo_r[row], lo_c[row], span[row], w2,
                                             loss_id, param, outside32, tau, quantum)
                        n_pool += nl
                        n_nodes += 1
                        counters[jb, 4 + ck[q]] += 1
                        if v < tau:
                            ck[keep] = ck[q]
                            cj[keep] = cj[q]
                            cr[keep] = cr[q]
                            cc[keep] = cc[q]
                            cu[keep] = cu[q]
                            cb[keep] = v
                            keep += 1
                # push the worst first, so that the best child is expanded next
                for a in range(keep):
                    wi = a
                    for b2 in range(a + 1, keep):
                        if cb[b2] > cb[wi]:
                            wi = b2
                    s_k[sp] = ck[wi]
                    s_j[sp] = cj[wi]
                    s_r[sp] = cr[wi]
                    s_c[sp] = cc[wi]
                    s_u[sp] = cu[wi]
                    s_b[sp] = cb[wi]
                    sp += 1
                    ck[wi] = ck[a]
                    cj[wi] = cj[a]
                    cr[wi] = cr[a]
                    cc[wi] = cc[a]
                    cu[wi] = cu[a]
                    cb[wi] = cb[a]
            for q in range(n_kept):
                out_c[jb, q] = kc[q]
                out_r[jb, q] = kr[q]
                out_k[jb, q] = kk[q]
                out_t[jb, q] = kt[q]
            counters[jb, 0] = n_pool
            counters[jb, 1] = n_samp
            counters[jb, 2] = n_nodes
            counters[jb, 3] = n_leaves
    return out_c, out_r, out_k, out_t, counters
