r"""Exact global search by branch and bound over translation and heading (``--method bnb``).

The grid search (`localizer.search.grid`) scores a coarse grid and refines the best
poses; it can step over a narrow basin. This module finds the pose of lowest J on the
grid of *every* free map cell and a set of headings (`localizer.search.headings`: the
point at the 80th percentile of the ranges moves one cell per heading step),
exactly, without scoring most of it, after the multi-level search of Cartographer's
FastCorrelativeScanMatcher2D (Hess et al. 2016, §V):

1. **Pyramid.** Min-pooled copies of the distance field, one per level p = 1..L, where
   level p holds the minimum over windows of ``2^p + 1`` cells (`localizer.pyramid`,
   built once per map by the `PreparedMap`). The extra cell covers the bilinear
   footprint: the pooled value under a point is at most what bilinear sampling reads
   anywhere in the window.
2. **Nodes and bounds.** A node is a block of ``2^k x 2^k`` cells times ``2^j``
   consecutive headings. Over the node's headings a point at range r stays within
   ``r α`` of its position at the mid heading (α the half-width), so each point reads
   one pooled value, from the level whose window covers its whole footprint. Every loss
   is >= 0 and non-decreasing in d, so the sum of the losses of these values, with each
   point's own σᵢ², is a lower bound of J over the node; any partial sum is one too,
   which stops a bound as soon as it reaches the threshold.
3. **Threshold.** The work grows with the pruning threshold, and J* is not known. A
   first search on an eighth of the points (a spread prefix of their order), its
   threshold doubled until a leaf lies below it, gives poses whose full J bounds J*
   from above; the full search then runs once, pruning at that bound plus a margin.
4. **Runners-up.** Each root keeps its K best *mutually distinct* leaves (the rule of
   `HypothesisConfig.distinct`), and prunes at the K-th of them, at ``best + margin``
   and at the shared threshold, whichever is lowest. So the best pose's own neighbours
   do not crowd out the runners-up that the ambiguity check and the GUI need; every
   distinct pose below ``exact_below`` (>= J* + margin unless K were found below it) is
   exact. The margin defaults to what the ambiguity check can flag
   (`HypothesisConfig.default_margin` per point); if a round's threshold cut into it,
   one more round runs up to it. Greedy dives fill the list when fewer than K distinct
   poses lie below the threshold (`BnbResult.n_exact` counts the rest); they run only then.
5. **Parallel and deterministic.** The roots (blocks of ``2^L`` cells times ``2^J``
   headings) are searched in parallel (`localizer.kernels.threads`: interleaved shares
   of the roots, taken by the threads one after another), each depth first, best child
   first, into its own output rows; the rows are merged serially with a fixed
   tie-break, and the threshold is shared only between kernel calls, so the result does
   not depend on the thread schedule or count.
6. **Free space.** Only free cells (inside ``region``) are leaves; an "any free cell in
   the block" pyramid skips every block without one before its bound is computed.

Leaves are cell centres. The best leaf is the exact minimum of J over that grid (the
tests check it against `localizer.search.exhaustive.exhaustive_leaves`); each hypothesis then goes through
`refine_grid` from one cell and one heading step, as in the grid path.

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

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from .. import frames
from .._types import FloatArray, IntArray
from ..errors import LocalizerError
from ..hypotheses import HypothesisConfig
from ..kernels.bnb import _bnb_dives, _node_value
from ..model import ModelConfig, ScanPoints
from ..prepared import PreparedMap
from ..rank import RayRanker
from ..stats import BnbStats, SearchStats
from .common import Progress, SearchResult, is_flat, rank_refined, refine_grid, report
from .config import BnbConfig, SearchConfig
from .headings import heading_tables, search_points
from .tree import Counters, Roots, Tree, distinct, problem, rounds

SUB_POINTS_MIN = 24
#: The incumbent's search takes this fraction of the points (1/8: see docs/benchmark.md).
SUB_FRACTION = 8


def tree_depth(prepared: PreparedMap, config: BnbConfig) -> int:
    """Pooled levels for this map: ``config.depth``, or fewer on a small map."""
    size = max(prepared.frame.n_rows, prepared.frame.n_cols)
    return int(max(1, min(config.depth, math.ceil(math.log2(max(size, 2))))))


def _max_cost(model: ModelConfig, n_points: int) -> float:
    """An upper bound of J for any pose (inf for the Gaussian loss)."""
    if model.loss == "truncated":
        return 0.5 * model.truncation**2 * n_points
    if model.loss == "mixture":
        return -math.log(model.random_weight) * n_points
    return math.inf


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
    stats : the tree's counters.
    points : the search points the costs are over.
    timing : ``pyramid_s``, ``coarse_s`` and ``sub_s`` (its sub-search on an eighth of the points).
    """

    poses: FloatArray
    cost: FloatArray
    step: float
    n_exact: int
    exact_below: float
    lookups: int
    stats: BnbStats
    points: ScanPoints
    timing: dict[str, float] = field(default_factory=dict)


