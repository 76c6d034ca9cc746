"""What both search methods share: the result, progress and cancel, and the
local grid descent that refines every hypothesis (and a user's clicked guess).

All work happens in the grid frame G (`localizer.frames`); poses go back to the map
frame at the end.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from .. import frames
from .._types import BoolArray, FloatArray, IntArray
from ..errors import LocalizerError
from ..field import DistanceField
from ..geometry import Pose
from ..hypotheses import HypothesisConfig
from ..kernels.refine import _descend
from ..model import ModelConfig, ScanPoints, costs_grid
from ..rank import RayRanker
from ..stats import SearchStats
from .config import GridConfig

Progress = Callable[[float, str], "bool | None"]
"""``progress(fraction, stage)``; returning ``False`` cancels the search."""


class SearchCancelled(LocalizerError):
    """The caller's progress callback asked the search to stop."""


def report(progress: Progress | None, fraction: float, stage: str) -> None:
    """Tell ``progress``; raise `SearchCancelled` when it says stop."""
    if progress is not None and progress(fraction, stage) is False:
        raise SearchCancelled("search cancelled")


@dataclass(frozen=True)
class SearchResult:
    """Refined, distinct poses in the map frame, best first.

    Attributes
    ----------
    poses : (K, 3) map-frame poses, best first by ``combined``.
    cost : (K,) J of each (the endpoint cost), at ``points``.
    points : the scan points the costs are over (decimated once, here), for the
        probabilities and the covariance.
    timing : seconds per stage (``coarse_s``, ``refine_s``, ``search_s``, ...).
    stats : the counters.
    combined : (K,) the cost they are ranked by: J plus the ray model's (`localizer.rank`);
        ``cost`` itself when the second stage is off.
    beams : (K, 4) beams per class (inlier, through, free, unknown) at each pose, or
        ``None`` without the second stage.
    certified : whether the pool provably holds the leaf of least ``combined`` (the
        branch and bound searched exactly up to it; always true without the second
        stage, never for the grid method, which claims no exactness).
    flat : whether the pool filled up with distinct poses all within the ambiguity
        margin of the best: so many places fit about equally that the right one may lie
        outside the candidates.
    """

    poses: FloatArray
    cost: FloatArray
    points: ScanPoints
    timing: dict[str, float] = field(default_factory=dict)
    stats: SearchStats = field(default_factory=lambda: SearchStats(0, 0))
    combined: FloatArray | None = None
    beams: IntArray | None = None
    certified: bool = True
    flat: bool = False

    @property
    def ranked_cost(self) -> FloatArray:
        """``combined``, or ``cost`` when there is none."""
        return self.cost if self.combined is None else self.combined


def is_flat(cost: FloatArray, pool: int, margin: float) -> bool:
    """Whether ``pool`` distinct poses (``cost`` sorted, best first) all lie within ``margin``."""
    return len(cost) >= pool and float(cost[pool - 1] - cost[0]) < margin


@dataclass(frozen=True)
class Ranked:
    """Refined poses in their final order: indices, J, combined cost and beam classes.

    ``flat``: `is_flat` of the refined poses' J (when a pool size was given).
    """

    order: IntArray
    cost: FloatArray
    combined: FloatArray
    beams: IntArray | None
    flat: bool = False


def rank_refined(
    field: DistanceField,
    fine: ScanPoints,
    model: ModelConfig,
    refined_grid: FloatArray,
    ranker: RayRanker | None,
    hypotheses: HypothesisConfig,
    top_k: int,
    pool: int = 0,
) -> Ranked:
    """J of refined grid-frame poses at ``fine``, the ray model's cost, and the top-K order.

    The order is by combined cost, distinct by the hypotheses' rule. With ``pool``, also
    whether ``pool`` distinct refined poses lie within the ambiguity margin by J (`is_flat`).
    """
    cost = costs_grid(field, fine, model, refined_grid)
    beams = None
    combined = cost
    if ranker is not None:
        beams = ranker.counts(fine, refined_grid)
        combined = cost + ranker.extra_cost(beams)
    order = hypotheses.distinct(refined_grid, combined, top_k)
    flat = False
    if pool:
        by_j = hypotheses.distinct(refined_grid, cost, pool)
        flat = is_flat(cost[by_j], pool, hypotheses.default_margin * len(fine))
    return Ranked(order, cost[order], combined[order], None if beams is None else beams[order], flat)


def refine_grid(
    field: DistanceField,
    points: ScanPoints,
    model: ModelConfig,
    seeds_grid: FloatArray,
    xy_step: float,
    yaw_step: float,
    levels: int,
    max_moves: int = 6,
    allowed: BoolArray | None = None,
) -> tuple[FloatArray, int]:
    """Local grid descent from each seed, halving the steps at each of ``levels`` levels.

    At each level every pose moves to the best of its 3×3×3 neighbourhood (positions kept
    in free space) until it stays put; σ² carries the half-step inflation of that level,
    and a last pass uses the plain model. ``allowed`` (default: the free cells) is where
    a pose may move. Returns refined grid-frame poses and the count of J evaluations.
    The descent runs in one kernel call (`localizer.kernels.refine`).
    """
    allowed = field.free if allowed is None else allowed
    poses = np.array(seeds_grid, dtype=np.float64, copy=True).reshape(-1, 3)
    schedule = [(xy_step / 2**lvl, yaw_step / 2**lvl, True) for lvl in range(1, levels + 1)]
    schedule.append((schedule[-1][0] if schedule else xy_step, schedule[-1][1] if schedule else yaw_step, False))
    steps = np.array([(step_xy, step_yaw) for step_xy, step_yaw, _ in schedule], dtype=np.float64)
    sig2 = np.stack([(points.inflated(step_xy / 2, step_yaw / 2) if inflate else points).sigma2
                     for step_xy, step_yaw, inflate in schedule]).astype(np.float64)
    view = points.view()
    evals = np.zeros(len(poses), np.int64)
    if len(poses):
        _descend(field.view(), view.px, view.py, sig2, model.view(), steps,
                 np.ascontiguousarray(allowed, dtype=np.bool_), field.frame.resolution, max_moves, poses, evals)
    return poses, int(evals.sum())


def local_refine(
    field: DistanceField,
    points: ScanPoints,
    model: ModelConfig,
    pose_map: Pose,
    grid: GridConfig | None = None,
) -> tuple[FloatArray, float]:
    """Refine one map-frame guess (a user's click) by the same grid descent.

    The descent starts at ``grid``'s coarse steps and goes one level finer than the
    global grid search, since a click is rougher than a coarse-grid pose.
    """
    grid = grid or GridConfig()
    seed = frames.poses_map_to_grid(field.frame, np.array([pose_map]))
    refined, _ = refine_grid(field, points, model, seed, grid.xy_step, grid.yaw_step, grid.levels + 1)
    cost = float(costs_grid(field, points, model, refined)[0])
    return frames.poses_grid_to_map(field.frame, refined)[0], cost
