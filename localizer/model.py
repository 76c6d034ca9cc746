r"""The observation model of method.md §4-5: per-point variance and the cost J(q).

Notes
-----
Each endpoint i carries the variance (eqs 11-13)

.. math:: \sigma_i^2 = \sigma_r^2 + (r_i \sigma_\theta)^2 + \sigma_{map}^2

and the negative log likelihood over all points is (eq 10)

.. math:: J(q) = \sum_i \rho(d_i(q), \sigma_i^2),\quad d_i(q) = D_m(r_i(q))

with ρ the seed's Gaussian ``d²/2σ²``, or a robust variant: truncated at ``c σ`` or a
hit/random mixture, so that unmapped clutter costs a bounded amount per point.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from . import frames, limits
from ._types import FloatArray, IntArray
from ._validate import check_lidar_pose, check_range, check_sigma
from .errors import ConfigError, ScanError, shown
from .field import DistanceField
from .geometry import Pose, compose, transform_points
from .kernels.common import GAUSSIAN, MIXTURE, TRUNCATED, LossView, PointsView
from .kernels.cost import _batch_costs, _grid_costs, _point_distances
from .scans import LaserScan

LOSSES = {"gaussian": GAUSSIAN, "truncated": TRUNCATED, "mixture": MIXTURE}
_MAX_SIGMAS = 100.0  # truncation and inlier_sigmas [σ]: beyond, every point is an inlier


@dataclass(frozen=True)
class ModelConfig:
    """Observation model parameters.

    Attributes
    ----------
    sigma_r : radial range noise [m], 0..10; SICK LMS-class lidars are about 1-3 cm.
    sigma_theta : beam angle noise [rad], 0..1.
    sigma_map : map uncertainty [m], 0..10; about one cell of a 5 cm map plus wall thickness.
    loss : ``"truncated"`` (default, chosen by `globloc bench`), ``"gaussian"`` (seed
        eq 10) or ``"mixture"``.
    truncation : for ``truncated``, the distance in σ (at most 100) beyond which a point
        costs no more.
    random_weight : for ``mixture``, the weight of the uniform "random return" part.
    inlier_sigmas : a point is an inlier when its distance is within this many σ (at most 100).

    The bounds are the physical bounds of `localizer.limits`; every value outside them
    is a `ConfigError`.
    """

    sigma_r: float = 0.03
    sigma_theta: float = 0.005
    sigma_map: float = 0.05
    loss: str = "truncated"
    truncation: float = 3.0
    random_weight: float = 0.05
    inlier_sigmas: float = 3.0

    def __post_init__(self) -> None:
        check_sigma("sigma_r", self.sigma_r, limits.SIGMA_R_M, "m")
        check_sigma("sigma_theta", self.sigma_theta, limits.SIGMA_THETA_RAD, "rad")
        check_sigma("sigma_map", self.sigma_map, limits.SIGMA_MAP_M, "m")
        if self.sigma_r == 0 and self.sigma_map == 0:
            raise ConfigError("sigma_r and sigma_map cannot both be 0 (a point would have σ = 0)")
        if self.loss not in LOSSES:
            raise ConfigError(f"loss must be one of {', '.join(LOSSES)}, got {shown(self.loss)}")
        if not (math.isfinite(self.truncation) and self.truncation > 0):
            raise ConfigError(f"truncation must be > 0, got {self.truncation}")
        check_range("truncation", self.truncation, 0.0, _MAX_SIGMAS, low_open=True)
        if not 0.0 < self.random_weight < 1.0:
            raise ConfigError(f"random_weight must lie in (0, 1), got {self.random_weight}")
        if not (math.isfinite(self.inlier_sigmas) and self.inlier_sigmas > 0):
            raise ConfigError(f"inlier_sigmas must be > 0, got {self.inlier_sigmas}")
        check_range("inlier_sigmas", self.inlier_sigmas, 0.0, _MAX_SIGMAS, low_open=True)

    @property
    def loss_id(self) -> int:
        """Kernel id of the loss."""
        return LOSSES[self.loss]

    @property
    def loss_param(self) -> float:
        """The loss's one parameter, as the kernels take it."""
        return self.random_weight if self.loss == "mixture" else self.truncation

    def view(self) -> LossView:
        """The loss as the kernels take it."""
        return LossView(self.loss_id, float(self.loss_param))


@dataclass(frozen=True)
class ScanPoints:
    """Endpoints of one or more scans in the robot base frame, with their σ².

    Attributes
    ----------
    xy : (N, 2) float64 base-frame points.
    ranges : (N,) measured ranges (distance from the lidar).
    sigma2 : (N,) per-point variance, eqs 11-13.
    origins : (N, 2) base-frame position of the lidar that measured each point (where
        its ray starts); ``None`` means the base origin.
    """

    xy: FloatArray
    ranges: FloatArray
    sigma2: FloatArray
    origins: FloatArray | None = None

    @property
    def ray_origins(self) -> FloatArray:
        """``origins``, or zeros when the points carry none."""
        return self.origins if self.origins is not None else np.zeros_like(self.xy)

    def __len__(self) -> int:
        return int(self.xy.shape[0])

    def view(self) -> PointsView:
        """The points as the cost kernels take them."""
        return PointsView(self.xy[:, 0].copy(), self.xy[:, 1].copy(), self.sigma2)

    def subset(self, index: IntArray) -> ScanPoints:
        """The points at ``index``."""
        return ScanPoints(
            np.ascontiguousarray(self.xy[index]),
            np.ascontiguousarray(self.ranges[index]),
            np.ascontiguousarray(self.sigma2[index]),
            None if self.origins is None else np.ascontiguousarray(self.origins[index]),
        )

    def decimate(self, max_points: int) -> ScanPoints:
        """At most ``max_points`` points, evenly spread over the beam order (seed §6.1)."""
        n = len(self)
        if n <= max_points:
            return self
        index = np.unique(np.linspace(0, n - 1, max_points).round().astype(np.int64))
        return self.subset(index)

    def inflated(self, extra_sigma_xy: float, extra_sigma_theta: float) -> ScanPoints:
        """Points whose σ² also covers a search cell of the given half-widths.

        A pose on a coarse grid can be up to half a step from the true pose; adding that
        offset's spread to σ² widens each basin to about one grid step, so the coarse
        grid cannot step over it. Refinement levels shrink the inflation by 2 each time.
        """
        extra = extra_sigma_xy**2 + (self.ranges * extra_sigma_theta) ** 2
        return ScanPoints(self.xy, self.ranges, self.sigma2 + extra, self.origins)


