"""The search's settings, one small frozen dataclass per stage, each validated where defined.

- `SearchConfig`: what every method reads: the method, the region, how many hypotheses,
  and the points the refinement and the final costs use.
- `GridConfig`: the seed's coarse grid and ×2 refinement (``--method grid``), and the
  first steps of a manual pose's refinement.
- `BnbConfig`: the branch and bound (``--method bnb``, the default).

The distinctness rule and the ambiguity flag are `localizer.hypotheses.HypothesisConfig`;
the Hessian's steps are `localizer.covariance.CovarianceConfig`. `localizer.settings.Settings`
bundles all of them for the CLI, the GUI and the API.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .. import limits
from .._types import Region
from .._validate import check_choice, check_int_range, check_positive, check_range, check_region
from ..choices import METHODS
from ..errors import ConfigError

MIN_YAW_STEP = 1e-4  # rad: 62 832 headings, beyond any lidar's resolution
MAX_REFINE_COUNT = 10_000
MAX_DIVES = 100_000


def _check_region(region: Region | None) -> None:
    if region is not None:
        check_region("region", region)


def check_grid_poses(n_positions: int, n_headings: int, grid: GridConfig) -> None:
    """Refuse a coarse grid of more poses than the ``search_poses`` limit (`localizer.limits`)."""
    poses = n_positions * n_headings
    if poses > limits.active().search_poses:
        raise ConfigError(
            f"coarse grid of {n_positions} positions x {n_headings} headings = {poses} poses is too large, "
            f"{limits.over('search_poses')}; raise xy_step ({grid.xy_step} m) or yaw_step "
            f"({math.degrees(grid.yaw_step):.3g}°), or narrow the region"
        )


@dataclass(frozen=True)
class SearchConfig:
    """What every search method reads.

    Attributes
    ----------
    method : ``"bnb"`` (default): exact branch and bound over every free cell and a fine
        set of headings (`localizer.search.bnb`); ``"grid"``: the seed's coarse grid
        plus refinement (`localizer.search.grid`).
    region : ``(xmin, ymin, xmax, ymax)`` in the map frame, or ``None`` for the whole map.
    top_k : hypotheses returned.
    fine_points : points kept after decimation for refinement, the final costs and the
        covariance (the search result carries them).
    """

    method: str = "bnb"
    region: Region | None = None
    top_k: int = 5
    fine_points: int = 720

    def __post_init__(self) -> None:
        check_choice("method", self.method, METHODS)
        _check_region(self.region)
        check_int_range("top_k", self.top_k, 1)
        if self.top_k > limits.active().top_k:
            raise ConfigError(f"top_k {self.top_k} is {limits.over('top_k')}")
        check_int_range("fine_points", self.fine_points, 1)


@dataclass(frozen=True)
class GridConfig:
    """The seed's coarse-to-fine grid (method.md §6).

    Attributes
    ----------
    xy_step : coarse grid step [m].
    yaw_step : coarse heading step [rad].
    levels : refinement levels, each halving both steps (seed §6.2).
    coarse_points : points kept after decimation for the coarse grid.
    refine_count : distinct coarse candidates that go on to refinement.
    """

    xy_step: float = 0.25
    yaw_step: float = math.radians(4.0)
    levels: int = 5
    coarse_points: int = 90
    refine_count: int = 100

    def __post_init__(self) -> None:
        check_positive("xy_step", self.xy_step)
        check_range("xy_step", self.xy_step, 0.0, limits.STEP_M, low_open=True)
        check_positive("yaw_step", self.yaw_step)
        if self.yaw_step < MIN_YAW_STEP:
            raise ConfigError(f"yaw_step must be >= {MIN_YAW_STEP} rad, got {self.yaw_step}")
        check_range("yaw_step", self.yaw_step, 0.0, 2.0 * math.pi, low_open=True)
        headings = self.n_headings
        if headings > limits.active().headings:
            raise ConfigError(
                f"yaw_step {math.degrees(self.yaw_step):.3g}° makes {headings} coarse headings, "
                f"{limits.over('headings')}; raise yaw_step"
            )
        check_int_range("levels", self.levels, 0, 12)
        check_int_range("coarse_points", self.coarse_points, 1)
        check_int_range("refine_count", self.refine_count, 1, MAX_REFINE_COUNT)

    @property
    def n_headings(self) -> int:
        """Coarse headings over 360°, as `localizer.search.grid` lays them out."""
        return max(1, math.ceil((2.0 * math.pi - 1e-12) / self.yaw_step))


@dataclass(frozen=True)
class BnbConfig:
    """The branch and bound (`localizer.search.bnb`).

    Attributes
    ----------
    points : points kept after decimation for the branch and bound.
    depth : most pooled levels (roots of ``2^depth`` cells).
    refine_levels : refinement levels after it, from one cell and one heading step.
    margin : per search point, how far above the best J runners-up are searched exactly
        (beyond it, runners-up are the best found, not guaranteed); ``None`` =
        `HypothesisConfig.default_margin`, just what the ambiguity check needs; ``inf``
        searches the whole top-K exactly.
    tau_start : the first pruning threshold per search point; doubled until a pose lies
        below it (J* is then exact).
    dives : greedy dives from a spread of roots; their leaves fill the runners-up when
        fewer than ``top_k`` distinct poses lie below the threshold.
    heading_quantile : the heading step is set so that a point at this quantile of the
        search points' ranges moves at most one cell between neighbouring headings (1: the
        farthest point, as before issue 18; 0.5 lost one of the 80 bench cases). Farther
        points move more; their σ² is widened by half a heading step like every point's,
        and the bounds cover their whole motion, so the best leaf is still the exact
        minimum over the (coarser) leaf grid.
    """

    points: int = 200
    depth: int = 7
    refine_levels: int = 2
    margin: float | None = None
    tau_start: float = 0.1
    dives: int = 64
    heading_quantile: float = 0.8

    def __post_init__(self) -> None:
        check_int_range("bnb_points", self.points, 1)
        check_int_range("bnb_depth", self.depth, 1, 12)
        check_int_range("bnb_refine_levels", self.refine_levels, 0, 12)
        if self.margin is not None and not (self.margin >= 0 and not math.isnan(self.margin)):
            raise ConfigError(f"bnb_margin must be >= 0 (inf allowed), got {self.margin}")
        check_positive("bnb_tau_start", self.tau_start)
        check_int_range("bnb_dives", self.dives, 0, MAX_DIVES)
        check_range("bnb_heading_quantile", self.heading_quantile, 0.0, 1.0, low_open=True)
