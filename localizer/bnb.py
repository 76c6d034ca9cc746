r"""Exact global search by branch and bound over translation and heading (``--method bnb``).

The grid search of `search.grid_search` scores a coarse grid and refines the best poses;
it can step over a narrow basin. This module finds the pose of lowest J on the grid of
*every* free map cell and a fine set of headings, exactly, without scoring most of it,
after the multi-level search of Cartographer's FastCorrelativeScanMatcher2D (Hess et
al. 2016, §V):

1. **Pyramid.** Min-pooled copies of the distance field, one per level p = 1..L, where
   level p holds the minimum over windows of ``2^p + 1`` cells (`build_pyramid`, once per
   field, O(cells) per level, uint8 in eighths of a cell, rounded down). The extra cell
   covers the bilinear footprint: the pooled value under a point is at most what
   bilinear sampling reads anywhere in the window.
2. **Nodes and bounds.** A node is a block of ``2^k x 2^k`` cells times ``2^j``
   consecutive headings. Over the node's headings a point at range r stays within
   ``r α`` of its position at the mid heading (α the half-width), so each point reads
   one pooled value, from the level whose window covers its whole footprint. Every loss
   is >= 0 and non-decreasing in d, so the sum of the losses of these values, with each
   point's own σᵢ², is a lower bound of J over the node; any partial sum is one too,
   which stops a bound as soon as it reaches the threshold.
3. **Threshold.** The work grows with the pruning threshold, and J* is not known. A
   first search on a quarter of the points (a spread prefix of their order), its
   threshold doubled until a leaf lies below it, gives poses whose full J bounds J*
   from above; the full search then runs once, pruning at that bound plus a margin.
4. **Runners-up.** Each root keeps its K best *mutually distinct* leaves (closer than
   ``nms_radius`` and ``nms_yaw`` is the same hypothesis), and prunes at the K-th of
   them, at ``best + margin`` and at the shared threshold, whichever is lowest. So the
   best pose's own neighbours do not crowd out the runners-up that the ambiguity check
   and the GUI need; every distinct pose below ``exact_below`` (>= J* + margin unless K
   were found below it) is exact. The margin defaults to what the ambiguity check can
   flag, ``-ln(ambiguity_ratio) / effective_points`` per point; if a round's threshold
   cut into it, one more round runs up to it. Greedy dives fill the list when fewer
   than K distinct poses lie below the threshold (`BnbResult.n_exact` counts the rest).
5. **Parallel and deterministic.** The roots (blocks of ``2^L`` cells times ``2^J``
   headings) are searched in parallel (Numba ``prange``, dynamic chunks of one root),
   each depth first, best child first, into its own output rows; the rows are merged
   serially with a fixed tie-break, and the threshold is shared only between kernel
   calls, so the result does not depend on the thread schedule or count.
6. **Free space.** Only free cells (inside ``region``) are leaves; an "any free cell in
   the block" pyramid skips every block without one before its bound is computed.

Headings are ``2π/T`` apart with ``T >= 2π r_max / res`` (a multiple of 2^J), so that no
point moves by more than one cell between neighbouring headings; leaves are cell
centres. The best leaf is the exact minimum of J over that grid (the tests check it
against scoring every leaf); each hypothesis then goes through `search.refine_grid`
from one cell and one heading step, as in the grid path.

Notes
-----
J is eq 10 of method.md with the configured loss and the per-point σᵢ² of eqs 11-13,
at the search's decimated points with σᵢ² widened by half a cell and half a heading step
(as the grid search widens it by half a grid step). For a node N the bound is

.. math:: \underline{J}(N) = \sum_i \rho\big(P_{p_i}[r_0 + \ell r_i, c_0 + \ell c_i],
          \sigma_i^2\big) \le \min_{q \in N} J(q)

with :math:`P_p` the level-p min-pooled field, :math:`(\ell r_i, \ell c_i)` the
top-left cell of point i's footprint over the node's headings and :math:`p_i` the level
that covers it (a point whose footprint exceeds the top level adds 0).
"""

