"""Small synthetic maps and ray-cast scans for tests (hand-checkable geometry)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from localizer.maps import FREE, OCCUPIED, UNKNOWN, OccupancyMap, world_to_cell
from localizer.scans import LaserScan


def room_map(width_m: float = 10.0, height_m: float = 6.0, res: float = 0.05,
             origin: tuple[float, float, float] = (0.0, 0.0, 0.0), pillar: bool = True) -> OccupancyMap:
    """A walled room with one-cell walls, unknown outside, and an off-centre pillar."""
    cols, rows = int(round(width_m / res)), int(round(height_m / res))
    data = np.full((rows + 4, cols + 4), UNKNOWN, np.int8)
    data[2:-2, 2:-2] = OCCUPIED
    data[3:-3, 3:-3] = FREE
    if pillar:  # breaks the room's symmetry
        r0, c0 = int(rows * 0.3), int(cols * 0.7)
        data[r0:r0 + 8, c0:c0 + 8] = OCCUPIED
        data[int(rows * 0.7):int(rows * 0.7) + 4, int(cols * 0.2):int(cols * 0.2) + 20] = OCCUPIED
    return OccupancyMap(data, res, origin)


def corridor_map(length_m: float, width_m: float = 2.0, res: float = 0.05) -> OccupancyMap:
    """A straight corridor along x, closed at both ends."""
    cols, rows = int(round(length_m / res)), int(round(width_m / res))
    data = np.full((rows + 2, cols + 2), OCCUPIED, np.int8)
    data[1:-1, 1:-1] = FREE
    return OccupancyMap(data, res, (0.0, 0.0, 0.0))


def raycast(grid: OccupancyMap, pose: tuple[float, float, float], n_beams: int = 360,
            fov: float = 2 * math.pi, range_max: float = 20.0, noise: float = 0.0,
            seed: int = 0) -> LaserScan:
    """March each beam at quarter-cell steps to the first occupied cell."""
    rng = np.random.default_rng(seed)
    angle_min = -fov / 2
    inc = fov / n_beams
    occ = grid.occupied
    ranges = np.full(n_beams, np.inf)
    steps = np.arange(grid.resolution / 4, range_max, grid.resolution / 4)
    for i in range(n_beams):
        th = pose[2] + angle_min + i * inc
        pts = np.stack([pose[0] + steps * math.cos(th), pose[1] + steps * math.sin(th)], axis=1)
        r, c = world_to_cell(grid, pts)
        r, c = np.round(r).astype(int), np.round(c).astype(int)
        inside = (r >= 0) & (c >= 0) & (r < occ.shape[0]) & (c < occ.shape[1])
        hit = np.zeros(len(steps), bool)
        hit[inside] = occ[r[inside], c[inside]]
        if hit.any():
            ranges[i] = steps[np.argmax(hit)] + noise * rng.standard_normal()
    return LaserScan(ranges, angle_min, inc, 0.05, range_max)


def write_carmen(scans, path: Path) -> Path:
    """``scans`` as a CARMEN log of FLASER lines, their reference pose as both poses."""
    lines = []
    for k, s in enumerate(scans):
        x, y, t = s.reference_pose
        r = " ".join(f"{v:.3f}" if math.isfinite(v) else "81.91" for v in s.ranges)
        lines.append(f"FLASER {len(s.ranges)} {r} {x} {y} {t} {x} {y} {t} {k}.0 host {k}.0")
    path.write_text("\n".join(lines) + "\n")
    return path
