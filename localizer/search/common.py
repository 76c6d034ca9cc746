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
from .._types import BoolArray, FloatArray
from ..errors import LocalizerError
from ..field import DistanceField
from ..geometry import Pose
from ..model import ModelConfig, ScanPoints, costs_grid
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
    poses : (K, 3) map-frame poses.
    cost : (K,) J of each, at ``points``.
    points : the scan points the costs are over (decimated once, here), for the
        probabilities and the covariance.
    timing : seconds per stage (``coarse_s``, ``refine_s``, ``search_s``, ...).
    stats : the counters.
    """

    poses: FloatArray
    cost: FloatArray
    points: ScanPoints
    timing: dict[str, float] = field(default_factory=dict)
    stats: SearchStats = field(default_factory=lambda: SearchStats(0, 0))


def is_allowed(frame: frames.GridFrame, allowed: BoolArray, poses_grid: FloatArray) -> BoolArray:
    """Whether each grid-frame pose stands on an allowed cell (the cell that contains it)."""
    rows, cols = frames.cell_containing(frame, poses_grid[:, 0], poses_grid[:, 1])
    ok = frames.on_map(frame, rows, cols)
    out = np.zeros(len(poses_grid), dtype=bool)
    out[ok] = allowed[rows[ok], cols[ok]]
    return out


_NEIGHBOURS = np.array(
    [(i, j, k) for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1)], dtype=np.float64
)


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
    """
    allowed = field.free if allowed is None else allowed
    poses = np.array(seeds_grid, dtype=np.float64, copy=True)
    evaluations = 0
    schedule = [(xy_step / 2**lvl, yaw_step / 2**lvl, True) for lvl in range(1, levels + 1)]
    schedule.append((schedule[-1][0] if schedule else xy_step, schedule[-1][1] if schedule else yaw_step, False))
    for step_xy, step_yaw, inflate in schedule:
        pts = points.inflated(step_xy / 2, step_yaw / 2) if inflate else points
        scale = np.array([step_xy, step_xy, step_yaw])
        active = np.ones(len(poses), dtype=bool)
        for _ in range(max_moves):
            idx = np.nonzero(active)[0]
            if len(idx) == 0:
                break
            trial = poses[idx, None, :] + _NEIGHBOURS[None, :, :] * scale
            flat = trial.reshape(-1, 3)
            J = costs_grid(field, pts, model, flat)
            J[~is_allowed(field.frame, allowed, flat)] = np.inf
            evaluations += len(flat)
            J = J.reshape(len(idx), len(_NEIGHBOURS))
            best = np.argmin(J, axis=1)
            centre = len(_NEIGHBOURS) // 2
            stay = (best == centre) | ~np.isfinite(J[np.arange(len(idx)), best])
            moved = idx[~stay]
            poses[moved] = trial[~stay, best[~stay]]
            active[:] = False
            active[moved] = True
    return poses, evaluations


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