from __future__ import annotations

import dataclasses
import math
import time
import weakref
from dataclasses import dataclass

import numba
import numpy as np

from . import kernels
from .errors import LocalizerError
from .field import DistanceField
from .hypotheses import non_maximum_suppression
from .model import ModelConfig, ScanPoints, costs_grid, grid_costs, poses_to_map
from .search import Progress, SearchCancelled, SearchConfig, SearchResult, refine_grid

__all__ = [
    "BnbResult",
    "HeadingTables",
    "Pyramid",
    "bnb_search",
    "branch_and_bound",
    "build_pyramid",
    "exhaustive_leaves",
    "free_pyramid",
    "heading_count",
    "heading_levels",
    "heading_tables",
    "search_points",
]

GOLDEN = 0.6180339887498949
CALLS_PER_ROUND = 4
SUB_POINTS_MIN = 24
QUANTA_PER_CELL = 8  # pooled distances are stored as uint8 multiples of res/8 (capped at 255)


@dataclass(frozen=True)
class Pyramid:
    """Min-pooled levels of one distance field.

    Attributes
    ----------
    levels : (L, H, W) uint8; ``levels[k-1, a, b] * quantum`` is the minimum of the
        padded field over rows ``a..a+2^k`` and columns ``b..b+2^k`` (truncated at the
        far edges), rounded down to a multiple of ``quantum`` and capped at 255 of them.
    outside : ``field.outside`` in the same units.
    quantum : metres per unit, ``resolution / QUANTA_PER_CELL``.
    """

    levels: np.ndarray
    outside: float
    quantum: float = 1.0

    @property
    def depth(self) -> int:
        """L, the number of pooled levels."""
        return int(self.levels.shape[0])

    @property
    def nbytes(self) -> int:
        """Memory held by the levels."""
        return int(self.levels.nbytes)


def build_pyramid(field: DistanceField, depth: int) -> Pyramid:
    """Min-pool ``field.distance`` over windows of ``2^k + 1`` cells, k = 1..depth.

    Each level is two separable van Herk / Gil-Werman passes over the field quantized
    down to uint8, O(cells) whatever the window. Rounding down keeps every pooled value a
    lower bound of the distances it pools; the cap (32 cells at 8 per cell) only loosens
    the bound of points farther than that from any wall.

    Examples
    --------
    >>> import numpy as np
    >>> from localizer.field import build_field
    >>> from localizer.maps import OccupancyMap
    >>> data = np.zeros((5, 5), np.int8); data[2, 2] = 100
    >>> p = build_pyramid(build_field(OccupancyMap(data, 1.0, (0.0, 0.0, 0.0)), pad_m=0.0), 1)
    >>> (p.levels[0, 0] * p.quantum).tolist()  # min over 3x3 windows from row 0
    [0.0, 0.0, 0.0, 1.0, 2.0]
    """
    if depth < 1:
        raise LocalizerError(f"pyramid depth must be >= 1, got {depth}")
    h, w = field.distance.shape
    quantum = field.resolution / QUANTA_PER_CELL
    base = np.empty((h, w), np.uint8)
    kernels._quantize_down(field.distance, base, quantum, 255)
    levels = np.empty((depth, h, w), np.uint8)
    tmp = np.empty((h, w), np.uint8)
    for k in range(1, depth + 1):
        window = (1 << k) + 1
        kernels._sliding_min_rows(base, tmp, window)
        kernels._sliding_min_cols(tmp, levels[k - 1], window)
    out_q = np.empty((1, 1), np.uint8)
    kernels._quantize_down(np.array([[field.outside]]), out_q, quantum, 255)
    return Pyramid(levels, float(out_q[0, 0]), quantum)