def scan_points(
    scans: Sequence[LaserScan], model: ModelConfig, T_base_lidar: Pose | None = None,
    base_poses: Sequence[Pose] | None = None,
) -> ScanPoints:
    """Stack the valid endpoints of scans, in the base frame.

    ``T_base_lidar`` (to base from lidar) overrides what each scan carries; a scan that
    carries none and gets none is taken to be at the base origin. ``base_poses`` places
    each scan's base in the frame of the base the points are wanted in (a drive,
    `localizer.drive`: the last scan's base); ``None``: the robot stood still.
    """
    if not scans:
        raise ScanError("no scans given")
    if base_poses is not None and len(base_poses) != len(scans):
        raise ScanError(f"{len(base_poses)} base poses for {len(scans)} scans")
    if T_base_lidar is not None:
        T_base_lidar = check_lidar_pose("lidar pose", T_base_lidar)
    xy_parts, r_parts, o_parts = [], [], []
    for k, scan in enumerate(scans):
        mount = T_base_lidar or scan.T_base_lidar or (0.0, 0.0, 0.0)
        if base_poses is not None:
            mount = compose(base_poses[k], mount)
        pts = scan.points()
        if len(pts) == 0:
            continue
        xy_parts.append(transform_points(mount, pts))
        r_parts.append(scan.ranges[scan.valid])
        o_parts.append(np.tile([float(mount[0]), float(mount[1])], (len(pts), 1)))
    if not xy_parts:
        sources = ", ".join(sorted({s.source or "<scan>" for s in scans}))
        raise ScanError(f"{sources}: no valid ranges (all beams are inf/NaN or outside range limits)")
    xy = np.ascontiguousarray(np.concatenate(xy_parts), dtype=np.float64)
    ranges = np.ascontiguousarray(np.concatenate(r_parts), dtype=np.float64)
    sigma2 = model.sigma_r**2 + (ranges * model.sigma_theta) ** 2 + model.sigma_map**2
    origins = np.ascontiguousarray(np.concatenate(o_parts), dtype=np.float64)
    return ScanPoints(xy, ranges, np.ascontiguousarray(sigma2), origins)


def costs_grid(
    field: DistanceField, points: ScanPoints, model: ModelConfig, poses_grid: FloatArray
) -> FloatArray:
    """J(q) for grid-frame poses (N, 3)."""
    out: FloatArray = _batch_costs(
        field.view(), points.view(), model.view(), np.ascontiguousarray(poses_grid, dtype=np.float64)
    )
    return out


def costs(field: DistanceField, points: ScanPoints, model: ModelConfig, poses_map: FloatArray) -> FloatArray:
    """J(q) for map-frame poses (N, 3), eq 10 with the configured loss."""
    return costs_grid(field, points, model, frames.poses_map_to_grid(field.frame, poses_map))


def grid_costs(
    field: DistanceField,
    points: ScanPoints,
    model: ModelConfig,
    positions_grid: FloatArray,
    thetas_grid: FloatArray,
) -> FloatArray:
    """J over all (heading, position) pairs in the grid frame; shape (T, M)."""
    out: FloatArray = _grid_costs(
        field.view(), points.view(), model.view(),
        np.ascontiguousarray(positions_grid, dtype=np.float64),
        np.ascontiguousarray(thetas_grid, dtype=np.float64),
    )
    return out


def point_distances(field: DistanceField, points: ScanPoints, pose_map: Pose) -> FloatArray:
    """D_m(r_i(q)) of every point at one map-frame pose."""
    q = frames.poses_map_to_grid(field.frame, np.array([pose_map]))[0]
    out: FloatArray = _point_distances(
        field.view(), points.xy[:, 0].copy(), points.xy[:, 1].copy(), float(q[0]), float(q[1]), float(q[2])
    )
    return out


def inlier_fraction(field: DistanceField, points: ScanPoints, model: ModelConfig, pose_map: Pose) -> float:
    """Share of points within ``inlier_sigmas`` σ of an occupied cell at ``pose_map``."""
    return fit_quality(field, points, model, pose_map)[0]


def fit_quality(field: DistanceField, points: ScanPoints, model: ModelConfig, pose_map: Pose) -> tuple[float, float]:
    """``(inlier share, inlier RMS in σ)`` at ``pose_map``.

    The RMS of dᵢ/σᵢ over the inliers says how tightly they fit: at the right pose the
    walls line up to within the noise (well under 1 with the default σ), while a scan
    from elsewhere lands its "inliers" anywhere inside the ``inlier_sigmas`` band, and
    clutter, being outliers, leaves it alone.
    """
    d = point_distances(field, points, pose_map)
    z2 = d * d / points.sigma2
    inlier = z2 <= model.inlier_sigmas**2
    rms = float(np.sqrt(np.mean(z2[inlier]))) if inlier.any() else math.nan
    return float(np.mean(inlier)), rms
