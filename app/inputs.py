"""The search inputs as the page holds them, and the snapshot one search reads.

Plain Python, no viser: `SearchInputs` is what the settings widgets show (the yaw step in
degrees); `SearchJob` is taken by `app.state.AppState.search_job` under the state's lock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from localizer import LaserScan, Pose, PreparedMap, Region, Settings
from localizer.calibrate_io import Calibration


@dataclass(frozen=True)
class SearchInputs:
    """The search settings as the page shows them (the yaw step in degrees).

    `settings` turns them into the library's `Settings`, which checks them.
    """

    sigma_r: float
    sigma_theta: float
    sigma_map: float
    loss: str
    yaw_step_deg: float
    xy_step: float
    method: str
    top_k: int

    @classmethod
    def defaults(cls) -> SearchInputs:
        """The library's defaults (`Settings()`)."""
        s = Settings()
        return cls(
            sigma_r=s.model.sigma_r,
            sigma_theta=s.model.sigma_theta,
            sigma_map=s.model.sigma_map,
            loss=s.model.loss,
            yaw_step_deg=round(math.degrees(s.grid.yaw_step), 3),
            xy_step=s.grid.xy_step,
            method=s.search.method,
            top_k=s.search.top_k,
        )

    def settings(self, region: Region | None = None) -> Settings:
        """Every stage's settings, searching ``region``; raises `ConfigError`."""
        return Settings.from_options(
            sigma_r=self.sigma_r,
            sigma_theta=self.sigma_theta,
            sigma_map=self.sigma_map,
            loss=self.loss,
            method=self.method,
            region=region,
            xy_step=self.xy_step,
            yaw_step=math.radians(self.yaw_step_deg),
            top_k=self.top_k,
        )


@dataclass(frozen=True)
class SearchJob:
    """A consistent snapshot of what one search reads, taken by `AppState.search_job`."""

    prepared: PreparedMap
    scans: tuple[LaserScan, ...]
    T_base_lidar: Pose
    settings: Settings
    generation: int
    #: Index of the first scan used, in the loaded file (the verdict names scans by it).
    first: int = 0
    #: The map's calibration as the page shows it (the search judges by it, not by a lookup of its own).
    calibration: Calibration | None = None
