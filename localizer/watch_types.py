"""What the lost-robot watchdog (`localizer.watch`) says: each step, its proposals and the
searches it asks for; plain records, for ``--json``, the node and the page.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal

from .geometry import Pose, compose, invert
from .hypotheses import json_number
from .scans import LaserScan

State = Literal["tracking", "doubtful", "lost"]


@dataclass(frozen=True)
class Proposal:
    """A pose the watchdog proposes for the robot, with the search that found it."""

    pose: Pose
    stamp: float
    n_scans: int
    probability: float
    reason: str
    odom_pose: Pose | None = None

    def carried_to(self, odom_pose: Pose | None) -> Pose:
        """The proposed pose carried forward by the odometry since its scan (the robot may have
        driven on while the search ran); the pose itself without odometry at both ends.
        """
        if self.odom_pose is None or odom_pose is None:
            return self.pose
        return compose(self.pose, compose(invert(self.odom_pose), odom_pose))

    def to_dict(self) -> dict[str, Any]:
        """For ``--json``."""
        return {"x": self.pose[0], "y": self.pose[1], "yaw": self.pose[2], "stamp": self.stamp,
                "n_scans": self.n_scans, "probability": json_number(self.probability), "reason": self.reason}


@dataclass(frozen=True)
class SearchRequest:
    """A global search the watchdog wants: over ``scans`` (the doubt's scans, a drive when
    their odometry shows motion), to compare with ``stack_pose`` at the last one's ``stamp``.

    ``step(..., search=False)`` hands it over instead of searching (a live node runs
    `Watchdog.search` in a worker thread and gives the answer back to `Watchdog.resolve`).
    """

    scans: tuple[LaserScan, ...]
    stack_pose: Pose
    stamp: float
    odom_pose: Pose | None
    why: str
    statistic: float = 0.0


@dataclass(frozen=True)
class WatchStep:
    """What the watchdog says after one scan.

    ``scored``: whether this scan was scored (the rate bound skips some); ``score``: its
    evidence (NaN when not scored); ``statistic``: the CUSUM after it.
    """

    stamp: float
    state: State
    reason: str
    scored: bool
    score: float
    statistic: float
    stack_pose: Pose
    refined: Pose | None = None
    fit: float = math.nan
    moved_m: float = math.nan
    proposal: Proposal | None = None
    searched: bool = False
    request: SearchRequest | None = None

    def to_dict(self) -> dict[str, Any]:
        """For ``--json``."""
        return {"stamp": self.stamp, "state": self.state, "reason": self.reason, "scored": self.scored,
                "score": json_number(self.score), "statistic": json_number(self.statistic),
                "stack_pose": list(self.stack_pose), "refined": None if self.refined is None else list(self.refined),
                "fit": json_number(self.fit), "moved_m": json_number(self.moved_m), "searched": self.searched,
                "proposal": None if self.proposal is None else self.proposal.to_dict()}
