"""A short drive as one rigid scan set: odometry places the scans, registration corrects it.

Some places cannot be told apart from one scan (a corridor with doors at regular spacing,
a symmetric hall); a few metres of driving can. `plan_drive` takes scans that carry
odometry (``LaserScan.odom_pose``) and, when it shows motion:

1. checks the span against the drift limits (distance, turn, time): odometry drifts with
   distance, so a longer span is refused with the reason rather than searched;
2. places every scan in the frame of the **last** scan's base with odometry (the robot is
   where it is now, so the answer is its pose now), keeping at most ``max_scans``
   spread evenly along the path;
3. registers each earlier scan against a small map of the endpoints of the few scans
   after it, placed already (a chain back from the last scan: the grid descent of the
   stack check, started at odometry's step from the next scan; `_register`), and bounds the
   correction by ``correction_m + correction_per_m · d`` (and likewise in yaw), d the
   path length from that scan to the last. A scan that sees too little of the local map,
   whose odometry pose fits it about as well as the registered one (within `AS_GOOD` of
   its overlap), or that registers beyond the bound keeps odometry's pose: a local map of
   a few scans is no proof against odometry;
4. once the search has answered, `check_at` registers each scan on its own in the map at
   the answer: a scan the map clearly puts beyond the bound refuses the drive
   (`DriveError`: the odometry drifted beyond what the search can trust).

The search then runs on all the scans' endpoints together (`localizer.model.scan_points`
with ``base_poses``); the heading step shrinks with the wider footprint by itself, since
it is set by the farthest point (`localizer.search.headings.heading_count`).
`localizer.scanset.DriveSet` runs these steps for `localize`; the `Drive` it reports is
`localizer.scan_checks`' (re-exported here).
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ._validate import check_positive, check_range
from .errors import LocalizerError
from .field import DistanceField, build_field
from .geometry import Pose, compose, invert, transform_points, wrap_angle
from .model import ModelConfig, costs, inlier_fraction, scan_points
from .scan_checks import Drive as Drive
from .scans import LaserScan
from .search.common import local_refine
from .search.config import GridConfig
from .stack import STACK_BORDER_M, STACK_POINTS, endpoint_map

#: Odometry's pose is kept when its overlap is within this of the registered pose's.
AS_GOOD = 0.1
#: A drive whose scans the map moves by more than this (metres or radians) is searched again.
RESEARCH_M = 0.1
RESEARCH_YAW = math.radians(1.5)
#: Scans after a scan that make the local map it registers against.
REGISTER_WINDOW = 3
#: Cell size [m] and reach from the last base [m] of the local map scans register against.
REGISTER_RESOLUTION = 0.1
REGISTER_RANGE_M = 25.0
#: The grid descent that registers one scan, against the local map or the map.
REGISTER_GRID = GridConfig(xy_step=0.1, yaw_step=math.radians(2.0), levels=4)


class DriveError(LocalizerError):
    """A drive that cannot be searched: beyond the drift limits, or odometry that disagrees."""


@dataclass(frozen=True)
class DriveConfig:
    """When scans with odometry are searched as a drive, and how far odometry is trusted.

    Attributes
    ----------
    stationary : treat the scans as taken standing still, whatever the odometry says
        (the stack check of `localizer.stack` then applies).
    min_motion_m, min_motion_yaw : odometry that moves less than this over the span is
        a robot standing still [m, rad].
    max_distance_m, max_turn, max_duration_s : the drift limits: a span whose path,
        summed turn or time is longer is refused [m, rad, s]; time only when the stamps
        increase from scan to scan (quantised stamps say nothing of it).
    max_scans : scans used, spread evenly along the path (the last always).
    correction_m, correction_per_m : a registered scan may sit at most
        ``correction_m + correction_per_m · d`` from its odometry pose, d [m] the path
        from it to the last scan.
    correction_yaw, correction_yaw_per_m : the same for yaw [rad, rad/m].
    min_overlap : a scan whose registered points fall near the last scan's less often
        than this (a share) keeps its odometry pose.
    """

    stationary: bool = False
    min_motion_m: float = 0.05
    min_motion_yaw: float = math.radians(2.0)
    max_distance_m: float = 15.0
    max_turn: float = math.radians(540.0)
    max_duration_s: float = 600.0
    max_scans: int = 12
    correction_m: float = 0.25
    correction_per_m: float = 0.08
    correction_yaw: float = math.radians(3.0)
    correction_yaw_per_m: float = math.radians(2.0)
    min_overlap: float = 0.65

    def __post_init__(self) -> None:
        for name in ("min_motion_m", "min_motion_yaw", "max_distance_m", "max_turn", "max_duration_s",
                     "correction_m", "correction_yaw"):
            check_positive(f"drive_{name}", getattr(self, name))
        check_range("drive_correction_per_m", self.correction_per_m, 0.0, 1.0)
        check_range("drive_correction_yaw_per_m", self.correction_yaw_per_m, 0.0, math.pi)
        check_range("drive_min_overlap", self.min_overlap, 0.0, 1.0)
        check_range("drive_max_scans", self.max_scans, 2, 100)


def _relative(a: Pose, b: Pose) -> Pose:
    """``b`` in the frame of ``a``."""
    return compose(invert(a), b)


def _path(odom: Sequence[Pose]) -> tuple[np.ndarray, np.ndarray]:
    """Cumulative path length [m] and summed |turn| [rad] at each scan."""
    xy = np.array([p[:2] for p in odom])
    steps = np.hypot(*np.diff(xy, axis=0).T) if len(xy) > 1 else np.zeros(0)
    turns = np.abs([wrap_angle(b[2] - a[2]) for a, b in itertools.pairwise(odom)])
    return np.concatenate([[0.0], np.cumsum(steps)]), np.concatenate([[0.0], np.cumsum(turns)])


def _keep(distance: np.ndarray, n: int) -> list[int]:
    """At most ``n`` indices spread evenly along the path, the last always among them."""
    if len(distance) <= n:
        return list(range(len(distance)))
    targets = np.linspace(0.0, distance[-1], n)
    picked = sorted({int(np.argmin(np.abs(distance - t))) for t in targets} | {len(distance) - 1})
    return picked


def plan_drive(
    scans: Sequence[LaserScan],
    model: ModelConfig,
    T_base_lidar: Pose | None = None,
    config: DriveConfig | None = None,
) -> Drive | None:
    """The drive the scans make, or ``None`` when they are not one (see the module).

    ``None``: one scan, ``stationary`` set, a scan without odometry (the stack check then
    says whether the robot moved), or odometry that shows no motion. Raises `DriveError`
    when the span is beyond the drift limits or the odometry disagrees with the scans.
    """
    config = config or DriveConfig()
    if config.stationary or not shows_motion(scans, config):
        return None
    odom: list[Pose] = [s.odom_pose for s in scans]  # type: ignore[misc]
    distance, turn = _path(odom)
    stamps = np.array([s.stamp for s in scans])
    # stamps that do not increase say nothing of time (a log written with 6 digits): no time limit
    duration = float(stamps[-1] - stamps[0]) if np.all(np.diff(stamps) > 0.0) else 0.0
    _check_limits(float(distance[-1]), float(turn[-1]), duration, config)
    keep = _keep(distance, config.max_scans)
    used = [scans[k] for k in keep]
    last = odom[-1]
    odometry = [_relative(last, odom[k]) for k in keep[:-1]] + [(0.0, 0.0, 0.0)]
    to_go = [float(distance[-1] - distance[k]) for k in keep]
    poses, registered = _register(used, odometry, to_go, model, T_base_lidar, config)
    sources = sorted({s.odom_source or "odometry" for s in scans})
    return Drive(tuple(used), tuple(poses), tuple(odometry), tuple(registered), len(scans), float(distance[-1]),
                 float(turn[-1]), duration, " and ".join(sources))


def shows_motion(scans: Sequence[LaserScan], config: DriveConfig | None = None) -> bool:
    """Whether ``scans`` (two or more) all carry odometry and it moves beyond ``min_motion``."""
    config = config or DriveConfig()
    if len(scans) < 2 or any(s.odom_pose is None for s in scans):
        return False
    start: Pose = scans[0].odom_pose  # type: ignore[assignment]
    moved = max(math.hypot(s.odom_pose[0] - start[0], s.odom_pose[1] - start[1]) for s in scans)  # type: ignore[index]
    swung = max(abs(wrap_angle(s.odom_pose[2] - start[2])) for s in scans)  # type: ignore[index]
    return moved >= config.min_motion_m or swung >= config.min_motion_yaw


def odometry_distance(scans: Sequence[LaserScan]) -> float:
    """The path length [m] odometry gives over ``scans`` (0 without odometry)."""
    if len(scans) < 2 or any(s.odom_pose is None for s in scans):
        return 0.0
    return float(_path([s.odom_pose for s in scans])[0][-1])  # type: ignore[misc]


def odometry_poses(scans: Sequence[LaserScan]) -> list[Pose] | None:
    """Each scan's base pose in the last scan's base frame by odometry alone (no
    registration: cheap, for a preview), or ``None`` when the scans are no drive.
    """
    if not shows_motion(scans):
        return None
    last: Pose = scans[-1].odom_pose  # type: ignore[assignment]
    return [_relative(last, s.odom_pose) for s in scans[:-1]] + [(0.0, 0.0, 0.0)]  # type: ignore[arg-type]


def _check_limits(distance: float, turn: float, duration: float, config: DriveConfig) -> None:
    if distance > config.max_distance_m:
        raise DriveError(f"the drive is {distance:.1f} m long, more than the {config.max_distance_m:g} m that "
                         "odometry is trusted over: pick a shorter span")
    if turn > config.max_turn:
        raise DriveError(f"the drive turns {math.degrees(turn):.0f}° in all, more than the "
                         f"{math.degrees(config.max_turn):.0f}° that odometry is trusted over: pick a shorter span")
    if duration > config.max_duration_s:
        raise DriveError(f"the drive lasts {duration:.0f} s, more than the {config.max_duration_s:g} s that "
                         "odometry is trusted over: pick a shorter span")


def _register(
    scans: Sequence[LaserScan], odometry: Sequence[Pose], to_go: Sequence[float], model: ModelConfig,
    T_base_lidar: Pose | None, config: DriveConfig,
) -> tuple[list[Pose], list[bool]]:
    """Each scan registered against a local map of the next `REGISTER_WINDOW` scans, which
    are placed already: the chain runs back from the last scan (placed by definition).

    A scan starts from odometry's step applied to the corrected pose of the scan after
    it; one that sees too little of the local map, or whose start fits it about as well
    as the registered pose, keeps that start. Neighbouring scans see the most of each
    other, so the chain registers where the last scan alone sees too little (a robot
    that turns, a lidar of 180°).
    """
    n = len(scans)
    points = [scan_points([s], model, T_base_lidar).decimate(STACK_POINTS) if s.valid.any() else None
              for s in scans]
    poses: list[Pose] = list(odometry)
    registered = [False] * n
    for k in range(n - 2, -1, -1):
        start = compose(poses[k + 1], _relative(odometry[k + 1], odometry[k]))
        poses[k] = start
        pts = points[k]
        window = [points[j] is not None for j in range(k + 1, min(n, k + 1 + REGISTER_WINDOW))]
        if pts is None or not any(window):
            continue
        cloud = np.concatenate([transform_points(poses[j], points[j].xy)  # type: ignore[union-attr]
                                for j in range(k + 1, min(n, k + 1 + REGISTER_WINDOW)) if points[j] is not None])
        field = build_field(endpoint_map(cloud, REGISTER_RESOLUTION, REGISTER_RANGE_M, "<drive>"),
                            pad_m=STACK_BORDER_M)
        found, _ = local_refine(field, pts, model, start, REGISTER_GRID)
        pose: Pose = (float(found[0]), float(found[1]), wrap_angle(float(found[2])))
        overlap = inlier_fraction(field, pts, model, pose)
        if (overlap >= config.min_overlap and inlier_fraction(field, pts, model, start) < overlap - AS_GOOD
                and not _beyond(scans[k], k, pose, odometry[k], to_go[k], config)):
            poses[k] = pose  # a correction within the bound (beyond it, the few scans of a local map
            registered[k] = True  # are no evidence against odometry: the map check at the answer decides)
    return poses, registered


def _beyond(scan: LaserScan, k: int, pose: Pose, guess: Pose, to_go: float, config: DriveConfig) -> str:
    """Why a registered scan sits farther from odometry than allowed ("" when it does not)."""
    shift = math.hypot(pose[0] - guess[0], pose[1] - guess[1])
    swing = abs(wrap_angle(pose[2] - guess[2]))
    bound_m = config.correction_m + config.correction_per_m * to_go
    bound_yaw = config.correction_yaw + config.correction_yaw_per_m * to_go
    if shift <= bound_m and swing <= bound_yaw:
        return ""
    return (
        f"odometry disagrees with the scans: scan {scan.source or k + 1} registers "
        f"{shift:.2f} m and {math.degrees(swing):.1f}° from where odometry puts it, more than the "
        f"{bound_m:.2f} m and {math.degrees(bound_yaw):.1f}° allowed {to_go:.1f} m before the end; "
        "the odometry drifted (or slipped): pick a shorter span, or --stationary for the last scan alone"
    )


def check_at(
    field: DistanceField, drive: Drive, pose: Pose, model: ModelConfig, T_base_lidar: Pose | None = None,
    config: DriveConfig | None = None,
) -> Drive:
    """The drive checked against the map at ``pose`` (its last scan's base in the map).

    Each earlier scan is registered on its own in the map, from where the drive puts it.
    One that the map clearly puts farther from its odometry pose than the correction bound
    (its overlap higher by `AS_GOOD` there) means the odometry drifted beyond what can be
    trusted (or ``pose`` is wrong): `DriveError`. A registration within the bound that
    lowers the scan's cost is kept: the drive comes back with those scans placed by the
    map (a scan-to-map correction of odometry).
    """
    config = config or DriveConfig()
    distance, _ = _path([p for p in drive.odometry])
    to_go = distance[-1] - distance
    poses = list(drive.poses)
    registered = list(drive.registered)
    # the last scan on its own first: the others are placed relative to where the map puts it
    last = scan_points([drive.scans[-1]], model, T_base_lidar).decimate(STACK_POINTS)
    found, cost = local_refine(field, last, model, pose, REGISTER_GRID)
    if cost < float(costs(field, last, model, np.array([pose]))[0]):
        pose = (float(found[0]), float(found[1]), wrap_angle(float(found[2])))
    for k, scan in enumerate(drive.scans[:-1]):
        if not scan.valid.any():
            continue
        pts = scan_points([scan], model, T_base_lidar).decimate(STACK_POINTS)
        start = compose(pose, drive.poses[k])
        found, cost = local_refine(field, pts, model, start, REGISTER_GRID)
        in_map: Pose = (float(found[0]), float(found[1]), wrap_angle(float(found[2])))
        overlap = inlier_fraction(field, pts, model, in_map)
        if overlap < config.min_overlap or cost >= float(costs(field, pts, model, np.array([start]))[0]):
            continue
        relative = _relative(pose, in_map)
        why = _beyond(scan, k, relative, drive.odometry[k], float(to_go[k]), config)
        if why and overlap >= inlier_fraction(field, pts, model, start) + AS_GOOD:
            raise DriveError(why)  # the map clearly puts the scan elsewhere than odometry may
        if not why:
            poses[k] = relative  # within the bound: the map's place (a slide beyond it is ignored)
            registered[k] = True
    return dataclasses.replace(drive, poses=tuple(poses), registered=tuple(registered))


def moved_much(a: Drive, b: Drive) -> bool:
    """Whether some scan of ``b`` sits more than `RESEARCH_M` or `RESEARCH_YAW` from its
    place in ``a`` (the same drive, placed again).
    """
    return any(math.hypot(p[0] - q[0], p[1] - q[1]) > RESEARCH_M or abs(wrap_angle(p[2] - q[2])) > RESEARCH_YAW
               for p, q in zip(a.poses, b.poses, strict=True))


def select_span(scans: Sequence[LaserScan], first: int | None = None, last: int | None = None,
                seconds: float | None = None) -> list[LaserScan]:
    """The scans of a span: ``first``..``last`` (1-based, inclusive), then those of the last
    ``seconds`` before the span's last scan; raises `DriveError` on an empty span.
    """
    n = len(scans)
    lo = 1 if first is None else first
    hi = n if last is None else last
    if not 1 <= lo <= hi <= n:
        raise DriveError(f"the span {lo}..{hi} is not within the {n} scans read (1..{n})")
    picked = list(scans[lo - 1:hi])
    if seconds is not None:
        if not (math.isfinite(seconds) and seconds > 0.0):
            raise DriveError(f"the last seconds must be a positive number, got {seconds!r}")
        end = picked[-1].stamp
        picked = [s for s in picked if end - seconds <= s.stamp <= end]
    return picked


__all__ = ["Drive", "DriveConfig", "DriveError", "check_at", "odometry_distance", "odometry_poses", "plan_drive",
           "select_span", "shows_motion"]
