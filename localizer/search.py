"""Global search over (x, y, yaw): the seed's coarse grid and ×2 refinement (method.md §6).

All work happens in the grid frame G of `kernels`; poses go back to the map frame at the
end. Candidate positions lie only in free space.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .errors import ConfigError, LocalizerError, MapError
from .field import DistanceField
from .hypotheses import non_maximum_suppression
from .maps import cell_to_world
from .model import ModelConfig, ScanPoints, costs_grid, grid_costs, poses_to_grid, poses_to_map

Progress = Callable[[float, str], "bool | None"]
METHODS = ("bnb", "grid")


MIN_YAW_STEP = 1e-4  # rad: 62 832 headings, beyond any lidar's resolution
MAX_GRID_POSES = 2_000_000_000  # coarse poses; more would take hours and tens of GB


class SearchCancelled(LocalizerError):
    """The caller's progress callback asked the search to stop."""


@dataclass(frozen=True)
class SearchConfig:
    """Search parameters.

    Attributes
    ----------
    method : ``"bnb"`` (default): exact branch and bound over every free cell and a fine
        set of headings (`localizer.bnb`); ``"grid"``: the seed's coarse grid plus
        refinement.
    region : ``(xmin, ymin, xmax, ymax)`` in the map frame, or ``None`` for the whole map.
    xy_step : coarse grid step [m].
    yaw_step : coarse heading step [rad].
    levels : refinement levels, each halving both steps (seed §6.2).
    coarse_points, fine_points : points kept after decimation at the coarse and fine stages.
    refine_count : distinct coarse candidates that go on to refinement.
    top_k : hypotheses returned.
    nms_radius, nms_yaw : two poses closer than both are the same hypothesis.
    fd_steps : ``(h_x, h_y, h_θ)`` for the Hessian; ``None`` = one map cell and 1°.
    effective_points : independent observations per scan, for probabilities.
    ambiguity_ratio : flag the result when #2 is at least this times as likely as #1.
    bnb_points : points kept after decimation for the branch and bound.
    bnb_depth : most pooled levels of the branch and bound (roots of ``2^depth`` cells).
    bnb_refine_levels : refinement levels after the branch and bound, from one cell and
        one heading step.
    bnb_margin : per search point, how far above the best J the branch and bound
        searches runners-up exactly (beyond it, runners-up are the best found, not
        guaranteed); ``None`` = ``-ln(ambiguity_ratio) / effective_points``, just what
        the ambiguity check needs; ``inf`` searches the whole top-K exactly.
    bnb_tau_start : the first pruning threshold per search point; doubled until a pose
        lies below it (J* is then exact).
    bnb_dives : greedy dives from a spread of roots; their leaves fill the runners-up
        when fewer than ``top_k`` distinct poses lie below the threshold.
    """

    method: str = "bnb"
    region: tuple[float, float, float, float] | None = None
    xy_step: float = 0.25
    yaw_step: float = math.radians(4.0)
    levels: int = 5
    coarse_points: int = 90
    fine_points: int = 720
    refine_count: int = 100
    top_k: int = 5
    nms_radius: float = 0.5
    nms_yaw: float = math.radians(20.0)
    fd_steps: tuple[float, float, float] | None = None
    effective_points: float = 30.0
    ambiguity_ratio: float = 0.3
    bnb_points: int = 200
    bnb_depth: int = 7
    bnb_refine_levels: int = 2
    bnb_margin: float | None = None
    bnb_tau_start: float = 0.1
    bnb_dives: int = 64

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ConfigError(f"method must be one of {', '.join(METHODS)}, got {self.method!r}")
        positive = ("xy_step", "yaw_step", "nms_radius", "nms_yaw", "effective_points")
        for name in positive:
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"{name} must be > 0, got {value}")
        for name in ("levels", "bnb_refine_levels"):
            if not 0 <= getattr(self, name) <= 12:
                raise ConfigError(f"{name} must lie in 0..12, got {getattr(self, name)}")
        if not 1 <= self.bnb_depth <= 12:
            raise ConfigError(f"bnb_depth must lie in 1..12, got {self.bnb_depth}")
        if self.bnb_margin is not None and not (self.bnb_margin >= 0 and not math.isnan(self.bnb_margin)):
            raise ConfigError(f"bnb_margin must be >= 0 (inf allowed), got {self.bnb_margin}")
        if not (math.isfinite(self.bnb_tau_start) and self.bnb_tau_start > 0):
            raise ConfigError(f"bnb_tau_start must be > 0, got {self.bnb_tau_start}")
        if self.bnb_dives < 0:
            raise ConfigError(f"bnb_dives must be >= 0, got {self.bnb_dives}")
        for name in ("coarse_points", "fine_points", "refine_count", "top_k", "bnb_points"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{name} must be >= 1, got {getattr(self, name)}")
        if not 0.0 < self.ambiguity_ratio <= 1.0:
            raise ConfigError(f"ambiguity_ratio must lie in (0, 1], got {self.ambiguity_ratio}")
        if self.yaw_step < MIN_YAW_STEP:
            raise ConfigError(f"yaw_step must be >= {MIN_YAW_STEP} rad, got {self.yaw_step}")
        if self.fd_steps is not None and (
            len(self.fd_steps) != 3 or not all(math.isfinite(h) and h > 0 for h in self.fd_steps)
        ):
            raise ConfigError(f"fd_steps must be three steps h_x h_y h_theta > 0, got {self.fd_steps}")
        if self.region is not None:
            if len(self.region) != 4:
                raise ConfigError(f"region must be XMIN YMIN XMAX YMAX, got {self.region}")
            xmin, ymin, xmax, ymax = self.region
            if not all(math.isfinite(v) for v in self.region) or xmin >= xmax or ymin >= ymax:
                raise ConfigError(
                    f"region must be XMIN YMIN XMAX YMAX with XMIN < XMAX and YMIN < YMAX, "
                    f"got {self.region}"
                )


@dataclass(frozen=True)
class SearchResult:
    """Refined, distinct poses in the map frame, best first, with the timing of each stage."""

    poses: np.ndarray
    cost: np.ndarray
    timing: dict[str, float]
    evaluations: int
    lookups: int = 0


def allowed_cells(field: DistanceField, region: tuple[float, float, float, float] | None) -> np.ndarray:
    """Mask (rows, cols) of the cells a pose may stand on: free, and inside ``region`` if given."""
    allowed = field.free.copy()
    if region is not None:
        rows, cols = np.nonzero(allowed)
        xy = cell_to_world(field, rows, cols)
        xmin, ymin, xmax, ymax = region
        inside = (xy[:, 0] >= xmin) & (xy[:, 0] <= xmax) & (xy[:, 1] >= ymin) & (xy[:, 1] <= ymax)
        allowed[rows[~inside], cols[~inside]] = False
    return allowed


def candidate_positions(field: DistanceField, step: float, allowed: np.ndarray) -> np.ndarray:
    """Grid-frame (u, v) of one position per coarse block that holds allowed cells.

    Each block of ``step`` × ``step`` metres contributes its allowed cell nearest to the
    centroid of its allowed cells: a corridor narrower than a block is not missed, and the
    position is never in a wall even when a wall splits the block.
    """
    rows, cols = np.nonzero(allowed)
    if len(rows) == 0:
        raise MapError("no free cells in the search region: nowhere for the robot to stand")
    res = field.resolution
    u = (cols + 0.5) * res
    v = (field.n_rows - rows - 0.5) * res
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


def _is_allowed(field: DistanceField, allowed: np.ndarray, poses_grid: np.ndarray) -> np.ndarray:
    cols = np.floor(poses_grid[:, 0] / field.resolution).astype(np.int64)
    rows = field.n_rows - 1 - np.floor(poses_grid[:, 1] / field.resolution).astype(np.int64)
    ok = (rows >= 0) & (rows < field.n_rows) & (cols >= 0) & (cols < field.n_cols)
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
    seeds_grid: np.ndarray,
    xy_step: float,
    yaw_step: float,
    levels: int,
    max_moves: int = 6,
    allowed: np.ndarray | None = None,
) -> tuple[np.ndarray, int]:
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
            J[~_is_allowed(field, allowed, flat)] = np.inf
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


