"""The `LaserScan` data model, with ``sensor_msgs/LaserScan`` semantics.

Only the type lives here, so that the model, the search and the GUI depend on one small
module; the readers and the echo writer are the other modules of `localizer.scans`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..geometry import Pose
from ..limits import RANGE_M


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
    odom_pose : the base pose in the odometry frame when the scan was taken (a CARMEN
        laser line's odometry fields; a bag's ``/odom`` or ``/tf`` odom → base,
        interpolated to ``stamp``); ``None`` when the source has no odometry. Several
        scans with odometry that shows motion are searched as a drive (`localizer.drive`).
    odom_source : where ``odom_pose`` came from, in words ("" without one).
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
    odom_pose: Pose | None = None
    odom_source: str = ""

    @property
    def angles(self) -> np.ndarray:
        """Beam angles in the lidar frame."""
        return self.angle_min + self.angle_increment * np.arange(len(self.ranges))

    @property
    def valid(self) -> np.ndarray:
        """Mask of beams with a finite range inside ``[range_min, range_max]``.

        A reading beyond `localizer.limits.RANGE_M` (1 km) is never valid, whatever
        ``range_max`` says: no 2-D lidar measures that far, and such a value would only
        overflow the search's arithmetic.
        """
        r = self.ranges
        with np.errstate(invalid="ignore"):
            mask: np.ndarray = np.isfinite(r) & (r >= self.range_min) & (r <= self.range_max) & (r <= RANGE_M)
        return mask

    def points(self) -> np.ndarray:
        """``(N, 2)`` endpoints of the valid beams in the lidar frame."""
        mask = self.valid
        r = self.ranges[mask]
        a = self.angles[mask]
        return np.stack([r * np.cos(a), r * np.sin(a)], axis=1)
