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

from .._types import Region
from .._validate import check_choice, check_int_range, check_positive
from ..errors import ConfigError

METHODS = ("bnb", "grid")
MIN_YAW_STEP = 1e-4  # rad: 62 832 headings, beyond any lidar's resolution
MAX_GRID_POSES = 2_000_000_000  # coarse poses; more would take hours and tens of GB


def _check_region(region: Region | None) -> None:
    if region is None:
        return
    if len(region) != 4:
        raise ConfigError(f"region must be XMIN YMIN XMAX YMAX, got {region}")
    xmin, ymin, xmax, ymax = region
    if not all(math.isfinite(v) for v in region) or xmin >= xmax or ymin >= ymax:
        raise ConfigError(
            f"region must be XMIN YMIN XMAX YMAX with XMIN < XMAX and YMIN < YMAX, got {region}"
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
        check_positive("yaw_step", self.yaw_step)
        if self.yaw_step < MIN_YAW_STEP:
            raise ConfigError(f"yaw_step must be >= {MIN_YAW_STEP} rad, got {self.yaw_step}")
        check_int_range("levels", self.levels, 0, 12)
        check_int_range("coarse_points", self.coarse_points, 1)
        check_int_range("refine_count", self.refine_count, 1)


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
    """

    points: int = 200
    depth: int = 7
    refine_levels: int = 2
    margin: float | None = None
    tau_start: float = 0.1
    dives: int = 64

    def __post_init__(self) -> None:
        check_int_range("bnb_points", self.points, 1)
        check_int_range("bnb_depth", self.depth, 1, 12)
        check_int_range("bnb_refine_levels", self.refine_levels, 0, 12)
        if self.margin is not None and not (self.margin >= 0 and not math.isnan(self.margin)):
            raise ConfigError(f"bnb_margin must be >= 0 (inf allowed), got {self.margin}")
        check_positive("bnb_tau_start", self.tau_start)
        check_int_range("bnb_dives", self.dives, 0)
