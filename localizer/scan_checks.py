"""What a scan set finds out about its own scans: whether a stack stood still, where a drive's scans sit.

`localizer.stack.check_stack` makes a `StackCheck` and `localizer.drive.plan_drive` a
`Drive` (both modules re-export them); `localizer.hypotheses.Hypotheses` holds them as
``stack`` and ``motion``. They live here, low in the import order (geometry only), so
that the result holds them without importing the modules that compute them (no circle).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

from .geometry import Pose, wrap_angle

if TYPE_CHECKING:
    from .scans.laserscan import LaserScan


@dataclass(frozen=True)
class StackCheck:
    """How the stacked scans agree with the first one.

    Attributes
    ----------
    moved : whether any scan disagrees with the first beyond the tolerance.
    spread_m, spread_yaw : the largest offset of a scan from the first [m, rad].
    offsets : each scan's pose in the first scan's base frame (the first is zero).
    overlaps : each scan's share of points near the first scan's endpoints.
    moved_scans : indices of the scans that disagree.
    """

    moved: bool
    spread_m: float
    spread_yaw: float
    offsets: tuple[Pose, ...]
    overlaps: tuple[float, ...]
    moved_scans: tuple[int, ...]

    @property
    def note(self) -> str:
        """The verdict in words, for the user (scans numbered from 1, the first one checked)."""
        return self.describe()

    def describe(self, first: int = 1) -> str:
        """The verdict in words, the scans numbered as the user numbers them: the first checked is ``first``.

        The CLI passes its ``--span`` start, so that its numbers are the GUI's (the file's, from 1).
        """
        if not self.moved:
            return ""
        which = ", ".join(f"#{k + first}" for k in self.moved_scans)
        verb = "sits" if len(self.moved_scans) == 1 else "sit"
        return (
            f"the robot moved while the scans were taken: scan {which} {verb} up to "
            f"{self.spread_m:.2f} m and {math.degrees(self.spread_yaw):.1f}° from scan #{first} "
            "(or sees little of the same); the candidates come from the scans that agree with "
            f"scan #{first} only: check them, or use scans taken standing still"
        )

    def to_dict(self) -> dict[str, object]:
        """As ``--json`` prints it under ``"stack"``."""
        return {
            "moved": self.moved,
            "spread_m": self.spread_m,
            "spread_deg": math.degrees(self.spread_yaw),
            "moved_scans": list(self.moved_scans),
            "overlaps": list(self.overlaps),
        }


@dataclass(frozen=True)
class Drive:
    """The scans of a drive, placed in the frame of the last scan's base.

    Attributes
    ----------
    scans : the scans used, in time order; the last is where the robot is now.
    poses : each scan's base pose in the last scan's base frame, corrected.
    odometry : the same poses as odometry alone gave them.
    registered : whether each scan's pose was corrected by registration.
    span_scans : scans in the span (``scans`` keeps at most ``max_scans`` of them).
    distance_m, turn, duration_s : the path length, summed turn [rad] and time of the span.
    odometry_source : where the odometry came from, in words.
    """

    scans: tuple[LaserScan, ...]
    poses: tuple[Pose, ...]
    odometry: tuple[Pose, ...]
    registered: tuple[bool, ...]
    span_scans: int
    distance_m: float
    turn: float
    duration_s: float
    odometry_source: str

    @property
    def corrections(self) -> list[tuple[float, float]]:
        """Each scan's correction from its odometry pose: (metres, radians)."""
        return [(math.hypot(p[0] - o[0], p[1] - o[1]), abs(wrap_angle(p[2] - o[2])))
                for p, o in zip(self.poses, self.odometry, strict=True)]

    @property
    def note(self) -> str:
        """The drive in words, for the user."""
        return (f"{self.span_scans} scans over {self.distance_m:.1f} m (turning {math.degrees(self.turn):.0f}°), "
                f"odometry from {self.odometry_source}")

    def to_dict(self) -> dict[str, object]:
        """As ``--json`` prints it under ``"motion"``."""
        return {
            "scans": self.span_scans,
            "scans_used": len(self.scans),
            "distance_m": self.distance_m,
            "turn_deg": math.degrees(self.turn),
            "duration_s": self.duration_s,
            "odometry_source": self.odometry_source,
            "max_correction_m": max(c[0] for c in self.corrections),
            "max_correction_deg": math.degrees(max(c[1] for c in self.corrections)),
            "registered": sum(self.registered),
        }


__all__ = ["Drive", "StackCheck"]
