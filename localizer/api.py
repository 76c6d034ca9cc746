"""The one entry point that the CLI, the GUI and `globloc bench` share."""

from __future__ import annotations

import math
import time
from collections.abc import Sequence

import numpy as np

from .bnb import bnb_search
from .covariance import pose_covariance
from .field import DistanceField, build_field
from .geometry import Pose, transform_points
from .hypotheses import Candidate, Hypotheses, ambiguity, probabilities
from .maps import OccupancyMap
from .model import ModelConfig, ScanPoints, inlier_fraction, scan_points
from .scans import LaserScan
from .search import Progress, SearchConfig, grid_search, local_refine


def default_fd_steps(field: DistanceField) -> tuple[float, float, float]:
    """One map cell in x and y, 1° in yaw (method.md §7's typical values)."""
    return (field.resolution, field.resolution, math.radians(1.0))


def _candidate(
    field: DistanceField,
    points: ScanPoints,
    model: ModelConfig,
    search: SearchConfig,
    pose: Pose,
    cost: float,
    probability: float,
    source: str,
) -> Candidate:
    steps = search.fd_steps or default_fd_steps(field)
    cov = pose_covariance(field, points, model, pose, steps)
    return Candidate(
        pose=pose,
        cost=cost,
        probability=probability,
        inlier_fraction=inlier_fraction(field, points, model, pose),
        covariance=cov.covariance,
        covariance_ok=cov.ok,
        covariance_note=cov.reason,
        source=source,
    )


def localize(
    grid: OccupancyMap,
    scans: Sequence[LaserScan],
    model: ModelConfig | None = None,
    search: SearchConfig | None = None,
    field: DistanceField | None = None,
    T_base_lidar: Pose | None = None,
    progress: Progress | None = None,
) -> Hypotheses:
    """Find the poses of the robot base that best explain ``scans`` in ``grid``.

    Parameters
    ----------
    grid : the map.
    scans : one or more scans taken while the robot stood still.
    model, search : parameters; defaults when ``None``.
    field : a distance field already built for ``grid`` (saves the EDT time).
    T_base_lidar : lidar mount, to base from lidar; overrides what the scans carry.
    progress : called as ``progress(fraction, stage)``; returning ``False`` cancels the
        search with `SearchCancelled`.

    Returns
    -------
    Hypotheses, best first, each with covariance, probability and inlier fraction.
    """
    model = model or ModelConfig()
    search = search or SearchConfig()
    t0 = time.perf_counter()
    if field is None:
        field = build_field(grid)
    t_edt = time.perf_counter() - t0
    points = scan_points(scans, model, T_base_lidar)
    if search.method == "bnb":
        result = bnb_search(field, points, model, search, progress)
    else:
        result = grid_search(field, points, model, search, progress)
    t2 = time.perf_counter()
    fine = points.decimate(search.fine_points)
    probs = probabilities(result.cost, len(fine), search.effective_points)
    candidates = [
        _candidate(field, fine, model, search, tuple(map(float, p)), float(c), float(pr), "search")
        for p, c, pr in zip(result.poses, result.cost, probs, strict=True)
    ]
    t_cov = time.perf_counter() - t2
    flagged, note = ambiguity(probs, search.ambiguity_ratio)
    timing = {
        "edt_s": t_edt,
        **result.timing,
        "covariance_s": t_cov,
        "total_s": time.perf_counter() - t0,
        "evaluations": float(result.evaluations),
        "lookups": float(result.lookups),
    }
    if progress is not None:
        progress(1.0, "done")
    return Hypotheses(candidates, flagged, note, timing, len(fine))


def refine_pose(
    grid: OccupancyMap,
    scans: Sequence[LaserScan],
    guess: Pose,
    model: ModelConfig | None = None,
    search: SearchConfig | None = None,
    field: DistanceField | None = None,
    T_base_lidar: Pose | None = None,
) -> Candidate:
    """Refine a rough guess (RViz-style click) into a candidate with its covariance."""
    model = model or ModelConfig()
    search = search or SearchConfig()
    field = field or build_field(grid)
    points = scan_points(scans, model, T_base_lidar).decimate(search.fine_points)
    pose, cost = local_refine(field, points, model, guess, search)
    return _candidate(
        field, points, model, search, tuple(map(float, pose)), cost, float("nan"), "manual"
    )


def scan_endpoints_in_map(
    scans: Sequence[LaserScan], pose: Pose, T_base_lidar: Pose | None = None
) -> np.ndarray:
    """Scan endpoints drawn at ``pose`` in the map frame, for overlays."""
    pts = scan_points(scans, ModelConfig(), T_base_lidar).xy
    return transform_points(pose, pts)