def branch_and_bound(
    prepared: PreparedMap,
    points: ScanPoints,
    model: ModelConfig,
    search: SearchConfig,
    config: BnbConfig,
    hypotheses: HypothesisConfig,
    progress: Progress | None = None,
    pool: int | None = None,
    extra: Callable[[ScanPoints, FloatArray], float] | None = None,
    extra_cap: float = math.inf,
    incumbents: FloatArray | None = None,
) -> BnbResult:
    """Up to ``pool`` (default ``search.top_k``) distinct leaves of lowest J, over all free
    cells and 360°.

    The best leaf is the exact minimum of J (at the `search_points`) over every allowed
    cell centre and the T headings; the runners-up are exact below
    ``BnbResult.exact_below``. See the module notes.

    ``extra(points, poses)`` (the ray model's cost, >= 0) widens the search: with the
    incumbent q₀ (the sub-search's best, on an eighth of the points), every distinct leaf with
    J <= J(q₀) + extra(q₀) is searched exactly (up to ``pool`` of them), at most
    ``extra_cap`` per point above J(q₀), so that the pool holds the leaf of least
    J + extra whenever it is certified (`bnb_search`). Each better leaf q that the search
    finds lowers that bound to J(q) + extra(q) (capped alike), never below J* + margin.

    ``incumbents`` (grid-frame poses, at least one) replaces the sub-search: their full J
    bounds J* instead. The result is as exact; only the work changes (with J*'s own pose,
    it is the least work this tree can do: `scripts/search_floor.py`).
    """
    timing: dict[str, float] = {}
    t0 = time.perf_counter()
    depth = tree_depth(prepared, config)
    cached = prepared.has_pyramid(depth)
    prepared.pyramid(depth)
    free = prepared.free_pyramid(search.region, depth)
    if not free.level(0).any():
        where = "inside the search region" if search.region is not None else "in the map"
        raise LocalizerError(f"no free cells {where}: nowhere for the robot to stand")
    timing["pyramid_s"] = 0.0 if cached else time.perf_counter() - t0

    t1 = time.perf_counter()
    frame = prepared.frame
    res = frame.resolution
    pts, n_t, top_j = search_points(points, config, res, prepared.field.reach)
    tables = heading_tables(pts.xy[:, 0], pts.xy[:, 1], res, n_t, top_j)
    br, bc = np.nonzero(free.level(depth))
    n_ang = n_t >> top_j
    roots = Roots(
        depth, top_j,
        np.ascontiguousarray(np.repeat(br.astype(np.int64) << depth, n_ang)),
        np.ascontiguousarray(np.repeat(bc.astype(np.int64) << depth, n_ang)),
        np.ascontiguousarray(np.tile(np.arange(n_ang, dtype=np.int64), len(br))),
    )
    n_roots = len(roots.r)
    step = tables.step
    counters = Counters()

    def to_poses(r: IntArray, c: IntArray, t: IntArray) -> FloatArray:
        u, v = frames.cell_to_grid(frame, r, c)
        return np.column_stack([u, v, t * step])

    per_point = config.margin if config.margin is not None else hypotheses.default_margin
    nms = hypotheses.in_cells(res, step)
    report(progress, 0.02, "branch and bound")

    # 1. an eighth of the points: cheap rounds that find the pose of least J on them (no
    #    margin: only an incumbent is wanted, the full search below is exact on its own)
    k_root = search.top_k
    pool = k_root if pool is None else max(pool, k_root)
    if incumbents is None:
        n_sub = min(len(pts), max(SUB_POINTS_MIN, len(pts) // SUB_FRACTION))
        sub = pts.subset(np.arange(n_sub))
        sub_tree = Tree(problem(prepared, sub, tables.first_points(n_sub), model, search.region, roots),
                        n_roots, k_root, k_root, nms, hypotheses, to_poses)
        sub_poses, sub_cost, _ = rounds(sub_tree, config.tau_start * n_sub, True, 0.0, _max_cost(model, len(sub)),
                                        counters, progress, (0.02, 0.3))
    else:  # J >= 0 is the only lower bound of J* then
        sub_poses, sub_cost = np.atleast_2d(np.asarray(incumbents, float)), np.zeros(1)
        if not (sub_poses.ndim == 2 and sub_poses.shape[1] == 3 and len(sub_poses) and np.isfinite(sub_poses).all()):
            raise LocalizerError("incumbents must be finite (x, y, yaw) grid-frame poses, one per row")
    rows, cols = frames.cell_containing(frame, sub_poses[:, 0], sub_poses[:, 1])
    if not frames.on_map(frame, rows, cols).all():  # only given incumbents can lie off it
        raise LocalizerError("an incumbent pose lies off the map")
    sub_rounds, sub_lookups = counters.rounds, counters.lookups
    timing["sub_s"] = time.perf_counter() - t1

    # 2. the full J of those poses bounds J*: one full search from there
    tree = Tree(problem(prepared, pts, tables, model, search.region, roots),
                n_roots, k_root, pool, nms, hypotheses, to_poses)
    incumbent, incumbent_pose = math.inf, None
    for pose, r, c in zip(sub_poses, rows, cols, strict=True):
        t = int(round(pose[2] / step)) % n_t
        value = float(_node_value(tree.problem, 0, 0, int(r), int(c), t))
        if value < incumbent:
            incumbent, incumbent_pose = value, pose
    counters.lookups += len(sub_poses) * len(pts)
    margin = per_point * len(pts)
    worst = _max_cost(model, len(pts))
    tau0 = (incumbent + margin) * (1 + 1e-12) + 1e-12
    target, kernel_margin = -math.inf, margin
    retarget = None
    if extra is not None and incumbent_pose is not None:

        def retarget(pose: FloatArray, cost: float) -> float:
            # every leaf that could beat q by J + extra has J below J(q) + extra(q)
            return cost + min(float(extra(pts, pose[None, :])), extra_cap * len(pts))

        # the sub-search minimum is <= J*, so each root keeps what lies below the target;
        # each better leaf the search finds lowers it (`rounds`)
        target = retarget(incumbent_pose, incumbent)
        tau0 = max(tau0, target * (1 + 1e-12) + 1e-12)
        kernel_margin = max(margin, tau0 - float(sub_cost[0]))
    cand_poses, cand_cost, exact_below = rounds(
        tree, tau0, True, margin, worst, counters, progress, (0.3, 0.8), target, kernel_margin, retarget,
    )
    n_exact = len(cand_cost)
    if n_exact < search.top_k and config.dives:  # too few below the threshold: dives fill the list
        picks = np.unique(np.linspace(0, n_roots - 1, min(n_roots, config.dives)).astype(np.int64))
        _, dive_leaf, reads = _bnb_dives(tree.problem, np.ascontiguousarray(picks))
        counters.lookups += int(reads.sum())
        found = np.nonzero(np.isfinite(dive_leaf[:, 0]))[0]
        if len(found):
            extra_poses = to_poses(dive_leaf[found, 1], dive_leaf[found, 2], dive_leaf[found, 3])
            all_poses = np.vstack([cand_poses, extra_poses])
            all_cost = np.concatenate([cand_cost, dive_leaf[found, 0]])
            keep, _ = distinct(tree, all_poses, all_cost)
            cand_poses, cand_cost = all_poses[keep], all_cost[keep]
    if not len(cand_cost):
        raise LocalizerError("branch and bound found no pose (no free cell could be scored)")
    timing["coarse_s"] = time.perf_counter() - t1
    stats = BnbStats(
        headings=n_t, roots=n_roots, searched_roots=counters.searched, rounds=counters.rounds,
        sub_rounds=sub_rounds, sub_lookups=sub_lookups, exact_hypotheses=n_exact, exact_below=exact_below,
        incumbent=incumbent, nodes=counters.nodes, leaves=counters.leaves, best_cost=float(cand_cost[0]),
        nodes_per_level=tuple(int(v) for v in counters.per_level) if counters.per_level is not None else (),
    )
    return BnbResult(cand_poses, cand_cost, step, n_exact, exact_below, counters.lookups, stats, pts, timing)


def bnb_search(
    prepared: PreparedMap,
    points: ScanPoints,
    model: ModelConfig,
    search: SearchConfig,
    config: BnbConfig,
    hypotheses: HypothesisConfig,
    ranker: RayRanker | None = None,
    progress: Progress | None = None,
) -> SearchResult:
    """Top-K distinct poses of lowest cost over all free cells and 360°, then refined.

    Without a ``ranker`` the cost is J, and the K poses are the branch and bound's.
    With one, the branch and bound hands a pool of ``ranker.config.pool`` distinct
    leaves to the ray model, which re-ranks them by the combined cost C >= J
    (`localizer.rank`); when the pool's best C lies above what the tree searched
    exactly, the tree is searched again up to there (at most ``ranker.config.max_margin``
    per point above J*), so that the pool holds the leaf of least C. The best leaves by
    C are refined, and the result ranks them by C at the fine points.

    Parameters
    ----------
    prepared : the map; its pyramids are built on first use and kept there.
    points : base-frame scan points; ``config.points`` of them drive the search and
        ``search.fine_points`` the refinement.
    model : the observation model (loss, σ²).
    search, config, hypotheses : region and top-K; the tree; the distinctness rule.
    ranker : the second stage, or ``None``.
    progress : ``progress(fraction, stage)``; returning ``False`` cancels.

    Returns
    -------
    SearchResult with map-frame poses best first. Its ``timing`` has ``pyramid_s``
    (0 when cached), ``coarse_s`` (the branch and bound), ``rank_s``, ``refine_s`` and
    ``search_s``.
    """
    t0 = time.perf_counter()
    field_ = prepared.field
    top_k = search.top_k
    certified = True
    if ranker is None:
        found = branch_and_bound(prepared, points, model, search, config, hypotheses, progress)
        seeds = found.poses
        t1 = time.perf_counter()
    else:
        def extra(pts: ScanPoints, poses: FloatArray) -> float:
            return float(ranker.extra_cost(ranker.counts(pts, poses))[0])

        found = branch_and_bound(prepared, points, model, search, config, hypotheses, progress,
                                 pool=ranker.config.pool, extra=extra, extra_cap=ranker.config.max_margin)
        t1 = time.perf_counter()
        combined = found.cost + ranker.extra_cost(ranker.counts(found.points, found.poses))
        certified = float(combined.min()) <= found.exact_below
        order = hypotheses.distinct(found.poses, combined, min(len(combined), 2 * top_k))
        seeds = found.poses[order]
    pool_size = ranker.config.pool if ranker is not None else top_k
    flat = is_flat(found.cost, max(pool_size, top_k), hypotheses.default_margin * len(found.points))
    timing = dict(found.timing)
    timing["rank_s"] = time.perf_counter() - t1
    t2 = time.perf_counter()
    fine = points.decimate(search.fine_points)
    allowed = prepared.allowed(search.region) if search.region is not None else None
    refined, n_eval = refine_grid(field_, fine, model, seeds, field_.resolution, found.step, config.refine_levels,
                                  allowed=allowed)
    ranked = rank_refined(field_, fine, model, refined, ranker, hypotheses, top_k)
    lookups = found.lookups + (n_eval + len(refined)) * len(fine)
    report(progress, 0.95, "refine")
    timing["refine_s"] = time.perf_counter() - t2
    timing["search_s"] = time.perf_counter() - t0
    evaluations = found.stats.nodes + found.stats.leaves + n_eval + len(refined)
    return SearchResult(
        frames.poses_grid_to_map(field_.frame, refined[ranked.order]), ranked.cost, fine, timing,
        SearchStats(evaluations, lookups, found.stats), ranked.combined, ranked.beams, certified, flat,
    )
