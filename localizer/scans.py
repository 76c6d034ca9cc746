"""The `LaserScan` model (sensor_msgs/LaserScan semantics) and its readers.

Readers live in `localizer.readers`; this module holds only the data model so that the
model, the search and the GUI depend on one small type.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .geometry import Pose


@dataclass(frozen=True)
class LaserScan:
    """One 2-D laser scan, as ``sensor_msgs/LaserScan`` carries it.

    Attributes
    ----------
    ranges : (n,) float64 metres; ``inf``/``nan`` allowed (no return / invalid).
    angle_min, angle_increment : radians; beam i points at ``angle_min + i * angle_increment``
        in the lidar frame (counter-clockwise from the lidar's x axis).
    range_min, range_max : readings outside ``[range_min, range_max]`` are discarded.
    T_base_lidar : pose of the lidar in the robot base frame, when the source says it
        (ROBOTLASER1 lines, ``/tf_static`` in a bag). ``None`` means unknown.
    reference_pose : the base pose that the log recorded with the scan (CARMEN logs),
        used by ``globloc bench`` as ground truth. ``None`` for live data.
    """

    ranges: np.ndarray
    angle_min: float
    angle_increment: float
    range_min: float
    range_max: float
    frame_id: str = "laser"
    stamp: float = 0.0
    source: str = ""
    T_base_lidar: Pose | None = None
    reference_pose: Pose | None = None

    @property
    def angles(self) -> np.ndarray:
        """Beam angles in the lidar frame."""
        return self.angle_min + self.angle_increment * np.arange(len(self.ranges))

    @property
    def valid(self) -> np.ndarray:
        """Mask of beams with a finite range inside ``[range_min, range_max]``."""
        r = self.ranges
        with np.errstate(invalid="ignore"):
            return np.isfinite(r) & (r >= self.range_min) & (r <= self.range_max)

    def points(self) -> np.ndarray:
        """``(N, 2)`` endpoints of the valid beams in the lidar frame."""
        mask = self.valid
        r = self.ranges[mask]
        a = self.angles[mask]
        return np.stack([r * np.cos(a), r * np.sin(a)], axis=1)

    def to_echo_yaml(self) -> str:
        """Format the scan as one ``ros2 topic echo /scan`` document (how a user would save it)."""
        from .export import yaml_float

        def num(v: float) -> str:
            if np.isnan(v):
                return ".nan"
            if np.isinf(v):
                return ".inf" if v > 0 else "-.inf"
            return yaml_float(v)

        sec = int(np.floor(self.stamp))
        nanosec = int(round((self.stamp - sec) * 1e9))
        angle_max = self.angle_min + self.angle_increment * (len(self.ranges) - 1)
        ranges = "\n".join(f"- {num(r)}" for r in self.ranges)
        return (
            f"header:\n  stamp:\n    sec: {sec}\n    nanosec: {nanosec}\n"
            f"  frame_id: {self.frame_id}\n"
            f"angle_min: {num(self.angle_min)}\nangle_max: {num(angle_max)}\n"
            f"angle_increment: {num(self.angle_increment)}\n"
            f"time_increment: 0.0\nscan_time: 0.0\n"
            f"range_min: {num(self.range_min)}\nrange_max: {num(self.range_max)}\n"
            f"ranges:\n{ranges}\nintensities: []\n---\n"
        )
