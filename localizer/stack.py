"""Do stacked scans agree? A robot that moved while they were taken smears the stack.

`localize` stacks several scans as one, which is right only if the robot stood still.
`check_stack` registers every scan against the first one, in the first scan's own frame
(a small map made of its endpoints), before any search: if a scan sits more than the
tolerance away, or overlaps the first too little, the robot moved and the result says so
(`Hypotheses.moved`) instead of returning a confident pose from a smear. The scan set
of a robot standing still (`localizer.scanset.StationarySet`) runs it and leaves the scans
that moved out; `StackCheck` lives in `localizer.scan_checks` (re-exported here).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from . import frames
from ._types import FloatArray
from ._validate import check_positive, check_range
from .field import build_field
from .frames import GridFrame
from .geometry import Pose, wrap_angle
from .maps import FREE, OCCUPIED, OccupancyMap
from .model import ModelConfig, inlier_fraction, scan_points
from .scan_checks import StackCheck as StackCheck
from .scans import LaserScan
from .search.common import local_refine
from .search.config import GridConfig

#: Cell size of the first scan's own map [m], and its border around the endpoints [m].
STACK_RESOLUTION = 0.05
STACK_BORDER_M = 1.0
#: Endpoints of the first scan farther than this from the base are left out of its map [m].
STACK_RANGE_M = 40.0
#: Points of each scan used to register it.
STACK_POINTS = 360
#: Scans of one stack registered at most (each costs a few milliseconds, whatever its size).
STACK_MAX_CHECKED = 64


@dataclass(frozen=True)
class StackConfig:
    """When stacked scans disagree.

    Attributes
    ----------
    tolerance_m, tolerance_yaw : a scan registered farther than this from the first
        scan [m, rad] means the robot moved.
    min_overlap : a scan whose registered endpoints fall near the first scan's less
        often than this (share of its points) means the robot moved (or the view changed).
    enabled : whether `localize` checks stacks at all.
    """

    tolerance_m: float = 0.1
    tolerance_yaw: float = math.radians(2.0)
    min_overlap: float = 0.6
    enabled: bool = True

    def __post_init__(self) -> None:
        check_positive("stack_tolerance_m", self.tolerance_m)
        check_positive("stack_tolerance_yaw", self.tolerance_yaw)
        check_range("stack_min_overlap", self.min_overlap, 0.0, 1.0)


def endpoint_map(xy: FloatArray, resolution: float = STACK_RESOLUTION, range_m: float = STACK_RANGE_M,
                 source: str = "<first scan>") -> OccupancyMap:
    """Scan endpoints ``xy`` (base frame) as a map: those within ``range_m`` of the base
    occupied, the rest free.

    The range bound keeps the map small (at most 1 600 x 1 600 cells by default) whatever
    the lidar's longest return; far endpoints pin a registration down least anyway.
    """
    near = xy[np.hypot(xy[:, 0], xy[:, 1]) <= range_m]
    if len(near) == 0:
        near = np.zeros((1, 2))
    lo = np.minimum(near.min(axis=0) - STACK_BORDER_M, -STACK_BORDER_M)  # keep the base origin on the map
    hi = np.maximum(near.max(axis=0) + STACK_BORDER_M, STACK_BORDER_M)
    cols = int(math.ceil((hi[0] - lo[0]) / resolution))
    rows = int(math.ceil((hi[1] - lo[1]) / resolution))
    data = np.full((rows, cols), FREE, np.int8)
    frame = GridFrame(rows, cols, resolution, (float(lo[0]), float(lo[1]), 0.0))
    r, c = frames.cell_containing(frame, near[:, 0] - lo[0], near[:, 1] - lo[1])
    ok = frames.on_map(frame, r, c)
    data[r[ok], c[ok]] = OCCUPIED
    return OccupancyMap(data, resolution, frame.origin, source=source)


def check_stack(
    scans: Sequence[LaserScan],
    model: ModelConfig,
    T_base_lidar: Pose | None = None,
    config: StackConfig | None = None,
) -> StackCheck:
    """Register every scan against the first and say whether the robot moved.

    Each scan is refined from the identity pose by the grid descent of
    `localizer.search.common.local_refine` against a map made of the first scan's
    endpoints; scans without a valid beam are skipped (they say nothing). Of a stack of
    more than `STACK_MAX_CHECKED` scans, that many are registered, evenly spread and the
    last included, so that the work is bounded whatever the stack (`checked_scans`); a
    scan between two registered ones takes the verdict, offset and overlap of the next
    registered one (if the robot moved by then, it may have moved at any scan before).
    """
    config = config or StackConfig()
    zero: Pose = (0.0, 0.0, 0.0)
    n = len(scans)
    offsets: list[Pose] = [zero] * n
    overlaps: list[float] = [1.0] * n
    if n < 2:
        return StackCheck(False, 0.0, 0.0, tuple(offsets), tuple(overlaps), ())
    valid = [k for k, s in enumerate(scans) if s.valid.any()]
    if not valid:
        return StackCheck(False, 0.0, 0.0, tuple(offsets), tuple(overlaps), ())
    first = scan_points([scans[valid[0]]], model, T_base_lidar)
    field = build_field(endpoint_map(first.xy), pad_m=STACK_BORDER_M)
    grid = GridConfig(xy_step=0.2, yaw_step=math.radians(4.0), levels=5)
    others = valid[1:]
    moved_at: dict[int, bool] = {}
    for k in checked_scans(others):
        pts = scan_points([scans[k]], model, T_base_lidar).decimate(STACK_POINTS)
        pose_arr, _ = local_refine(field, pts, model, zero, grid)
        pose: Pose = (float(pose_arr[0]), float(pose_arr[1]), wrap_angle(float(pose_arr[2])))
        offsets[k] = pose
        overlaps[k] = inlier_fraction(field, pts, model, pose)
        moved_at[k] = (
            math.hypot(pose[0], pose[1]) > config.tolerance_m
            or abs(pose[2]) > config.tolerance_yaw
            or overlaps[k] < config.min_overlap
        )
    moved: list[int] = []
    cover = -1
    for k in reversed(others):  # each unregistered scan takes the next registered one's verdict
        if k in moved_at:
            cover = k
        else:
            offsets[k], overlaps[k] = offsets[cover], overlaps[cover]
        if moved_at[cover]:
            moved.append(k)
    moved.reverse()
    spread_m = max(math.hypot(p[0], p[1]) for p in offsets)
    spread_yaw = max(abs(p[2]) for p in offsets)
    return StackCheck(bool(moved), spread_m, spread_yaw, tuple(offsets), tuple(overlaps), tuple(moved))


def checked_scans(indices: Sequence[int], most: int | None = None) -> list[int]:
    """The scans of ``indices`` that `check_stack` registers: all, or ``most`` evenly spread with the last.

    >>> checked_scans(range(1, 11), most=4)
    [1, 4, 7, 10]
    """
    most = STACK_MAX_CHECKED if most is None else most
    if len(indices) <= most:
        return list(indices)
    picks = np.unique(np.linspace(0, len(indices) - 1, most).round().astype(np.int64))
    return [indices[int(i)] for i in picks]
