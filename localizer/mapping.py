"""Occupancy maps built from scans with known poses (for `globloc bench` and fixtures)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from .errors import ScanError
from .geometry import Pose, compose, transform_points
from .kernels.ray import _raycast_counts
from .maps import FREE, OCCUPIED, UNKNOWN, OccupancyMap
from .scans import LaserScan


def build_map(
    scans: Sequence[LaserScan],
    poses: Sequence[Pose],
    resolution: float = 0.05,
    margin_m: float = 1.0,
    max_ray_m: float = 30.0,
    occupied_ratio: float = 0.25,
) -> OccupancyMap:
    """Count ray hits and pass-throughs into a trinary grid (origin yaw 0).

    A cell is occupied when at least ``occupied_ratio`` of the rays that reached it ended
    there, free when rays only passed, unknown when no ray touched it. Readings longer
    than ``max_ray_m`` are left out, as a mapper would.
    """
    if len(scans) != len(poses) or not scans:
        raise ScanError("build_map needs one pose per scan and at least one scan")
    starts, ends = [], []
    for scan, pose in zip(scans, poses, strict=True):
        mount = compose(pose, scan.T_base_lidar or (0.0, 0.0, 0.0))
        keep = scan.valid & (scan.ranges <= max_ray_m)
        r, a = scan.ranges[keep], scan.angles[keep]
        pts = transform_points(mount, np.stack([r * np.cos(a), r * np.sin(a)], axis=1))
        ends.append(pts)
        starts.append(np.repeat([[mount[0], mount[1]]], len(pts), axis=0))
    start = np.concatenate(starts)
    end = np.concatenate(ends)
    lo = np.minimum(start.min(axis=0), end.min(axis=0)) - margin_m
    hi = np.maximum(start.max(axis=0), end.max(axis=0)) + margin_m
    cols = int(math.ceil((hi[0] - lo[0]) / resolution))
    rows = int(math.ceil((hi[1] - lo[1]) / resolution))
    hits = np.zeros((rows, cols), dtype=np.int64)
    passes = np.zeros((rows, cols), dtype=np.int64)
    s = np.ascontiguousarray(start - lo)
    e = np.ascontiguousarray(end - lo)
    _raycast_counts(
        hits, passes, float(resolution), rows, s[:, 0].copy(), s[:, 1].copy(),
        e[:, 0].copy(), e[:, 1].copy(), np.ones(len(e), dtype=np.bool_),
    )
    data = np.full((rows, cols), UNKNOWN, dtype=np.int8)
    touched = (hits + passes) > 0
    data[touched] = FREE
    data[(hits > 0) & (hits >= occupied_ratio * (hits + passes))] = OCCUPIED
    return OccupancyMap(
        data=data,
        resolution=float(resolution),
        origin=(float(lo[0]), float(lo[1]), 0.0),
        source="<built from log>",
    )
