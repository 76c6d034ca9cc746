"""The seed's coarse grid and ×2 refinement (method.md §6, ``--method grid``).

Candidate positions lie only in free space; σ² is inflated by the half-step of the grid so
that the coarse grid cannot step over the true basin.
"""

from __future__ import annotations

import math
import time

import numpy as np

from .. import frames
from .._types import BoolArray, FloatArray
from ..errors import MapError
from ..hypotheses import HypothesisConfig
from ..model import ModelConfig, ScanPoints, grid_costs
from ..prepared import PreparedMap
from ..rank import RayRanker
from ..stats import SearchStats
from .common import Progress, SearchResult, rank_refined, refine_grid, report
from .config import GridConfig, SearchConfig, check_grid_poses


def candidate_positions(frame: frames.GridFrame, step: float, allowed: BoolArray) -> FloatArray:
    """Grid-frame (u, v) of one position per coarse block that holds allowed cells.

    Each block of ``step`` × ``step`` metres contributes its allowed cell nearest to the
    centroid of its allowed cells: a corridor narrower than a block is not missed, and the
    position is never in a wall even when a wall splits the block.
    """
    rows, cols = np.nonzero(allowed)
    if len(rows) == 0:
        raise MapError("no free cells in the search region: nowhere for the robot to stand")
    u, v = frames.cell_to_grid(frame, rows, cols)
    bu = np.floor(u / step).astype(np.int64)
    bv = np.floor(v / step).astype(np.int64)
    block = (bv - bv.min()) * (int(bu.max() - bu.min()) + 1) + (bu - bu.min())
    _, inverse, counts = np.unique(block, return_inverse=True, return_counts=True)
    cu = np.bincount(inverse, weights=u) / counts
    cv = np.bincount(inverse, weights=v) / counts
    d2 = (u - cu[inverse]) ** 2 + (v - cv[inverse]) ** 2
    order = np.lexsort((d2, inverse))
    first = order[np.r_[0, np.flatnonzero(np.diff(inverse[order])) + 1]]
    return np.ascontiguousarray(np.stack([u[first], v[first]], axis=1))


def grid_search(
    prepared: PreparedMap,
    points: ScanPoints,
    model: ModelConfig,
    search: SearchConfig,
    grid: GridConfig,
    hypotheses: HypothesisConfig,
    ranker: RayRanker | None = None,
    progress: Progress | None = None,
) -> SearchResult:
    """The seed's coarse-to-fine search (§6): coarse grid, then ×2 refinement levels.

    With a ``ranker``, the refined poses are ranked by the combined cost of
    `localizer.rank`; the grid method proves nothing, so ``certified`` is false.
    """
    field = prepared.field
    timing: dict[str, float] = {}
    t0 = time.perf_counter()
    allowed = prepared.allowed(search.region)
    positions = candidate_positions(field.frame, grid.xy_step, allowed)
    thetas = np.arange(0.0, 2.0 * math.pi - 1e-12, grid.yaw_step)
    check_grid_poses(len(positions), len(thetas), grid)
    coarse = points.decimate(grid.coarse_points).inflated(grid.xy_step / 2, grid.yaw_step / 2)
    chunks = np.array_split(np.arange(len(thetas)), min(len(thetas), 16))
    J = np.empty((len(thetas), len(positions)))
    for n, chunk in enumerate(chunks):
        J[chunk] = grid_costs(field, coarse, model, positions, thetas[chunk])
        report(progress, 0.8 * (n + 1) / len(chunks), "coarse grid")
    evaluations = J.size
    timing["coarse_s"] = time.perf_counter() - t0

    t1 = time.perf_counter()
    flat = J.ravel()
    n_pre = min(flat.size, max(50 * grid.refine_count, 2000))
    pre = np.argpartition(flat, n_pre - 1)[:n_pre]
    t_idx, m_idx = np.divmod(pre, len(positions))
    seeds = np.column_stack([positions[m_idx], thetas[t_idx]])
    keep = hypotheses.distinct(seeds, flat[pre], grid.refine_count)
    fine = points.decimate(search.fine_points)
    refined, n_eval = refine_grid(
        field, fine, model, seeds[keep], grid.xy_step, grid.yaw_step, grid.levels, allowed=allowed
    )
    evaluations += n_eval
    pool = max(ranker.config.pool if ranker is not None else search.top_k, search.top_k)
    ranked = rank_refined(field, fine, model, refined, ranker, hypotheses, search.top_k, pool)
    report(progress, 0.95, "refine")
    timing["refine_s"] = time.perf_counter() - t1
    timing["search_s"] = time.perf_counter() - t0
    lookups = J.size * len(coarse) + (n_eval + len(refined)) * len(fine)
    return SearchResult(
        frames.poses_grid_to_map(field.frame, refined[ranked.order]), ranked.cost, fine, timing,
        SearchStats(evaluations, lookups), ranked.combined, ranked.beams, False, ranked.flat,
    )
