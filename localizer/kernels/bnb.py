"""Branch and bound over translation and heading; JIT-compiled.

After the multi-level search of Hess et al. 2016, "Real-time loop closure in 2D LIDAR
SLAM", ICRA, doi:10.1109/ICRA.2016.7487258, §V (their FastCorrelativeScanMatcher2D
maximises a score with max-pooled grids; J is minimised here, so the grids are
min-pooled and the bounds are lower bounds; headings are branched on too).

Conventions
-----------
``levels`` (L, H, W) uint8 holds the min-pooled levels p = 1..L of the padded field
(``levels[p - 1]``) in multiples of ``quantum`` metres, rounded *down* and capped at
255: ``levels[p-1, a, b] * quantum <= min dist[a:a+2^p+1, b:b+2^p+1]`` (windows
truncated at the bottom/right edge). ``outside_q`` is the field's ``outside`` in the
same units. All arrays and scalars come in one `BnbProblem`.

Headings are ``t * dtheta``, t = 0..T-1, with T a multiple of 2^J. A node is
(k, j, r0, c0, u): the 2^k x 2^k map cells from (r0, c0) (multiples of 2^k) times the
2^j headings from ``u * 2^j``. Leaves (k = j = 0) are one cell centre and one heading.
Point i at heading t and cell (r, c) lands at padded index
``(r + pad + gr_i(t), c + pad + gc_i(t))`` with ``gr = -ry/res``, ``gc = rx/res``.

Heading tables (`_heading_tables`): row ``toff[j] + u`` describes the heading node
(j, u) of mid heading θm and half-width α = (2^j - 1) dtheta / 2. Over the node the
point stays within ``m_i = |p_i| α / res`` cells of its position at θm, so the cells
that bilinear sampling reads over the whole node (k, j, r0, c0, u) lie in rows
``r0 + pad + lo_r .. r0 + pad + lo_r + F`` (columns alike), with ``F = 2^k + span``,
``lo_r = floor(gr(θm) - m)`` and ``span = max(floor(gr + m) - floor(gr - m), same for
columns)``. When F <= 2^max(k,1), one window of that level covers the footprint;
otherwise, with p the smallest level where 2^p >= F, four windows of level p - 1 (at
offsets 0 and F - 2^(p-1) in each direction) cover it, and the point reads the least
of them: half as wide as one window of level p, so a tighter bound for points that
move over the node's headings, for reads that mostly share cache lines. A point with
no level high enough adds 0. For j = 0, ``lo_r`` is floor(gr) and ``fr``/``fc`` hold
the bilinear fractions of each heading.

``free`` (flat uint8) is the "any allowed cell in block" pyramid of the unpadded
map: level k starts at ``foff[k]``, is ``fw[k]`` blocks wide and ``fh[k]`` high;
level 0 is the allowed mask itself (free, and inside the search region).

Unlike the cost kernels, the pyramid is uint8 and the heading tables int32: a pooled
read is a cache miss more often than not, so the smaller the planes the better (the
values stay exact lower bounds, see `pyramid._quantize_down`).

``w2`` holds 1/(2σᵢ²) per point, so a point at distance d costs ``ρ(d² w2_i)``. Every
loss is >= 0 and non-decreasing in d, which makes both the min-pooled bound and any
partial sum over the points lower bounds of J: a sum stops as soon as it reaches the
pruning threshold ``tau`` (it is then reported as is, >= tau).

Two leaves are the same hypothesis (`_topk_insert`) by the distinctness rule of
`localizer.hypotheses.HypothesisConfig`, in cells and heading steps.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from .common import _bilinear, _rho
from .threads import share, split, threads

#: Shares per thread of the search's and the dives' roots: each share is one call through
#: Numba's dispatcher (about 7 µs with the problem's 27 fields), and 4 per thread balance
#: the roots as well as 32 did (docs/benchmark.md).
SHARES_PER_THREAD = 4


class BnbProblem(NamedTuple):
    """Everything one branch and bound reads, as one flat bundle (one argument for Numba).

    The padded field (`localizer.field.DistanceField`): ``dist``, ``pad``, ``n_rows``,
    ``n_cols`` (of the unpadded map), ``outside``. The pyramid (`localizer.pyramid.Pyramid`):
    ``levels`` (L, H, W) uint8, ``outside_q`` (``outside`` in quanta), ``quantum``. The
    heading tables (`localizer.search.headings.HeadingTables`): ``toff``, ``lo_r``,
    ``lo_c``, ``span``, ``fr``, ``fc``. The points: ``w2`` = 1/(2σᵢ²), and the loss
    ``loss_id``, ``param``. The free-space pyramid (`localizer.pyramid.FreePyramid`):
    ``free``, ``foff``, ``fw``, ``fh``. The roots: nodes ``(depth, top_j, root_r[m],
    root_c[m], root_u[m])``.
    """

    dist: np.ndarray
    pad: int
    n_rows: int
    n_cols: int
    outside: float
    levels: np.ndarray
    outside_q: float
    quantum: float
    toff: np.ndarray
    lo_r: np.ndarray
    lo_c: np.ndarray
    span: np.ndarray
    fr: np.ndarray
    fc: np.ndarray
    w2: np.ndarray
    loss_id: int
    param: float
    free: np.ndarray
    foff: np.ndarray
    fw: np.ndarray
    fh: np.ndarray
    depth: int
    top_j: int
    root_r: np.ndarray
    root_c: np.ndarray
    root_u: np.ndarray


def _heading_tables(px: np.ndarray, py: np.ndarray, res: float, dtheta: float, toff: np.ndarray, lo_r: np.ndarray,
                    lo_c: np.ndarray, span: np.ndarray, fr: np.ndarray, fc: np.ndarray) -> None:
    """Fill the heading tables of every heading node (see the module notes).

    ``toff`` (J + 2,) gives the first row of each level j and the total row count;
    ``lo_r``, ``lo_c``, ``span`` are (rows, N) int32; ``fr``, ``fc`` (T, N) float64.
    Shared over rows between threads, each row written by one.
    """
    split(_heading_rows, int(toff[-1]), px, py, float(res), float(dtheta), toff, lo_r, lo_c, span, fr, fc)


@share
def _heading_rows(start, stride, px, py, res, dtheta, toff, lo_r, lo_c, span, fr, fc):  # type: ignore[no-untyped-def]
    """The rows ``start, start + stride, ...`` of `_heading_tables`."""
    n = px.shape[0]
    n_lvl = toff.shape[0] - 1
    ranges = np.empty(n)
    for i in range(n):
        ranges[i] = math.sqrt(px[i] * px[i] + py[i] * py[i])
    for row in range(start, toff[n_lvl], stride):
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
                m = ranges[i] * scale + 1e-9
            r_lo = math.floor(gr - m)
            c_lo = math.floor(gc - m)
            lo_r[row, i] = int(r_lo)
            lo_c[row, i] = int(c_lo)
            span[row, i] = int(max(math.floor(gr + m) - r_lo, math.floor(gc + m) - c_lo))
            if j == 0:
                fr[u, i] = gr - r_lo
                fc[u, i] = gc - c_lo


@njit(cache=True)
def _joint_bound(prob, k, r0, c0, lo_r, lo_c, span, tau):  # type: ignore[no-untyped-def]
    """Lower bound of J over a node from its heading-table row; stops at ``tau``.

    ``lo_r``, ``lo_c``, ``span`` are the (N,) rows of the node's heading node. Returns
    ``(bound, pooled reads)``; a bound >= tau may be a partial sum.
    """
    pyr = prob.levels
    quantum = prob.quantum
    pad = prob.pad
    w2 = prob.w2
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
                        v = np.float64(prob.outside_q)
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
                d = np.float64(prob.outside_q) * quantum
            else:
                d = np.float64(pyr[lvl - 1, max(a, 0), max(b, 0)]) * quantum
            reads += 1
        total += _rho(d * d * w2[i], prob.loss_id, prob.param)
        if total >= tau:
            return total, reads
    return total, reads


@njit(cache=True)
def _leaf_cost(prob, r, c, dr, dc, fr, fc, tau):  # type: ignore[no-untyped-def]
    """J at the centre of map cell (r, c) by bilinear sampling, stopping at ``tau``.

    The same sampling as `common._sample`, from the integer offsets ``dr``, ``dc`` and
    fractions ``fr``, ``fc`` of one heading. Returns ``(cost, samples)``.
    """
    dist = prob.dist
    pad = prob.pad
    w2 = prob.w2
    h, w = dist.shape
    total = 0.0
    n = dr.shape[0]
    for i in range(n):
        a = r + pad + dr[i]
        b = c + pad + dc[i]
        outside = a < 0 or b < 0 or a > h - 2 or b > w - 2
        d = prob.outside if outside else _bilinear(dist, a, b, fr[i], fc[i])
        total += _rho(d * d * w2[i], prob.loss_id, prob.param)
        if total >= tau:
            return total, i + 1
    return total, n


@njit(cache=True, inline="always")
def _eval_node(prob, k, j, r0, c0, u, tau):  # type: ignore[no-untyped-def]
    """Node (k, j, r0, c0, u): its bound, or its exact J when it is a leaf; stops at ``tau``.

    Returns ``(value, reads, is_leaf)``: pooled reads for a node, point samples for a leaf.
    """
    row = prob.toff[j] + u
    if k == 0 and j == 0:
        v, n = _leaf_cost(prob, r0, c0, prob.lo_r[row], prob.lo_c[row], prob.fr[u], prob.fc[u], tau)
        return v, n, True
    v, n = _joint_bound(prob, k, r0, c0, prob.lo_r[row], prob.lo_c[row], prob.span[row], tau)
    return v, n, False


@njit(cache=True)
def _node_bound(prob, k, j, r0, c0, u, tau):  # type: ignore[no-untyped-def]
    """`_eval_node` as a called function: the cold paths (roots, dives, single nodes) call
    this one, so that only the search's inner loop inlines the bound (each inlined copy
    costs seconds of compile).
    """
    return _eval_node(prob, k, j, r0, c0, u, tau)


@njit(cache=True)
def _node_value(prob, k, j, r0, c0, u):  # type: ignore[no-untyped-def]
    """The full bound of node (k, j, r0, c0, u), or the exact J when it is a leaf."""
    v, _, _ = _node_bound(prob, k, j, r0, c0, u, np.inf)
    return v


@njit(cache=True, inline="always")
def _has_free(prob, level, r0, c0):  # type: ignore[no-untyped-def]
    """Whether block (level, r0, c0) holds an allowed cell."""
    br = r0 >> level
    bc = c0 >> level
    if br >= prob.fh[level] or bc >= prob.fw[level]:
        return False
    return prob.free[prob.foff[level] + br * prob.fw[level] + bc] != 0


@njit(cache=True)
def _children(prob, k, j, r0, c0, u, ck, cj, cr, cc, cu):  # type: ignore[no-untyped-def]
    """Write the children of a node that hold allowed cells; returns their count."""
    nk = k - 1 if k > 0 else 0
    nj = j - 1 if j > 0 else 0
    n_tr = 4 if k > 0 else 1
    n_ang = 2 if j > 0 else 1
    half = 1 << nk if k > 0 else 0
    count = 0
    for q in range(n_tr):
        rr = r0 + (q >> 1) * half
        c2 = c0 + (q & 1) * half
        if rr >= prob.n_rows or c2 >= prob.n_cols:
            continue
        if not _has_free(prob, nk, rr, c2):
            continue
        for a in range(n_ang):
            ck[count] = nk
            cj[count] = nj
            cr[count] = rr
            cc[count] = c2
            cu[count] = u * 2 + a if j > 0 else u
            count += 1
    return count


@njit(cache=True)
def _dive(prob, m, q_m, n, bounds, leaves, reads):  # type: ignore[no-untyped-def]
    """The greedy dive from root ``m`` into row ``q_m`` of the outputs of `_bnb_dives` (its
    share kernel's body, compiled once on its own).
    """
    b, nl, _ = _node_bound(prob, prob.depth, prob.top_j, prob.root_r[m], prob.root_c[m], prob.root_u[m], np.inf)
    bounds[q_m] = b
    count = nl
    ck = np.empty(8, np.int64)
    cj = np.empty(8, np.int64)
    cr = np.empty(8, np.int64)
    cc = np.empty(8, np.int64)
    cu = np.empty(8, np.int64)
    k, j, r0, c0, u = prob.depth, prob.top_j, prob.root_r[m], prob.root_c[m], prob.root_u[m]
    best = np.inf
    while k > 0 or j > 0:
        nc = _children(prob, k, j, r0, c0, u, ck, cj, cr, cc, cu)
        if nc == 0:
            break
        best = np.inf
        pick = 0
        for q in range(nc):
            # a child's bound stops at the best one's so far: it could only be picked below it
            v, nl, _ = _node_bound(prob, ck[q], cj[q], cr[q], cc[q], cu[q], best)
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


def _bnb_dives(prob: BnbProblem, picks: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Bounds of the roots ``picks``, and a greedy dive from each of them.

    A dive descends into the child of lowest bound down to a leaf. Returns ``(bounds,
    leaves, reads)`` per pick: ``leaves[q] = (cost, r, c, t)`` of the dive's leaf (cost
    inf if it found none) and the pooled reads plus point samples. Shared over picks
    between threads; each pick writes its own rows.
    """
    n_m = picks.shape[0]
    bounds = np.empty(n_m)
    leaves = np.full((n_m, 4), np.inf)
    reads = np.zeros(n_m, np.int64)
    split(_dive_share, n_m, prob, picks, bounds, leaves, reads, shares=min(n_m, SHARES_PER_THREAD * threads()))
    return bounds, leaves, reads


@share
def _dive_share(start, stride, prob, picks, bounds, leaves, reads):  # type: ignore[no-untyped-def]
    """The dives ``start, start + stride, ...`` of `_bnb_dives`."""
    n = prob.w2.shape[0]
    for q_m in range(start, picks.shape[0], stride):
        _dive(prob, picks[q_m], q_m, n, bounds, leaves, reads)


@njit(cache=True)
def _topk_insert(cost, r, c, t, kc, kr, kk, kt, n, k_max, rad2, yaw_steps, n_t):  # type: ignore[no-untyped-def]
    """Insert leaf (r, c, t) of ``cost`` into a list of mutually distinct leaves.

    Two leaves are the same hypothesis when they are closer than ``sqrt(rad2)`` cells
    *and* ``yaw_steps`` headings (`localizer.hypotheses.HypothesisConfig.distinct`). A new leaf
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


@share
def _bnb_share(start, stride, prob, tasks, tau0, margin, k_max, rad2, yaw_steps, depth, out_c, out_r, out_k, out_t,
               counters):  # type: ignore[no-untyped-def]
    """The search below roots ``tasks[start::stride]`` into their output rows (`_bnb_batch`)."""
    top_k = prob.depth
    top_j = prob.top_j
    n_t = prob.fr.shape[0]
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
    for jb in range(start, tasks.shape[0], stride):
        m = tasks[jb]
        n_kept = 0
        best = np.inf
        tau = tau0
        n_pool = 0
        n_samp = 0
        n_nodes = 0
        n_leaves = 0
        b0, nl, _ = _node_bound(prob, top_k, top_j, prob.root_r[m], prob.root_c[m], prob.root_u[m], tau)
        n_pool += nl
        n_nodes += 1
        s_k[0] = top_k
        s_j[0] = top_j
        s_r[0] = prob.root_r[m]
        s_c[0] = prob.root_c[m]
        s_u[0] = prob.root_u[m]
        s_b[0] = b0
        sp = 1 if b0 < tau else 0
        while sp > 0:
            sp -= 1
            if s_b[sp] >= tau:
                continue
            nc = _children(prob, s_k[sp], s_j[sp], s_r[sp], s_c[sp], s_u[sp], ck, cj, cr, cc, cu)
            keep = 0
            for q in range(nc):
                v, nl, leaf = _eval_node(prob, ck[q], cj[q], cr[q], cc[q], cu[q], tau)
                if leaf:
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


def _bnb_batch(prob: BnbProblem, tasks: np.ndarray, tau0: float, margin: float, k_max: int, rad2: float,
               yaw_steps: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Depth-first branch and bound below the roots ``tasks``, each on its own.

    The root's own bound is computed first, and a root that reaches ``tau0`` is done.
    Children are expanded best first; a node is pruned when its bound reaches ``tau`` =
    min(``tau0``, the ``k_max``-th cost of the root's distinct leaves, the root's best
    leaf + ``margin``). Returns ``(cost, rows, cols, headings, counters)``: up to
    ``k_max`` mutually distinct leaves per task (cost inf in unused slots), and per task
    ``[pooled reads, point samples, nodes bounded, leaves scored, nodes at level
    k = 0..depth]``. Shared over tasks between threads (`threads.split`, interleaved
    shares); each task writes its own rows and depends on nothing but ``tau0``, so the
    output does not depend on the schedule.
    """
    top_k = prob.depth
    nb = tasks.shape[0]
    depth = 8 * (max(top_k, prob.top_j) + 2)
    out_c = np.full((nb, k_max), np.inf)
    out_r = np.full((nb, k_max), -1, np.int64)
    out_k = np.full((nb, k_max), -1, np.int64)
    out_t = np.full((nb, k_max), -1, np.int64)
    counters = np.zeros((nb, 4 + top_k + 1), np.int64)
    split(_bnb_share, nb, prob, tasks, float(tau0), float(margin), int(k_max), float(rad2), float(yaw_steps), depth,
          out_c, out_r, out_k, out_t, counters, shares=min(nb, SHARES_PER_THREAD * threads()))
    return out_c, out_r, out_k, out_t, counters
