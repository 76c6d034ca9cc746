"""The scans of one search, one object per mode: a robot standing still, or on a short drive.

`localize` runs the same stages whatever the mode (`localizer.api`): the map's
calibration, the scan set, the search on its points, the set's check at the answer
(which may ask for the search once more), the candidates and their verdicts. What
differs between the modes lives here, behind one small protocol (`ScanSet`):

- `StationarySet`: one or more scans taken standing still. Before the search, the stack
  check (`localizer.stack.check_stack`) says whether the robot moved after all; the scans
  that disagree with the first are left out (never search a smear), and the result says
  so (``moved``). Nothing is checked at the answer.
- `DriveSet`: scans whose odometry moves (`localizer.drive.plan_drive`: placed in the
  last scan's base frame). At the answer, `localizer.drive.check_at` registers each scan
  in the map; a drive the map moves by more than a little (`localizer.drive.moved_much`)
  is searched again, placed as the map says, and one that the map then moves again does
  not settle (`DriveError`).

`scan_set` picks the mode. A set is built once for its lidar mount: the stack check and
the drive's registration ran with it, so the points searched use the same one.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

from .drive import DriveError, check_at, moved_much, plan_drive
from .geometry import Pose
from .model import ScanPoints, scan_points
from .scan_checks import Drive, StackCheck
from .stack import check_stack

if TYPE_CHECKING:
    from .prepared import PreparedMap
    from .scans import LaserScan
    from .search.common import SearchResult
    from .settings import Settings


class ScanSet(Protocol):
    """What `localize` asks of a mode; ``stack``, ``motion`` and ``moved`` go into `Hypotheses` as they are."""

    @property
    def stack(self) -> StackCheck | None:
        """Whether the stacked scans agree (standing still), else ``None``."""

    @property
    def motion(self) -> Drive | None:
        """The drive, as the answer placed it (a drive), else ``None``."""

    @property
    def moved(self) -> bool:
        """Whether the robot moved while scans meant to be stacked were taken."""

    def points(self, settings: Settings) -> ScanPoints:
        """The endpoints the search runs on, in the frame of the base whose pose is sought."""

    def check(self, prepared: PreparedMap, result: SearchResult, settings: Settings) -> tuple[ScanSet, bool]:
        """The set as the map places it at ``result``'s best pose, and whether to search that again.

        A set that was searched again answers ``False`` or raises (it never asks a third time).
        """

    def judged_scans(self) -> tuple[LaserScan, ...] | None:
        """The scans whose fit at the answer the consistency verdict reads, when not all of them."""


@dataclass(frozen=True)
class StationarySet:
    """Scans taken standing still, stacked as one (`of` checks the stack first).

    Attributes
    ----------
    scans : the scans searched: all, or those that agree with the first.
    stack : the stack check, ``None`` for one scan or with the check disabled.
    T_base_lidar : the lidar mount given (``None``: each scan's own).
    """

    scans: tuple[LaserScan, ...]
    stack: StackCheck | None = None
    T_base_lidar: Pose | None = None

    @classmethod
    def of(cls, scans: Sequence[LaserScan], settings: Settings, T_base_lidar: Pose | None = None) -> StationarySet:
        """``scans`` with the stack check (several scans, ``settings.stack.enabled``), less the scans that moved."""
        check = settings.stack.enabled and len(scans) > 1
        stack = check_stack(scans, settings.model, T_base_lidar, settings.stack) if check else None
        if stack is not None and stack.moved:
            # never search a smear: search the scans that agree with the first, and say so
            moved = set(stack.moved_scans)  # a set: a stack of thousands of scans stays linear
            scans = [s for k, s in enumerate(scans) if k not in moved]
        return cls(tuple(scans), stack, T_base_lidar)

    @property
    def motion(self) -> None:
        """No drive."""
        return None

    @property
    def moved(self) -> bool:
        """Whether some scan disagreed with the first (it was left out)."""
        return self.stack is not None and self.stack.moved

    def points(self, settings: Settings) -> ScanPoints:
        """Every scan's endpoints, stacked in the one base frame."""
        return scan_points(self.scans, settings.model, self.T_base_lidar)

    def check(self, prepared: PreparedMap, result: SearchResult, settings: Settings) -> tuple[StationarySet, bool]:
        """Nothing to check at the answer: the stack check ran before the search."""
        return self, False

    def judged_scans(self) -> None:
        """All of them: a stack is scans at one pose, as the map's own scans were measured."""
        return None


@dataclass(frozen=True)
class DriveSet:
    """Scans along a short drive, placed in the last scan's base frame (`localizer.drive`).

    Attributes
    ----------
    drive : the scans and their poses: odometry's, chain-registered, then (after `check`)
        the map's at the answer.
    T_base_lidar : the lidar mount given (``None``: each scan's own).
    searched_again : whether this is the drive the map placed at a first answer, searched
        a second time (its check then settles or refuses).
    """

    drive: Drive
    T_base_lidar: Pose | None = None
    searched_again: bool = False

    @property
    def stack(self) -> None:
        """No stack check: the drive's registration says where each scan was."""
        return None

    @property
    def motion(self) -> Drive:
        """The drive searched."""
        return self.drive

    @property
    def moved(self) -> bool:
        """Never: moving is what a drive does."""
        return False

    def points(self, settings: Settings) -> ScanPoints:
        """Every scan's endpoints, each scan placed at its pose in the last scan's base frame."""
        return scan_points(self.drive.scans, settings.model, self.T_base_lidar, self.drive.poses)

    def judged_scans(self) -> tuple[LaserScan, ...]:
        """The last scan alone, whose base the answer places: the map's profile learned single
        scans at their true poses, and the drive's other scans add the odometry's registration
        error, which it never saw (right drives would read as fitting loosely). Whether the
        drive itself fits is the check's (`check`).
        """
        return (self.drive.scans[-1],)

    def check(self, prepared: PreparedMap, result: SearchResult, settings: Settings) -> tuple[DriveSet, bool]:
        """The drive against the map at the answer (`check_at`): odometry that drifted beyond
        the bound is refused (`DriveError`); a drive the map corrects by more than a little is
        to be searched again, placed as the map says; one searched again that the map moves
        again does not settle (`DriveError`). The drive reported is the one searched last.
        """
        if not len(result.poses):
            return self, False
        p = result.poses[0]
        placed = check_at(prepared.field, self.drive, (float(p[0]), float(p[1]), float(p[2])), settings.model,
                          self.T_base_lidar, settings.drive)
        if not moved_much(self.drive, placed):
            return (self if self.searched_again else dataclasses.replace(self, drive=placed)), False
        if self.searched_again:
            raise DriveError("the drive's scans do not settle in the map: placed where the map put them, "
                             "the answer moved and the map moves them again (odometry far off, or a map "
                             "that does not fit): pick a shorter span, or --stationary for the last scan alone")
        return dataclasses.replace(self, drive=placed, searched_again=True), True


def scan_set(scans: Sequence[LaserScan], settings: Settings, T_base_lidar: Pose | None = None) -> ScanSet:
    """The mode of ``scans``: a `DriveSet` when their odometry moves (`plan_drive`), else a `StationarySet`.

    Raises `DriveError` for a drive beyond the drift limits or odometry that disagrees with the scans.
    """
    drive = plan_drive(scans, settings.model, T_base_lidar, settings.drive)
    if drive is not None:
        return DriveSet(drive, T_base_lidar)
    return StationarySet.of(scans, settings, T_base_lidar)


__all__ = ["DriveSet", "ScanSet", "StationarySet", "scan_set"]