def grid_search(
    field: DistanceField,
    points: ScanPoints,
    model: ModelConfig,
    config: SearchConfig,
    progress: Progress | None = None,
) -> SearchResult:
    """The seed's coarse-to-fine search (§6): coarse grid, then ×2 refinement levels."""
    timing: dict[str, float] = {}
    t0 = time.perf_counter()
    allowed = allowed_cells(field, config.region)
    positions = candidate_positions(field, config.xy_step, allowed)
    thetas = np.arange(0.0, 2.0 * math.pi - 1e-12, config.yaw_step)
    if len(thetas) * len(positions) > MAX_GRID_POSES:
        raise ConfigError(
            f"coarse grid of {len(positions)} positions x {len(thetas)} headings is too large; "
            f"raise xy_step ({config.xy_step} m) or yaw_step ({math.degrees(config.yaw_step):.3g}°)"
        )
    coarse = points.decimate(config.coarse_points).inflated(config.xy_step / 2, config.yaw_step / 2)
    chunks = np.array_split(np.arange(len(thetas)), min(len(thetas), 16))
    J = np.empty((len(thetas), len(positions)))
    for n, chunk in enumerate(chunks):
        J[chunk] = grid_costs(field, coarse, model, positions, thetas[chunk])
        _report(progress, 0.8 * (n + 1) / len(chunks), "coarse grid")
    evaluations = J.size
    timing["coarse_s"] = time.perf_counter() - t0

    t1 = time.perf_counter()
    flat = J.ravel()
    n_pre = min(flat.size, max(50 * config.refine_count, 2000))
    pre = np.argpartition(flat, n_pre - 1)[:n_pre]
    t_idx, m_idx = np.divmod(pre, len(positions))
    seeds = np.column_stack([positions[m_idx], thetas[t_idx]])
    keep = non_maximum_suppression(
        seeds, flat[pre], config.nms_radius, config.nms_yaw, config.refine_count
    )
    fine = points.decimate(config.fine_points)
    refined, n_eval = refine_grid(
        field, fine, model, seeds[keep], config.xy_step, config.yaw_step, config.levels, allowed=allowed
    )
    evaluations += n_eval
    final_cost = costs_grid(field, fine, model, refined)
    _report(progress, 0.95, "refine")
    order = non_maximum_suppression(
        refined, final_cost, config.nms_radius, config.nms_yaw, config.top_k
    )
    timing["refine_s"] = time.perf_counter() - t1
    timing["search_s"] = time.perf_counter() - t0
    lookups = J.size * len(coarse) + (n_eval + len(refined)) * len(fine)
    return SearchResult(
        poses_to_map(field, refined[order]), final_cost[order], timing, evaluations, lookups
    )


def local_refine(
    field: DistanceField,
    points: ScanPoints,
    model: ModelConfig,
    pose_map: tuple[float, float, float],
    config: SearchConfig | None = None,
) -> tuple[np.ndarray, float]:
    """Refine one map-frame guess (a user's click) by the same grid descent.

    The descent starts at ``config``'s coarse steps and goes one level finer than the
    global search, since a click is rougher than a coarse-grid pose.
    """
    config = config or SearchConfig()
    xy_step, yaw_step, levels = config.xy_step, config.yaw_step, config.levels + 1
    seed = poses_to_grid(field, np.array([pose_map]))
    refined, _ = refine_grid(field, points, model, seed, xy_step, yaw_step, levels)
    cost = float(costs_grid(field, points, model, refined)[0])
    return poses_to_map(field, refined)[0], cost


def _report(progress: Progress | None, fraction: float, stage: str) -> None:
    if progress is not None and progress(fraction, stage) is False:
        raise SearchCancelled("search cancelled")
