r"""Pose covariance from the finite-difference Hessian of J (method.md §7, eqs 15-27).

Notes
-----
Near the optimum q*, :math:`J(q) \approx J_0 + \tfrac12 (q-q^*)^T H (q-q^*)` (eq 15) and
:math:`\Sigma_q \approx H^{-1}` (eq 17) when H is positive definite. H is assembled from
centred differences: eqs 21-23 on the diagonal and the four-point eqs 24-26 off it, all
19 poses evaluated in one batch.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import frames
from ._types import FloatArray
from ._validate import check_choice, check_positive
from .choices import CALIBRATIONS
from .errors import ConfigError
from .field import DistanceField
from .geometry import Pose, transform_points
from .model import ModelConfig, ScanPoints, costs, point_distances

#: Step factors the Hessian is taken again over when it is not positive definite at the
#: configured steps (`pose_covariance`).
WIDER_STEPS = (2.0, 4.0)


@dataclass(frozen=True)
class CovarianceConfig:
    """How the Hessian is taken.

    Attributes
    ----------
    fd_steps : ``(h_x, h_y, h_θ)`` [m, m, rad] for the finite differences; ``None`` = one
        map cell in x and y and 1° in yaw (method.md §7's typical values).
    calibration : how ``H⁻¹`` is corrected for correlated beams (`calibration_scale`):
        ``"cells"`` (default), ``"neff"`` or ``"none"`` (eq 17 as it stands).
    cell_m : for ``"cells"``, the size of the map blocks whose errors the points in them
        share [m].
    neff_points : for ``"neff"``, independent observations per scan.
    kappa_scale : a factor on κ, from the map's own NEES (`localizer.profile.MapProfile`;
        `localizer.api.localize` sets it from the map's profile); 1 uncalibrated.
    """

    fd_steps: tuple[float, float, float] | None = None
    calibration: str = "cells"
    cell_m: float = 0.5
    neff_points: float = 30.0
    kappa_scale: float = 1.0

    def __post_init__(self) -> None:
        if self.fd_steps is not None and (
            len(self.fd_steps) != 3 or not all(math.isfinite(h) and h > 0 for h in self.fd_steps)
        ):
            raise ConfigError(f"fd_steps must be three steps h_x h_y h_theta > 0, got {self.fd_steps}")
        check_choice("calibration", self.calibration, CALIBRATIONS)
        check_positive("cell_m", self.cell_m)
        check_positive("neff_points", self.neff_points)
        check_positive("kappa_scale", self.kappa_scale)

    def steps(self, resolution: float) -> tuple[float, float, float]:
        """The steps on a map of ``resolution`` metres per cell."""
        return self.fd_steps or (resolution, resolution, math.radians(1.0))


@dataclass(frozen=True)
class CovarianceResult:
    """The Hessian, and its inverse when it is positive definite.

    Attributes
    ----------
    hessian : (3, 3) over (x, y, yaw) in the map frame.
    covariance : (3, 3) ``H⁻¹``, or ``None`` when H is not positive definite.
    ok : True when ``covariance`` is valid.
    reason : why it is not, in words, for the user.
    scale : the calibration factor κ in ``covariance = κ H⁻¹``.
    """

    hessian: FloatArray
    covariance: FloatArray | None
    ok: bool
    reason: str = ""
    scale: float = 1.0


def fd_hessian(
    field: DistanceField,
    points: ScanPoints,
    model: ModelConfig,
    pose: Pose,
    steps: tuple[float, float, float],
) -> FloatArray:
    """The 3×3 Hessian of J at ``pose`` by eqs 21-27, with steps ``(h_x, h_y, h_θ)``."""
    hx, hy, ht = steps
    if not all(math.isfinite(h) and h > 0 for h in steps):
        raise ConfigError(f"finite-difference steps must be > 0, got {steps}")
    h = np.array([hx, hy, ht])
    offsets = [np.zeros(3)]
    for i in range(3):
        e = np.zeros(3)
        e[i] = h[i]
        offsets += [e, -e]
    pairs = [(0, 1), (0, 2), (1, 2)]
    for i, j in pairs:
        for si, sj in ((1, 1), (1, -1), (-1, 1), (-1, -1)):
            e = np.zeros(3)
            e[i], e[j] = si * h[i], sj * h[j]
            offsets.append(e)
    poses = np.asarray(pose, dtype=np.float64)[None, :] + np.array(offsets)
    J = costs(field, points, model, poses)
    J0 = J[0]
    H = np.empty((3, 3))
    for i in range(3):
        H[i, i] = (J[1 + 2 * i] - 2.0 * J0 + J[2 + 2 * i]) / h[i] ** 2
    for k, (i, j) in enumerate(pairs):
        pp, pm, mp, mm = J[7 + 4 * k : 11 + 4 * k]
        H[i, j] = H[j, i] = (pp - pm - mp + mm) / (4.0 * h[i] * h[j])
    return H


def covariance_from_hessian(H: FloatArray, rel_tol: float = 1e-9) -> CovarianceResult:
    """``H⁻¹`` when H is symmetric positive definite, else a flagged result with no covariance.

    A direction with zero or negative curvature means J is flat or a saddle there (a
    featureless corridor, a pose off the optimum): no finite covariance describes it.
    """
    H = 0.5 * (H + H.T)
    if not np.all(np.isfinite(H)):
        return CovarianceResult(H, None, False, "Hessian has non-finite entries")
    eig = np.linalg.eigvalsh(H)
    if eig[0] <= rel_tol * max(abs(eig[-1]), 1e-300):
        names = "x, y, yaw"
        return CovarianceResult(
            H, None, False,
            f"Hessian is not positive definite (eigenvalues {eig[0]:.3g}..{eig[-1]:.3g} over "
            f"{names}): J is flat or curved the wrong way in some direction",
        )
    cov = np.linalg.inv(H)
    return CovarianceResult(H, 0.5 * (cov + cov.T), True)


def pose_covariance(
    field: DistanceField,
    points: ScanPoints,
    model: ModelConfig,
    pose: Pose,
    config: CovarianceConfig,
) -> CovarianceResult:
    """Hessian at ``pose`` and the calibrated covariance it implies (`calibration_scale`).

    When the Hessian over the configured steps is not positive definite, it is taken again
    over `WIDER_STEPS` times them: the bilinear distance field has kinks at cell edges, and
    a real scan's J can be rough at one cell while clearly curved over a few. A direction
    that is flat at every scale (a featureless corridor) stays without a covariance.
    """
    steps = config.steps(field.resolution)
    result = covariance_from_hessian(fd_hessian(field, points, model, pose, steps))
    for wider in WIDER_STEPS:
        if result.covariance is not None:
            break
        retry = covariance_from_hessian(fd_hessian(field, points, model, pose,
                                                    (wider * steps[0], wider * steps[1], wider * steps[2])))
        result = retry if retry.covariance is not None else result
    if result.covariance is None:
        return result
    scale = calibration_scale(field, points, model, pose, config) * config.kappa_scale
    return CovarianceResult(result.hessian, scale * result.covariance, True, scale=scale)


def calibration_scale(
    field: DistanceField, points: ScanPoints, model: ModelConfig, pose: Pose, config: CovarianceConfig
) -> float:
    r"""The factor κ >= 1 of the calibrated covariance :math:`\Sigma = \kappa H^{-1}`.

    H sums the curvature of every point as if their errors were independent; they are
    not: the points that fall on one stretch of wall share that stretch's map error
    (σ_map is a property of the map, not of the beam), so together they carry about one
    point's information. ``"cells"``: κ = (inliers) / (distinct ``cell_m`` blocks that hold
    an inlier endpoint), the mean number of points per block; ``"neff"``: κ = N / n_eff;
    ``"none"``: κ = 1.
    """
    if config.calibration == "none":
        return 1.0
    if config.calibration == "neff":
        return max(1.0, len(points) / config.neff_points)
    d = point_distances(field, points, pose)
    inlier = d * d <= model.inlier_sigmas**2 * points.sigma2
    if not inlier.any():
        return 1.0
    x, y = transform_points(pose, points.xy[inlier]).T
    u, v = frames.map_to_grid(field.frame, x, y)  # blocks fixed to the map's cells, not to its origin
    bu = np.floor(u / config.cell_m).astype(np.int64)
    bv = np.floor(v / config.cell_m).astype(np.int64)
    bu -= bu.min()
    bv -= bv.min()
    blocks = np.unique(bu * (int(bv.max()) + 1) + bv)  # one key per (bu, bv) block: a 1-D unique is fast
    return max(1.0, float(inlier.sum()) / len(blocks))
