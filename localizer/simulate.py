"""Simulated laser scans: ray casting on an `OccupancyMap`, with the faults of real data.

Used by `globloc bench` on maps that come without logs. A simulated scan has range
noise, missing returns (no echo: the reading is ``inf``), readings cut at
``range_max``, and a few unmapped obstacles (people, boxes) standing near the robot,
which the map does not know about and the localizer must tolerate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import frames
from ._types import BoolArray, FloatArray
from .errors import ConfigError, MapError
from .field import build_field
from .geometry import Pose, compose
from .maps import OccupancyMap, world_to_cell
from .scans import LaserScan


@dataclass(frozen=True)
class ScanSimConfig:
    """How a simulated lidar sees the map.

    Attributes
    ----------
    n_beams : beams per scan.
    fov : field of view [rad], centred on the lidar's x axis.
    range_min, range_max : readings outside are invalid; beyond ``range_max`` a beam
        reads ``inf`` (no return).
    sigma_r : Gaussian range noise [m].
    p_missing : chance that a beam returns nothing (``inf``).
    n_obstacles : unmapped round obstacles placed in free space near the robot.
    obstacle_radius : ``(min, max)`` radius of those obstacles [m].
    obstacle_distance : ``(min, max)`` distance of their centres from the robot [m].
    """

    n_beams: int = 360
    fov: float = 2.0 * math.pi
    range_min: float = 0.05
    range_max: float = 30.0
    sigma_r: float = 0.01
    p_missing: float = 0.03
    n_obstacles: int = 2
    obstacle_radius: tuple[float, float] = (0.1, 0.3)
    obstacle_distance: tuple[float, float] = (1.0, 5.0)

    def __post_init__(self) -> None:
        if self.n_beams < 1:
            raise ConfigError(f"n_beams must be >= 1, got {self.n_beams}")
        if not 0.0 < self.fov <= 2.0 * math.pi:
            raise ConfigError(f"fov must lie in (0, 2π], got {self.fov}")
        if not 0.0 <= self.range_min < self.range_max < math.inf:
            raise ConfigError(f"need 0 <= range_min < range_max, got {self.range_min}, {self.range_max}")
        if not (math.isfinite(self.sigma_r) and self.sigma_r >= 0):
            raise ConfigError(f"sigma_r must be >= 0, got {self.sigma_r}")
        if not 0.0 <= self.p_missing < 1.0:
            raise ConfigError(f"p_missing must lie in [0, 1), got {self.p_missing}")
        if self.n_obstacles < 0:
            raise ConfigError(f"n_obstacles must be >= 0, got {self.n_obstacles}")
        lo, hi = self.obstacle_radius
        if not 0.0 < lo <= hi:
            raise ConfigError(f"obstacle_radius must be (min, max) with 0 < min <= max, got {self.obstacle_radius}")
        lo, hi = self.obstacle_distance
        if not 0.0 <= lo <= hi:
            raise ConfigError(
                f"obstacle_distance must be (min, max) with 0 <= min <= max, got {self.obstacle_distance}"
            )


def _march(occupied: BoolArray, grid: OccupancyMap, ox: float, oy: float, angles: FloatArray,
           range_max: float) -> FloatArray:
    """Distance along each ray from (ox, oy) to the first occupied cell (inf if none)."""
    step = grid.resolution / 4.0
    dist = np.full(len(angles), np.inf)
    alive = np.arange(len(angles))
    c, s = np.cos(angles), np.sin(angles)
    frame = grid.frame
    for r in np.arange(step, range_max + step, step):
        if not len(alive):
            break
        rr, cc = frames.cell_containing(frame, *frames.map_to_grid(frame, ox + r * c[alive], oy + r * s[alive]))
        inside = frames.on_map(frame, rr, cc)
        hit = np.zeros(len(alive), dtype=bool)
        hit[inside] = occupied[rr[inside], cc[inside]]
        dist[alive[hit]] = r
        alive = alive[~hit]
    return dist


def _obstacles(grid: OccupancyMap, pose: Pose, config: ScanSimConfig, rng: np.random.Generator) -> BoolArray:
    """Occupied mask of the map plus ``n_obstacles`` discs in free space near ``pose``."""
    occupied: BoolArray = grid.occupied.copy()
    if config.n_obstacles == 0:
        return occupied
    free = grid.free
    placed = 0
    for _ in range(50 * config.n_obstacles):
        if placed == config.n_obstacles:
            break
        radius = rng.uniform(*config.obstacle_radius)
        dist = rng.uniform(config.obstacle_distance[0] + radius + 0.3, config.obstacle_distance[1] + radius + 0.3)
        bearing = rng.uniform(-math.pi, math.pi)
        cx, cy = pose[0] + dist * math.cos(bearing), pose[1] + dist * math.sin(bearing)
        rc, cc = world_to_cell(grid, np.array([[cx, cy]]))
        rows_i, cols_i = frames.cell_containing(grid.frame, *frames.map_to_grid(grid.frame, cx, cy))
        r_i, c_i = int(rows_i), int(cols_i)
        if not (0 <= r_i < free.shape[0] and 0 <= c_i < free.shape[1] and free[r_i, c_i]):
            continue
        k = int(math.ceil(radius / grid.resolution)) + 1
        r0, r1 = max(r_i - k, 0), min(r_i + k + 1, free.shape[0])
        c0, c1 = max(c_i - k, 0), min(c_i + k + 1, free.shape[1])
        rows, cols = np.mgrid[r0:r1, c0:c1]
        disc = (rows - rc[0]) ** 2 + (cols - cc[0]) ** 2 <= (radius / grid.resolution) ** 2
        occupied[r0:r1, c0:c1] |= disc
        placed += 1
    return occupied


def simulate_scan(
    grid: OccupancyMap,
    pose: Pose,
    config: ScanSimConfig | None = None,
    T_base_lidar: Pose = (0.0, 0.0, 0.0),
    seed: int = 0,
) -> LaserScan:
    """A lidar scan taken by a robot standing at ``pose`` (base frame, map frame).

    Rays are marched at quarter-cell steps to the first occupied cell of the map or of
    the unmapped obstacles; then Gaussian noise, missing returns and the range limits
    apply. The scan carries ``reference_pose = pose`` and ``T_base_lidar``.

    Examples
    --------
    >>> import numpy as np
    >>> from localizer.maps import OccupancyMap
    >>> data = np.full((40, 40), 100, np.int8); data[1:-1, 1:-1] = 0
    >>> grid = OccupancyMap(data, 0.1, (0.0, 0.0, 0.0))
    >>> cfg = ScanSimConfig(n_beams=4, sigma_r=0.0, p_missing=0.0, n_obstacles=0)
    >>> simulate_scan(grid, (2.0, 2.0, 0.0), cfg).ranges.round(1).tolist()
    [1.9, 1.9, 1.9, 1.9]
    """
    config = config or ScanSimConfig()
    rng = np.random.default_rng(seed)
    occupied = _obstacles(grid, pose, config, rng)
    lidar = compose(pose, T_base_lidar)
    full = config.fov >= 2.0 * math.pi - 1e-12
    inc = config.fov / config.n_beams if full else config.fov / max(config.n_beams - 1, 1)
    angle_min = -math.pi if full else -config.fov / 2.0
    beams = angle_min + inc * np.arange(config.n_beams, dtype=np.float64)
    ranges = _march(occupied, grid, lidar[0], lidar[1], lidar[2] + beams, config.range_max)
    ranges = ranges + config.sigma_r * rng.standard_normal(config.n_beams)
    ranges[rng.random(config.n_beams) < config.p_missing] = np.inf
    ranges[ranges > config.range_max] = np.inf
    return LaserScan(
        ranges=ranges,
        angle_min=float(angle_min),
        angle_increment=float(inc),
        range_min=config.range_min,
        range_max=config.range_max,
        frame_id="laser",
        source="<simulated>",
        T_base_lidar=T_base_lidar,
        reference_pose=(float(pose[0]), float(pose[1]), float(pose[2])),
    )


def random_free_poses(grid: OccupancyMap, n: int, seed: int = 0, clearance: float = 0.3) -> list[Pose]:
    """``n`` seeded random poses on free cells at least ``clearance`` metres from any wall."""
    field = build_field(grid, pad_m=0.0)
    dist = field.distance
    ok = grid.free & (dist >= clearance)
    rows, cols = np.nonzero(ok)
    if not len(rows):
        raise MapError(f"{grid.source}: no free cell {clearance} m away from the walls")
    rng = np.random.default_rng(seed)
    pick = rng.choice(len(rows), size=n, replace=len(rows) < n)
    right = rng.uniform(0.0, 1.0, n)  # where in its cell, drawn in this order as before
    down = rng.uniform(0.0, 1.0, n)
    x, y = frames.grid_to_map(grid.frame, *frames.cell_to_grid(grid.frame, rows[pick], cols[pick], (down, right)))
    yaw = rng.uniform(-math.pi, math.pi, n)
    return [(float(a), float(b), float(t)) for a, b, t in zip(x, y, yaw, strict=True)]