def free_pyramid(allowed: np.ndarray, depth: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """"Any allowed cell in the block" for blocks of ``2^k`` cells, k = 0..depth.

    Returns ``(flat, offsets, widths, heights)``: level k is the uint8 image
    ``flat[offsets[k]:offsets[k] + heights[k] * widths[k]]`` of ``heights[k] × widths[k]``
    blocks, block (i, j) covering map cells ``i 2^k .. (i+1) 2^k - 1`` (rows) and the same
    for columns; level 0 is ``allowed`` itself.
    """
    parts = [np.ascontiguousarray(allowed, dtype=np.uint8)]
    for _ in range(depth):
        prev = parts[-1]
        hp, wp = prev.shape
        padded = np.zeros((hp + hp % 2, wp + wp % 2), np.uint8)
        padded[:hp, :wp] = prev
        parts.append(padded.reshape(padded.shape[0] // 2, 2, padded.shape[1] // 2, 2).max(axis=(1, 3)))
    heights = np.array([p.shape[0] for p in parts], np.int64)
    widths = np.array([p.shape[1] for p in parts], np.int64)
    offsets = np.concatenate([[0], np.cumsum(heights * widths)[:-1]]).astype(np.int64)
    flat = np.ascontiguousarray(np.concatenate([p.ravel() for p in parts]))
    return flat, offsets, widths, heights


def heading_count(points: ScanPoints, resolution: float, cells: float = 1.0) -> int:
    """Headings T over 360° so that the farthest point moves at most ``cells`` cells."""
    r_max = float(np.max(np.hypot(points.xy[:, 0], points.xy[:, 1]))) if len(points) else 0.0
    r_max = max(r_max, resolution)
    return max(8, int(math.ceil(2.0 * math.pi * r_max / (cells * resolution))))


def heading_levels(n_min: int, depth: int) -> tuple[int, int]:
    """``(T, J)``: T >= ``n_min`` headings, a multiple of 2^J, with at least 8 heading roots."""
    top_j = int(max(0, min(depth, math.floor(math.log2(max(n_min, 1))) - 3)))
    step = 1 << top_j
    return int(math.ceil(n_min / step) * step), top_j


@dataclass(frozen=True)
class HeadingTables:
    """Per heading node, where each point lands and how far it moves (see `kernels`).

    Attributes
    ----------
    n_headings : T; heading t is ``t * 2π/T`` in the grid frame.
    top : J, the level of the heading roots (2^J headings each).
    offsets : (J + 2,) first row of each level, then the row count.
    lo_r, lo_c, span : (rows, N) int32.
    fr, fc : (T, N) bilinear fractions of each heading.
    """

    n_headings: int
    top: int
    offsets: np.ndarray
    lo_r: np.ndarray
    lo_c: np.ndarray
    span: np.ndarray
    fr: np.ndarray
    fc: np.ndarray

    @property
    def step(self) -> float:
        """The heading step [rad]."""
        return 2.0 * math.pi / self.n_headings


def heading_tables(px: np.ndarray, py: np.ndarray, resolution: float, n_headings: int, top: int) -> HeadingTables:
    """Tables of every heading node for levels 0..``top`` of ``n_headings`` headings."""
    if n_headings % (1 << top):
        raise LocalizerError(f"{n_headings} headings do not split into 2^{top} per root")
    counts = [n_headings >> j for j in range(top + 1)]
    offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    rows, n = int(offsets[-1]), len(px)
    lo_r = np.empty((rows, n), np.int32)
    lo_c = np.empty((rows, n), np.int32)
    span = np.empty((rows, n), np.int32)
    fr = np.empty((n_headings, n))
    fc = np.empty((n_headings, n))
    kernels._heading_tables(
        np.ascontiguousarray(px, dtype=np.float64), np.ascontiguousarray(py, dtype=np.float64),
        float(resolution), 2.0 * math.pi / n_headings, offsets, lo_r, lo_c, span, fr, fc,
    )
    return HeadingTables(n_headings, top, offsets, lo_r, lo_c, span, fr, fc)


_CACHE: dict[int, tuple[weakref.ref[DistanceField], Pyramid]] = {}


def _pyramid_for(field: DistanceField, depth: int) -> tuple[Pyramid, bool]:
    """The pyramid of ``field`` (built once per field and depth; the last two kept)."""
    key = id(field)
    hit = _CACHE.get(key)
    if hit is not None and hit[0]() is field and hit[1].depth == depth:
        return hit[1], False
    pyramid = build_pyramid(field, depth)
    while len(_CACHE) >= 2:
        _CACHE.pop(next(iter(_CACHE)))
    _CACHE[key] = (weakref.ref(field), pyramid)
    return pyramid, True


_FREE_CACHE: dict[tuple[int, object, int], tuple[weakref.ref[DistanceField], tuple[np.ndarray, ...]]] = {}


def _free_for(
    field: DistanceField, region: tuple[float, float, float, float] | None, depth: int
) -> tuple[np.ndarray, ...]:
    """The free-space pyramid of ``field`` within ``region`` (the last four kept)."""
    key = (id(field), region, depth)
    hit = _FREE_CACHE.get(key)
    if hit is not None and hit[0]() is field:
        return hit[1]
    free = free_pyramid(_allowed_mask(field, region), depth)
    while len(_FREE_CACHE) >= 4:
        _FREE_CACHE.pop(next(iter(_FREE_CACHE)))
    _FREE_CACHE[key] = (weakref.ref(field), free)
    return free


def _allowed_mask(field: DistanceField, region: tuple[float, float, float, float] | None) -> np.ndarray:
    allowed = np.asarray(field.free, dtype=bool)
    if region is not None:
        res = field.resolution
        u = ((np.arange(allowed.shape[1]) + 0.5) * res)[None, :]
        v = ((field.n_rows - np.arange(allowed.shape[0]) - 0.5) * res)[:, None]
        ox, oy, oyaw = field.origin
        c, s = math.cos(oyaw), math.sin(oyaw)
        x, y = ox + c * u - s * v, oy + s * u + c * v
        xmin, ymin, xmax, ymax = region
        allowed = allowed & (x >= xmin) & (x <= xmax) & (y >= ymin) & (y <= ymax)
    if not allowed.any():
        where = "inside the search region" if region is not None else "in the map"
        raise LocalizerError(f"no free cells {where}: nowhere for the robot to stand")
    return allowed


def _depth(field: DistanceField, config: SearchConfig) -> int:
    size = max(field.n_rows, field.n_cols)
    return int(max(1, min(config.bnb_depth, math.ceil(math.log2(max(size, 2))))))


def search_points(points: ScanPoints, config: SearchConfig, resolution: float) -> tuple[ScanPoints, int, int]:
    """The points that drive the search, T and J.

    ``config.bnb_points`` points, σ² widened by half a cell and half a heading step, in
    an order whose prefixes spread over the whole scan (so that a partial sum reaches
    the threshold early).
    """
    if len(points) == 0:
        raise LocalizerError("no scan points to search with")
    if not np.all(np.isfinite(points.xy)):
        raise LocalizerError("scan points must be finite")
    pts = points.decimate(config.bnb_points)
    n_min = heading_count(pts, resolution)
    n_headings, top_j = heading_levels(n_min, config.bnb_depth)
    pts = pts.inflated(resolution / 2, math.pi / n_headings)
    order = np.argsort((np.arange(len(pts)) * GOLDEN) % 1.0, kind="stable")
    return pts.subset(order), n_headings, top_j


def _max_cost(model: ModelConfig, pts: ScanPoints) -> float:
    """An upper bound of J for any pose (inf for the Gaussian loss)."""
    if model.loss == "truncated":
        return 0.5 * model.truncation**2 * len(pts)
    if model.loss == "mixture":
        return -math.log(model.random_weight) * len(pts)
    return math.inf


def _distinct(poses: np.ndarray, cost: np.ndarray, config: SearchConfig, k: int) -> tuple[np.ndarray, float]:
    keep = non_maximum_suppression(poses, cost, config.nms_radius, config.nms_yaw, k)
    tau = float(cost[keep[-1]]) if len(keep) >= k else math.inf
    return keep, tau


@dataclass(frozen=True)
class BnbResult:
    """The leaves that the branch and bound found, before refinement.

    Attributes
    ----------
    poses : (K, 3) grid-frame poses (cell centres, headings ``t * step``), best first.
    cost : (K,) J of each at the search points.
    step : the heading step [rad].
    n_exact : how many of the first poses are exact (the rest come from dives).
    exact_below : every distinct pose with J below this was searched exactly.
    lookups : pooled reads plus point samples.
    timing : ``pyramid_s``, ``coarse_s`` and the ``bnb_*`` counters.
    """

    poses: np.ndarray
    cost: np.ndarray
    step: float
    n_exact: int
    exact_below: float
    lookups: int
    timing: dict[str, float]


@dataclass
class _Stats:
    lookups: int = 0
    nodes: int = 0
    leaves: int = 0
    searched: int = 0
    rounds: int = 0
    per_level: np.ndarray | None = None

    def add(self, counters: np.ndarray) -> None:
        self.lookups += int(counters[:, 0].sum() + counters[:, 1].sum())
        self.nodes += int(counters[:, 2].sum())
        self.leaves += int(counters[:, 3].sum())
        level = counters[:, 4:].sum(axis=0)
        self.per_level = level if self.per_level is None else self.per_level + level


def _kernel_args(field: DistanceField, pyramid: Pyramid, tables: HeadingTables, pts: ScanPoints,
                 model: ModelConfig, free: tuple[np.ndarray, ...], depth: int,
                 roots: tuple[np.ndarray, np.ndarray, np.ndarray]) -> tuple[object, ...]:
    return (pyramid.levels, field.distance, field.pad, field.n_rows, field.n_cols, field.outside,
            pyramid.outside, tables.offsets, tables.lo_r, tables.lo_c, tables.span, tables.fr, tables.fc,
            np.ascontiguousarray(0.5 / pts.sigma2), model.loss_id, float(model.loss_param), *free, depth,
            tables.top, *roots)


def _rounds(
    args: tuple[object, ...], quantum: float, n_roots: int, tau: float, schedule: bool, margin: float,
    worst: float, config: SearchConfig, nms_cells: tuple[float, float], to_poses: object, stats: _Stats,
    progress: Progress | None, span: tuple[float, float],
) -> tuple[np.ndarray, np.ndarray, float]:
    """Search rounds below every root: ``(poses, cost, exact_below)`` of distinct leaves.

    With ``schedule``, a round that finds no leaf doubles ``tau`` (J* lay above it);
    without, ``tau`` must already be >= J*. A round whose threshold cut runners-up within
    ``margin`` of the best is followed by one more up to there.
    """
    order = np.arange(n_roots, dtype=np.int64)
    res_rad2, yaw_steps = nms_cells
    k_max = config.top_k
    cand_poses = np.empty((0, 3))
    cand_cost = np.empty(0)
    rounds = 0
    while True:
        rounds += 1
        stats.rounds += 1
        tau_run = tau if tau < worst else math.inf
        # a few calls per round, for progress and cancel; the threshold is shared between
        # calls only, so the result does not depend on the thread schedule
        for n_call, tasks in enumerate(np.array_split(order, CALLS_PER_ROUND)):
            tasks = np.ascontiguousarray(tasks)
            if len(tasks):
                stats.searched += len(tasks)
                out_c, out_r, out_k, out_t, counters = kernels._bnb_batch(
                    *args, tasks, tau_run, margin, k_max, res_rad2, yaw_steps, quantum
                )
                stats.add(counters)
                jj, qq = np.nonzero(np.isfinite(out_c))
                if len(jj):
                    new = to_poses(out_r[jj, qq], out_k[jj, qq], out_t[jj, qq])  # type: ignore[operator]
                    cand_poses = np.vstack([cand_poses, new])
                    cand_cost = np.concatenate([cand_cost, out_c[jj, qq]])
                    keep, tau_k = _distinct(cand_poses, cand_cost, config, k_max)
                    cand_poses, cand_cost = cand_poses[keep], cand_cost[keep]
                    tau_run = min(tau_run, tau_k, float(cand_cost[0]) + margin)
            done = 1.0 - 0.5**rounds * (1.0 - (n_call + 1) / CALLS_PER_ROUND)
            _report(progress, span[0] + (span[1] - span[0]) * done, "branch and bound")
        if math.isinf(tau_run):
            break
        if not len(cand_cost):
            if not schedule:
                break
            tau *= 2.0  # J* lies above this round's threshold
            continue
        goal = min(float(cand_cost[0]) + margin, worst)
        full = len(cand_cost) >= k_max and cand_cost[k_max - 1] <= tau_run
        if full or tau_run >= goal:
            break
        tau = goal  # runners-up up to J* + margin were cut by this round's threshold
    return cand_poses, cand_cost, float(tau_run)


def branch_and_bound(
    field: DistanceField,
    points: ScanPoints,
    model: ModelConfig,
    config: SearchConfig,
    progress: Progress | None = None,
) -> BnbResult:
    """Up to ``top_k`` distinct leaves of lowest J, over all free cells and 360°.

    The best leaf is the exact minimum of J (at the `search_points`) over every allowed
    cell centre and the T headings; the runners-up are exact below
    ``BnbResult.exact_below``. See the module notes.

    J* is unknown before the search, and the work grows with the threshold. A first
    search on a quarter of the points (a spread prefix of their order), with a
    threshold doubled until a leaf lies below it, finds poses whose full J is an upper
    bound of J*; the full search then runs once, pruning at that bound plus the margin.
    """
    timing: dict[str, float] = {}
    t0 = time.perf_counter()
    depth = _depth(field, config)
    pyramid, built = _pyramid_for(field, depth)
    free = _free_for(field, config.region, depth)
    freep, foff, fw, fh = free
    timing["pyramid_s"] = time.perf_counter() - t0 if built else 0.0

    t1 = time.perf_counter()
    res = field.resolution
    pts, n_t, top_j = search_points(points, config, res)
    tables = heading_tables(pts.xy[:, 0], pts.xy[:, 1], res, n_t, top_j)
    top = freep[foff[depth] : foff[depth] + fh[depth] * fw[depth]].reshape(fh[depth], fw[depth])
    br, bc = np.nonzero(top)
    n_ang = n_t >> top_j
    roots = (
        np.ascontiguousarray(np.repeat(br.astype(np.int64) << depth, n_ang)),
        np.ascontiguousarray(np.repeat(bc.astype(np.int64) << depth, n_ang)),
        np.ascontiguousarray(np.tile(np.arange(n_ang, dtype=np.int64), len(br))),
    )
    n_roots = len(roots[0])
    step = tables.step
    stats = _Stats()

    def to_poses(r: np.ndarray, c: np.ndarray, t: np.ndarray) -> np.ndarray:
        return np.column_stack([(c + 0.5) * res, (field.n_rows - r - 0.5) * res, t * step])

    per_point = config.bnb_margin
    if per_point is None:
        per_point = -math.log(config.ambiguity_ratio) / config.effective_points
    nms = ((config.nms_radius / res) ** 2, config.nms_yaw / step)
    _report(progress, 0.02, "branch and bound")

    # 1. a quarter of the points: cheap rounds that find the pose of least J on them (no
    #    margin: only an incumbent is wanted, the full search below is exact on its own)
    n_sub = min(len(pts), max(SUB_POINTS_MIN, len(pts) // 4))
    sub = pts.subset(np.arange(n_sub))
    sub_tables = dataclasses.replace(
        tables, lo_r=np.ascontiguousarray(tables.lo_r[:, :n_sub]), lo_c=np.ascontiguousarray(tables.lo_c[:, :n_sub]),
        span=np.ascontiguousarray(tables.span[:, :n_sub]), fr=np.ascontiguousarray(tables.fr[:, :n_sub]),
        fc=np.ascontiguousarray(tables.fc[:, :n_sub]),
    )
    sub_args = _kernel_args(field, pyramid, sub_tables, sub, model, free, depth, roots)
    with numba.parallel_chunksize(1):
        sub_poses, _, _ = _rounds(
            sub_args, pyramid.quantum, n_roots, config.bnb_tau_start * n_sub, True,
            0.0, _max_cost(model, sub), config, nms, to_poses, stats, progress, (0.02, 0.3),
        )
    timing["bnb_sub_rounds"] = float(stats.rounds)
    timing["bnb_sub_lookups"] = float(stats.lookups)

    # 2. the full J of those poses bounds J*: one full search from there
    args = _kernel_args(field, pyramid, tables, pts, model, free, depth, roots)
    picks = np.unique(np.linspace(0, n_roots - 1, min(n_roots, config.bnb_dives)).astype(np.int64))
    _, dive_leaf, reads = kernels._bnb_dives(*args, np.ascontiguousarray(picks), pyramid.quantum)
    stats.lookups += int(reads.sum())
    incumbent = math.inf
    for pose in sub_poses:
        r = int(round(field.n_rows - pose[1] / res - 0.5))
        c = int(round(pose[0] / res - 0.5))
        t = int(round(pose[2] / step)) % n_t
        value = kernels._node_value(
            pyramid.levels, field.distance, field.pad, field.outside, pyramid.outside, tables.offsets,
            tables.lo_r, tables.lo_c, tables.span, tables.fr, tables.fc, args[13], model.loss_id,
            float(model.loss_param), 0, 0, r, c, t, pyramid.quantum,
        )
        incumbent = min(incumbent, float(value))
    stats.lookups += len(sub_poses) * len(pts)
    margin = per_point * len(pts)
    worst = _max_cost(model, pts)
    with numba.parallel_chunksize(1):
        cand_poses, cand_cost, exact_below = _rounds(
            args, pyramid.quantum, n_roots, (incumbent + margin) * (1 + 1e-12) + 1e-12, True, margin, worst,
            config, nms, to_poses,
            stats, progress, (0.3, 0.8),
        )
    n_exact = len(cand_cost)
    found = np.nonzero(np.isfinite(dive_leaf[:, 0]))[0]
    if len(cand_cost) < config.top_k and len(found):
        extra_poses = to_poses(dive_leaf[found, 1], dive_leaf[found, 2], dive_leaf[found, 3])
        all_poses = np.vstack([cand_poses, extra_poses])
        all_cost = np.concatenate([cand_cost, dive_leaf[found, 0]])
        keep, _ = _distinct(all_poses, all_cost, config, config.top_k)
        cand_poses, cand_cost = all_poses[keep], all_cost[keep]
    if not len(cand_cost):
        raise LocalizerError("branch and bound found no pose (no free cell could be scored)")
    timing["coarse_s"] = time.perf_counter() - t1
    timing["bnb_exact_below"] = exact_below
    timing["bnb_incumbent"] = incumbent
    timing["bnb_headings"] = float(n_t)
    timing["bnb_roots"] = float(n_roots)
    timing["bnb_searched_roots"] = float(stats.searched)
    timing["bnb_rounds"] = float(stats.rounds)
    timing["bnb_exact_hypotheses"] = float(n_exact)
    timing["bnb_nodes"] = float(stats.nodes)
    timing["bnb_leaves"] = float(stats.leaves)
    timing["bnb_best_cost"] = float(cand_cost[0])
    if stats.per_level is not None:
        for k, count in enumerate(stats.per_level):
            timing[f"bnb_nodes_l{k}"] = float(count)
    return BnbResult(cand_poses, cand_cost, step, n_exact, exact_below, stats.lookups, timing)


def exhaustive_leaves(
    field: DistanceField, points: ScanPoints, model: ModelConfig, config: SearchConfig, chunk: int = 16
) -> tuple[np.ndarray, float, int]:
    """The reference that `branch_and_bound` must match: J at *every* leaf, the minimum kept.

    Scores every allowed cell centre at every one of the T headings with the same
    search points (`model.grid_costs`, the grid search's kernel). Returns the grid-frame
    pose of the first minimum (heading-major order), its J, and the point samples used.
    Slow by design: T x cells x N samples.
    """
    res = field.resolution
    pts, n_t, _ = search_points(points, config, res)
    rows, cols = np.nonzero(_allowed_mask(field, config.region))
    positions = np.column_stack([(cols + 0.5) * res, (field.n_rows - rows - 0.5) * res])
    thetas = np.arange(n_t) * (2.0 * math.pi / n_t)
    best, best_pose = math.inf, np.zeros(3)
    for start in range(0, n_t, chunk):
        J = grid_costs(field, pts, model, positions, thetas[start : start + chunk])
        flat = int(np.argmin(J))
        t, m = divmod(flat, len(positions))
        if J[t, m] < best:
            best = float(J[t, m])
            best_pose = np.array([positions[m, 0], positions[m, 1], thetas[start + t]])
    return best_pose, best, int(n_t) * len(positions) * len(pts)


def bnb_search(
    field: DistanceField,
    points: ScanPoints,
    model: ModelConfig,
    config: SearchConfig,
    progress: Progress | None = None,
) -> SearchResult:
    """Top-K distinct poses of lowest J over all free cells and 360°, then refined.

    Parameters
    ----------
    field : the distance field; its pyramid is built on first use and cached.
    points : base-frame scan points; ``config.bnb_points`` of them drive the search.
    model : the observation model (loss, σ²).
    config : search parameters (``method`` is not read here).
    progress : ``progress(fraction, stage)``; returning ``False`` cancels.

    Returns
    -------
    SearchResult with map-frame poses best first. Its ``timing`` has ``pyramid_s``
    (0 when cached), ``coarse_s`` (the branch and bound), ``refine_s``, ``search_s``
    and the counters ``bnb_headings``, ``bnb_roots``, ``bnb_nodes``, ``bnb_leaves``.
    """
    t0 = time.perf_counter()
    found = branch_and_bound(field, points, model, config, progress)
    timing = dict(found.timing)
    t2 = time.perf_counter()
    fine = points.decimate(config.fine_points)
    refined, n_eval = refine_grid(
        field, fine, model, found.poses, field.resolution, found.step, config.bnb_refine_levels
    )
    final_cost = costs_grid(field, fine, model, refined)
    lookups = found.lookups + (n_eval + len(refined)) * len(fine)
    _report(progress, 0.95, "refine")
    final = non_maximum_suppression(refined, final_cost, config.nms_radius, config.nms_yaw, config.top_k)
    timing["refine_s"] = time.perf_counter() - t2
    timing["search_s"] = time.perf_counter() - t0
    return SearchResult(
        poses_to_map(field, refined[final]),
        final_cost[final],
        timing,
        int(timing["bnb_nodes"] + timing["bnb_leaves"]) + n_eval + len(refined),
        lookups,
    )


def _report(progress: Progress | None, fraction: float, stage: str) -> None:
    if progress is not None and progress(fraction, stage) is False:
        raise SearchCancelled("search cancelled")
