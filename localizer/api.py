"""The entry points that the CLI, the GUI and `globloc bench` share.

The data flow, one direction (`docs/architecture.md`)::

    OccupancyMap ─ prepare ─► PreparedMap (+ the map's profile) ─────────┐
    LaserScans ─ scanset.scan_set ─► ScanSet (a stack, or a drive) ─ points ┴─ search (grid | bnb)
        ─► SearchResult ─ the set's check at the answer (a drive may be searched again)
        ─ probabilities, covariance, verdicts ─► Hypotheses

`localize` is these stages, the same for every mode; what a mode does differently is its
scan set's (`localizer.scanset`). Each stage gets only its own config from the `Settings`.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Literal

import numpy as np

from . import frames, verdicts
from ._types import FloatArray, IntArray
from .cache import MapCache
from .covariance import pose_covariance
from .geometry import Pose, transform_points
from .hypotheses import Candidate, Hypotheses, probabilities
from .maps import OccupancyMap
from .model import ModelConfig, ScanPoints, fit_quality, scan_points
from .prepared import PreparedMap, prepare
from .rank import RayRanker
from .scans import LaserScan
from .scanset import ScanSet, scan_set
from .search import Progress, SearchResult, bnb_search, grid_search, local_refine
from .settings import Settings

if TYPE_CHECKING:
    from .calibrate_io import Calibration
    from .calibrate_poses import PosedScans
    from .profile import MapProfile
    from .scans.odom import MapPoses

_log = logging.getLogger(__name__)


def _prepared(map_: OccupancyMap | PreparedMap, cache: MapCache | None = None) -> PreparedMap:
    return map_ if isinstance(map_, PreparedMap) else prepare(map_, cache=cache)


def _candidate(
    prepared: PreparedMap, points: ScanPoints, settings: Settings, pose: Pose, cost: float, probability: float,
    source: str, ranked_cost: float = math.nan, beams: tuple[int, int, int, int] | None = None,
) -> Candidate:
    field = prepared.field
    cov = pose_covariance(field, points, settings.model, pose, settings.covariance)
    inliers, rms = fit_quality(field, points, settings.model, pose)
    through = None
    if beams is not None:  # which walls the see-through beams cross, for a calibrated map's verdicts
        pose_grid = frames.poses_map_to_grid(prepared.frame, np.array([pose], dtype=np.float64))[0]
        through = RayRanker(prepared, settings.model, settings.rank).through_cells(
            points, (float(pose_grid[0]), float(pose_grid[1]), float(pose_grid[2])))
    return Candidate(
        pose=pose,
        cost=cost,
        probability=probability,
        inlier_fraction=inliers,
        inlier_rms=rms,
        covariance=cov.covariance,
        covariance_ok=cov.ok,
        covariance_note=cov.reason,
        source=source,
        ranked_cost=cost if math.isnan(ranked_cost) else ranked_cost,
        beams=beams,
        through_cells=through,
    )


def _ranker(prepared: PreparedMap, settings: Settings) -> RayRanker | None:
    return RayRanker(prepared, settings.model, settings.rank) if settings.rank.enabled else None


def _search(
    prepared: PreparedMap, points: ScanPoints, settings: Settings, progress: Progress | None
) -> SearchResult:
    s = settings
    ranker = _ranker(prepared, s)
    if s.search.method == "bnb":
        return bnb_search(prepared, points, s.model, s.search, s.bnb, s.hypotheses, ranker, progress)
    return grid_search(prepared, points, s.model, s.search, s.grid, s.hypotheses, ranker, progress)


def _search_set(
    prepared: PreparedMap, chosen: ScanSet, settings: Settings, progress: Progress | None
) -> tuple[SearchResult, ScanSet]:
    """The search on the set's points, then the set's check at the answer: once more on the set
    as the map placed it when the check asks (it then settles or refuses). Returns the result and
    the set as checked (what `Hypotheses` reports); a second search adds ``first_*`` timings.
    """
    result = _search(prepared, chosen.points(settings), settings, progress)
    chosen, again = chosen.check(prepared, result, settings)
    if again:
        first = result.timing
        result = _search(prepared, chosen.points(settings), settings, progress)
        result.timing.update({f"first_{k}": v for k, v in first.items()})
        result.timing["search_s"] += first["search_s"]  # the user waits for both
        chosen, _ = chosen.check(prepared, result, settings)
    return result, chosen


def _candidates(
    prepared: PreparedMap, result: SearchResult, settings: Settings, profile: MapProfile | None
) -> tuple[list[Candidate], FloatArray]:
    """The search's poses as candidates, best first, and their probabilities (tempered as the
    map's profile says, else as the settings do).
    """
    fine = result.points
    ranked = result.ranked_cost
    tempered = profile.effective_points if profile else settings.hypotheses.effective_points
    probs = probabilities(ranked, len(fine), tempered)
    beams = [None] * len(ranked) if result.beams is None else [tuple(int(v) for v in b) for b in result.beams]
    candidates = [
        _candidate(prepared, fine, settings, (float(p[0]), float(p[1]), float(p[2])), float(c), float(pr), "search",
                   float(rc), b)  # type: ignore[arg-type]
        for p, c, pr, rc, b in zip(result.poses, result.cost, probs, ranked, beams, strict=True)
    ]
    return candidates, probs


def localize(
    map_: OccupancyMap | PreparedMap,
    scans: Sequence[LaserScan],
    settings: Settings | None = None,
    *,
    T_base_lidar: Pose | None = None,
    progress: Progress | None = None,
    cache: MapCache | None = None,
    profile: MapProfile | Literal["auto"] | None = "auto",
) -> Hypotheses:
    """Find the poses of the robot base that best explain ``scans`` in the map.

    Parameters
    ----------
    map_ : the map, or the map already prepared with `prepare` (saves the EDT and,
        for the branch and bound, the pyramids on every later call).
    scans : one or more scans: taken while the robot stood still, or, when they carry
        odometry that shows motion, along a short drive (`localizer.drive`; the poses
        are then those of the last scan's base). Raises `localizer.drive.DriveError`
        for a drive beyond the drift limits.
    settings : every stage's parameters; defaults when ``None``.
    T_base_lidar : lidar mount, to base from lidar; overrides what the scans carry.
    progress : called as ``progress(fraction, stage)``; returning ``False`` cancels the
        search with `SearchCancelled`.
    cache : where a bare ``map_`` finds (and leaves) its prepared field and pyramids
        (`localizer.cache.MapCache`); ``None``: built in memory only.
    profile : the map's own yardstick for the verdicts, κ and the probabilities
        (`localizer.profile.MapProfile`); ``"auto"``: found beside the map's YAML or in
        the cache (`localizer.calibrate_io.find_profile`); ``None``: the global defaults.
        ``Hypotheses.calibration`` says which.

    Returns
    -------
    Hypotheses, best first, each with covariance, probability and inlier fraction.
    """
    settings = settings or Settings()
    t0 = time.perf_counter()
    prepared = _prepared(map_, cache)
    calibration = _calibration(prepared, cache, profile)
    settings = settings.with_profile(calibration.profile)
    t_edt = time.perf_counter() - t0
    t1 = time.perf_counter()
    chosen = scan_set(scans, settings, T_base_lidar)  # the mode: a drive's plan, or a stack's check
    t_stack = time.perf_counter() - t1
    result, chosen = _search_set(prepared, chosen, settings, progress)
    t2 = time.perf_counter()
    candidates, probs = _candidates(prepared, result, settings, calibration.profile)
    t_cov = time.perf_counter() - t2
    h = settings.hypotheses
    why = verdicts.ambiguity_reasons(candidates, probs, result.flat, h, calibration.profile)
    own = chosen.judged_scans()
    judged = measure_at(prepared, own, candidates[0].pose, settings, T_base_lidar=T_base_lidar) \
        if own is not None and candidates else None
    inconsistent = verdicts.consistency_reasons(judged or candidates[0], h, calibration.profile) if candidates else []
    timing = {"edt_s": t_edt, "stack_s": t_stack, **result.timing, "covariance_s": t_cov,
              "total_s": time.perf_counter() - t0}
    if progress is not None:
        progress(1.0, "done")
    return Hypotheses(
        candidates, bool(why), " ".join(r.text for r in why), timing, result.stats, len(result.points),
        ambiguity_reasons=tuple(why), consistent=not inconsistent, consistency_reasons=tuple(inconsistent),
        moved=chosen.moved, stack=chosen.stack, certified=result.certified, motion=chosen.motion,
        calibration=calibration, judged=judged,
    )


def _calibration(
    prepared: PreparedMap, cache: MapCache | None, profile: MapProfile | Literal["auto"] | None
) -> Calibration:
    """The profile `localize` uses: the one given, none, or the one found by the map."""
    from .calibrate_io import Calibration, find_profile

    map_path = prepared.grid.yaml_path
    if profile == "auto":
        return find_profile(prepared, cache)
    if profile is not None and profile.map_hash != prepared.content_hash:
        return Calibration(None, note="the profile given was learned on another map", map_path=map_path)
    return Calibration(profile, "given" if profile is not None else "", map_path=map_path)


def calibrate(
    map_: OccupancyMap | PreparedMap,
    scans: Sequence[LaserScan],
    settings: Settings | None = None,
    *,
    source: str = "<log>",
    cache: MapCache | None = None,
    progress: Callable[[float], object] | None = None,
    map_poses: MapPoses | None = None,
    track: bool = False,
) -> MapProfile:
    """Learn the map's profile from ``scans`` with their logged poses (`calibrate_posed`), and keep it in the cache.

    The GUI's "calibrate from a log" and ``globloc calibrate`` call this; ``progress(fraction)``
    is called as it goes. Later `localize` calls on the same map (by content) find the
    profile by themselves; `localizer.calibrate_io.write_profile` also writes it beside the map.
    The poses are ``map_poses`` (a bag's, `localizer.scans.bag.read_map_poses`), else the
    scans' own, else (or with ``track``) tracked on the map from their odometry
    (`localizer.calibrate_poses`); the profile's ``source`` says which.
    """
    from .calibrate_io import save_to_cache

    prepared = _prepared(map_, cache)
    profile = calibrate_posed(prepared, scans, settings, source=source, progress=progress, map_poses=map_poses,
                              track=track)[0]
    keep = cache if cache is not None else prepared.cache
    if keep is not None:
        save_to_cache(keep, prepared, profile)
    return profile


def calibrate_posed(
    map_: OccupancyMap | PreparedMap,
    scans: Sequence[LaserScan],
    settings: Settings | None = None,
    *,
    source: str = "<log>",
    cache: MapCache | None = None,
    progress: Callable[[float], object] | None = None,
    map_poses: MapPoses | None = None,
    track: bool = False,
    n_scans: int | None = None,
    n_global: int | None = None,
    logged: str | None = None,
) -> tuple[MapProfile, PosedScans]:
    """The profile `calibrate` learns, not kept anywhere, with where the poses came from
    (`localizer.calibrate_poses.PosedScans`).

    ``n_scans``, ``n_global``: scans measured and localized globally (`calibrate_map`'s
    defaults); ``logged``: what the scans' own poses are called (``globloc calibrate`` says
    "CARMEN corrected poses"). Posing takes the first 30% of ``progress``.
    """
    from .calibrate import DEFAULT_GLOBAL, DEFAULT_SCANS, calibrate_map
    from .calibrate_poses import LOGGED, posed_scans

    n_scans = DEFAULT_SCANS if n_scans is None else n_scans
    n_global = DEFAULT_GLOBAL if n_global is None else n_global
    prepared = _prepared(map_, cache)
    posed = posed_scans(scans, prepared, settings, map_poses=map_poses, track=track, source=source,
                        logged=logged or LOGGED, wanted=2 * n_scans,
                        progress=None if progress is None else lambda f: progress(0.3 * f))
    profile = calibrate_map(prepared, posed.scans, settings, source=f"{source} ({posed.how})", n_scans=n_scans,
                            n_global=n_global, tracked=posed.tracked,
                            progress=None if progress is None else lambda f: progress(0.3 + 0.7 * f))
    return profile, posed


def measure_at(
    map_: OccupancyMap | PreparedMap,
    scans: Sequence[LaserScan],
    guess: Pose,
    settings: Settings | None = None,
    *,
    T_base_lidar: Pose | None = None,
    base_poses: Sequence[Pose] | None = None,
) -> Candidate:
    """`refine_pose` with the ray model's beam classes: the measures the verdicts read, at ``guess``.

    `localizer.calibrate` measures a map's own scans at their logged poses with it, and the
    page a clicked pose (so that it is judged as a searched one: the same points, beams and
    walls crossed). ``base_poses``: as `refine_pose`'s.
    """
    settings = settings or Settings()
    prepared = _prepared(map_)
    points, pose, cost = _refined(prepared, scans, guess, settings, T_base_lidar, base_poses)
    grid_pose = frames.poses_map_to_grid(prepared.frame, np.asarray(pose, dtype=np.float64)[None, :])
    beams = tuple(int(v) for v in RayRanker(prepared, settings.model, settings.rank).counts(points, grid_pose)[0])
    return _candidate(prepared, points, settings, pose, cost, math.nan, "manual", beams=beams)  # type: ignore[arg-type]


def _refined(
    prepared: PreparedMap, scans: Sequence[LaserScan], guess: Pose, settings: Settings,
    T_base_lidar: Pose | None, base_poses: Sequence[Pose] | None,
) -> tuple[ScanPoints, Pose, float]:
    """The scan's points and the pose a local refinement from ``guess`` settles at, with its cost."""
    points = scan_points(scans, settings.model, T_base_lidar, base_poses).decimate(settings.search.fine_points)
    pose, cost = local_refine(prepared.field, points, settings.model, guess, settings.grid)
    return points, (float(pose[0]), float(pose[1]), float(pose[2])), float(cost)


def refine_pose(
    map_: OccupancyMap | PreparedMap,
    scans: Sequence[LaserScan],
    guess: Pose,
    settings: Settings | None = None,
    *,
    T_base_lidar: Pose | None = None,
    base_poses: Sequence[Pose] | None = None,
) -> Candidate:
    """Refine a rough guess (RViz-style click) into a candidate with its covariance.

    ``base_poses`` places each scan's base in the frame of the pose sought (a drive).
    """
    settings = settings or Settings()
    prepared = _prepared(map_)
    points, pose, cost = _refined(prepared, scans, guess, settings, T_base_lidar, base_poses)
    return _candidate(prepared, points, settings, pose, cost, float("nan"), "manual")


def scan_endpoints_in_map(
    scans: Sequence[LaserScan], pose: Pose, T_base_lidar: Pose | None = None,
    base_poses: Sequence[Pose] | None = None,
) -> FloatArray:
    """Scan endpoints drawn at ``pose`` in the map frame, for overlays.

    ``base_poses``: each scan's base in the frame of ``pose``'s (a drive, `Drive.poses`).
    """
    pts = scan_points(scans, ModelConfig(), T_base_lidar, base_poses).xy
    return transform_points(pose, pts)


def beam_fit(
    map_: OccupancyMap | PreparedMap,
    scans: Sequence[LaserScan],
    pose: Pose,
    settings: Settings | None = None,
    *,
    T_base_lidar: Pose | None = None,
    base_poses: Sequence[Pose] | None = None,
) -> tuple[FloatArray, IntArray]:
    """Every scan endpoint at ``pose`` in the map frame, with its beam's class there.

    ``base_poses`` places each scan's base in the frame of ``pose``'s (a drive).

    The classes are the ray model's (`localizer.rank`): ``BEAM_INLIER``, ``BEAM_THROUGH``
    (the ray crosses a wall), ``BEAM_FREE`` or ``BEAM_UNKNOWN`` (an endpoint far from any
    wall, in known free or in unknown space), for drawing how well a candidate fits.
    """
    settings = settings or Settings()
    prepared = _prepared(map_)
    points = scan_points(scans, settings.model, T_base_lidar, base_poses)
    pose_grid = frames.poses_map_to_grid(prepared.frame, np.array([pose], dtype=np.float64))[0]
    ranker = RayRanker(prepared, settings.model, settings.rank)
    classes = ranker.beam_classes(points, (float(pose_grid[0]), float(pose_grid[1]), float(pose_grid[2])))
    return transform_points(pose, points.xy), classes
