"""What the live watchdog says (`WatchView`), for the Watch folder, ``/diagnostics`` and ``/globloc/watch``.

Plain data and words, no rclpy: `localizer.ros.watch.WatchLink.view` makes one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..geometry import Pose
from ..hypotheses import json_safe
from ..maps import OccupancyMap
from ..scans.laserscan import LaserScan
from ..watch import Proposal, SearchRequest


@dataclass(frozen=True)
class WatchView:
    """What the watchdog says now, for a page or a log line (`WatchLink.view`).

    ``scan`` and ``stack_pose`` are the last scored scan's; ``proposal_now`` is the proposal
    carried by the odometry since its scan (what would be sent), ``proposal_search`` the
    search that found it (its scans, and the stack's pose at the last one);
    ``cpu_per_scored_s`` the process's CPU time per scored scan (over those scored while no
    search ran).
    """

    state: str
    reason: str
    score: float
    statistic: float
    threshold: float
    doubtful_level: float
    false_alarms_per_hour: float
    rate_hz: float
    pose_source: str
    map_note: str
    stack_pose: Pose | None
    scan: LaserScan | None
    proposal: Proposal | None
    proposal_now: Pose | None
    proposal_search: SearchRequest | None
    searching: bool
    steps: int
    scored: int
    searches: int
    published: int
    note: str
    cpu_per_scored_s: float

    def to_dict(self) -> dict[str, Any]:
        """The JSON of ``/globloc/watch``."""
        p = self.proposal_now
        doc: dict[str, Any] = json_safe({
            "state": self.state, "reason": self.reason, "score": self.score, "statistic": self.statistic,
            "threshold": self.threshold, "false_alarms_per_hour": self.false_alarms_per_hour,
            "pose_source": self.pose_source, "map": self.map_note,
            "stack_pose": None if self.stack_pose is None else list(self.stack_pose),
            "proposal": None if p is None or self.proposal is None else
            {**self.proposal.to_dict(), "x": p[0], "y": p[1], "yaw": p[2]},
            "searching": self.searching, "steps": self.steps, "scored": self.scored, "published": self.published,
            "note": self.note})
        return doc

    def key_values(self) -> list[tuple[str, str]]:
        """The key values of the ``/diagnostics`` status."""
        p = self.proposal_now
        kv = [("state", self.state), ("score", f"{self.score:.2f}"), ("statistic", f"{self.statistic:.2f}"),
              ("threshold", f"{self.threshold:.2f}"), ("false alarms/h promised", f"{self.false_alarms_per_hour:.3g}"),
              ("pose source", self.pose_source), ("map", self.map_note)]
        if p is not None:
            kv += [("proposal x", f"{p[0]:.3f}"), ("proposal y", f"{p[1]:.3f}"),
                   ("proposal yaw", f"{math.degrees(p[2]):.1f}")]
        return kv + ([("note", self.note)] if self.note else [])


def map_note(watched: OccupancyMap, robot: OccupancyMap | None, name: str) -> str:
    """Whether the robot's ``/map`` is the map watched against, in words."""
    if robot is None:
        return f"watching against {name}; no /map from the robot yet"
    same = (robot.shape == watched.shape and math.isclose(robot.resolution, watched.resolution, rel_tol=1e-6)
            and np.allclose(robot.origin, watched.origin, atol=1e-6) and np.array_equal(robot.data, watched.data))
    if same:
        return f"watching against {name}; the robot's /map is the same"
    return (f"watching against {name}; the robot's /map differs ({robot.shape[1]} x {robot.shape[0]} cells at "
            f"{robot.resolution:g} m): the watchdog keeps to {name}")
