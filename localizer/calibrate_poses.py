"""Where `globloc calibrate` gets each scan's pose on the map: from the log, or tracked from odometry.

A map's profile is learned from scans at their true poses (`localizer.calibrate`). The
log that built a map usually says them: a CARMEN log's corrected laser poses, a bag's
``/tf`` map → base or ``/amcl_pose`` (`localizer.scans.bag.read_map_poses`). A bag recorded
without a localizer has only odometry; `posed_scans` then finds the poses itself:

1. the first scans (`START_M` of driving) are localized globally, as a drive
   (`localizer.api.localize`); the last of them is placed;
2. each later scan's pose is predicted from the last placed one by odometry's increment,
   and once odometry has moved or turned far enough since (the log's path over the scans
   wanted, within `SETTLE_MIN_M` .. `SETTLE_M`), settled on the map by the local
   refinement a clicked guess gets (`localizer.api.refine_pose`, on at most `SETTLE_POINTS`
   points); accepted when the settle is small (`ACCEPT_M` + `ACCEPT_PER_M` · the path
   since) and it fits (`MIN_INLIERS`); a rejected scan is carried on by odometry alone;
3. after `LOST_AFTER` rejections in a row, or an odometry jump (`JUMP_M`), the track is
   lost and the next scans are localized globally again (at most `MAX_PLACES` searches).

Only the settled, accepted scans get a pose: the scans between them are left out (the
calibration samples a few hundred anyway), and a 20 000-scan log costs a few thousand
local refinements. What a tracked pose cannot tell: it is settled on the map by the same
refinement the calibration measures with, so the NEES against it is about zero and says
nothing of the covariance's scale; `localizer.calibrate.kappa_scale` then keeps κ at 1.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

from .drive import DriveConfig
from .errors import LocalizerError
from .geometry import Pose, compose, invert, wrap_angle
from .prepared import PreparedMap
from .scans import LaserScan
from .scans.odom import MAP_BEYOND_S, MAX_GAP_S, MapPoses
from .settings import Settings

#: The profile's source for each way the poses came (a bag's /tf and /amcl_pose name their links).
CARMEN = "CARMEN corrected poses"
LOGGED = "the poses logged with the scans"
TRACKED = "tracked from odometry"
#: Path [m] of the scans localized globally to start (or restart) the track.
START_M = 2.0
#: Odometry motion since the last placed scan after which a scan is settled on the map [m, rad],
#: at most: a log is settled about ``wanted`` times over its path, but at least every `SETTLE_M`
#: (odometry is trusted no further) and at most every `SETTLE_MIN_M`.
SETTLE_M = 3.0
SETTLE_YAW = math.radians(75.0)
SETTLE_MIN_M = 0.5
SETTLE_MIN_YAW = math.radians(20.0)
#: Settled scans sought over a log by default (twice what `localizer.calibrate` samples).
WANTED = 400
#: Points a settle uses at most (a tracked pose needs no more; a 20 000-scan log stays cheap).
SETTLE_POINTS = 360
#: A settle may move the prediction this far, plus `ACCEPT_PER_M` per metre of path since [m, rad].
ACCEPT_M = 0.3
ACCEPT_PER_M = 0.1
ACCEPT_YAW = math.radians(6.0)
ACCEPT_YAW_PER_M = math.radians(2.0)
#: Least share of a settled scan's points on the map's walls, for a settle or a global placement.
MIN_INLIERS = 0.6
#: Rejections in a row that lose the track.
LOST_AFTER = 3
#: An odometry step between two scans longer than this [m] (or faster than `JUMP_SPEED`) is a jump.
JUMP_M = 2.0
JUMP_SPEED = 3.0
#: Global localizations at most, each a full search (the first `FIRST_TRIES` of them may all fail
#: before the log is refused: its first scans do not fit the map).
MAX_PLACES = 40
FIRST_TRIES = 3
#: Where a bag's map pose is looked for around a scan's time, in words (`localizer.scans.odom.map_poses`).
MAX_GAP_HINT = f"{MAP_BEYOND_S:g} s of a link's first or last transform, and in no gap over {MAX_GAP_S:g} s"


@dataclass(frozen=True)
class PosedScans:
    """The scans with ``reference_pose`` where their map pose is known, and how it was found.

    Attributes
    ----------
    scans : all the scans, in log order; ``reference_pose`` set on those with a map pose.
    how : where the poses came from ("CARMEN corrected poses", "/tf map->odom->base_link",
        "/amcl_pose", "tracked from odometry").
    counts : what happened to the scans, by what (`note` says it in words).
    """

    scans: tuple[LaserScan, ...]
    how: str
    counts: dict[str, int] = field(default_factory=dict)

    @property
    def tracked(self) -> bool:
        """Whether the poses were tracked here, on this map (so they say nothing of κ)."""
        return self.how == TRACKED

    @property
    def n_posed(self) -> int:
        """Scans with a map pose."""
        return sum(s.reference_pose is not None for s in self.scans)

    def to_dict(self) -> dict[str, object]:
        """As ``globloc calibrate --json`` prints it under ``"poses"``."""
        return {"how": self.how, "tracked": self.tracked, "posed": self.n_posed, "scans": len(self.scans),
                "counts": dict(self.counts)}

    def note(self) -> str:
        """One line for the CLI: where the poses came from, how many scans got one, and why the others did not."""
        parts = "; ".join(f"{n} {what}" for what, n in self.counts.items() if n)
        return f"poses {self.how}: {self.n_posed} of {len(self.scans)} scans have one ({parts or 'all'})"


def posed_scans(
    scans: Sequence[LaserScan],
    prepared: PreparedMap,
    settings: Settings | None = None,
    *,
    map_poses: MapPoses | None = None,
    track: bool = False,
    source: str = "<log>",
    logged: str = LOGGED,
    wanted: int = WANTED,
    progress: Callable[[float], object] | None = None,
) -> PosedScans:
    """``scans`` with their map poses: ``map_poses`` (a bag's), else their own, else tracked.

    ``track``: ignore the poses the log has and track them from odometry (to check the
    tracking against them, or when they are not of this map); ``logged`` names the scans'
    own poses (`CARMEN` for a CARMEN log); ``wanted``: about how many scans to settle
    when tracking; ``progress(fraction)`` as it tracks (the GUI's Cancel raises through it).
    Raises `LocalizerError` with a one-line reason when there is no way to pose them.
    """
    settings = settings or Settings()
    if map_poses is not None and not track:
        if len(map_poses.poses) != len(scans):
            raise LocalizerError(f"{source}: {len(map_poses.poses)} map poses for {len(scans)} scans")
        posed = tuple(dataclasses.replace(s, reference_pose=p) for s, p in zip(scans, map_poses.poses, strict=True))
        missing = sum(p is None for p in map_poses.poses)
        if missing == len(scans):
            raise LocalizerError(f"{source}: {map_poses.source} covers none of the scans' times "
                                 f"(a map pose is taken within {MAX_GAP_HINT})")
        return PosedScans(posed, map_poses.source, {"left out: no map pose at its time": missing})
    if not track and any(s.reference_pose is not None for s in scans):
        missing = sum(s.reference_pose is None for s in scans)
        return PosedScans(tuple(scans), logged, {"left out: no logged pose": missing})
    bare = [dataclasses.replace(s, reference_pose=None) for s in scans]
    check_posable(bare, source)
    return _Tracker(bare, prepared, settings, source, wanted).run(progress)


def check_posable(scans: Sequence[LaserScan], label: str, map_poses: MapPoses | None = None) -> None:
    """Raise `LocalizerError` in one line unless the log gives its scans map poses, or odometry to track them by.

    `posed_scans` checks with it, and the GUI's "Calibrate from a log" before any work.
    """
    if map_poses is None and not any(s.reference_pose is not None or s.odom_pose is not None for s in scans):
        raise LocalizerError(
            f"{label}: its scans carry no map pose and no odometry; calibrate needs the poses SLAM gave "
            "them (a CARMEN log's corrected poses, a bag's /tf map -> base_link or /amcl_pose) or odometry to "
            "track them on the map from")


class _Tracker:
    """The odometry tracking of `posed_scans` (see the module)."""

    def __init__(self, scans: list[LaserScan], prepared: PreparedMap, settings: Settings, source: str,
                 wanted: int) -> None:
        self.scans, self.prepared, self.settings, self.source = scans, prepared, settings, source
        odometry = [s for s in scans if s.odom_pose is not None]
        path = sum(_step_m(a, b) for a, b in itertools.pairwise(odometry) if not _jump(a, b))
        share = min(max(path / max(wanted, 1) / SETTLE_M, SETTLE_MIN_M / SETTLE_M), 1.0)
        self.settle_m, self.settle_yaw = SETTLE_M * share, max(SETTLE_YAW * share, SETTLE_MIN_YAW)
        self.poses: list[Pose | None] = [None] * len(scans)
        #: scans posed and left out, by why; then what happened on the way
        self.counts = {"settled on the map": 0, "placed by a global localization": 0,
                       "left out: between settled scans": 0, "left out: settle rejected": 0,
                       "left out: in a global localization's drive": 0, "left out: without odometry": 0,
                       "left out: no valid beam": 0,
                       "left out: never placed": 0, "global localizations failed": 0, "track lost": 0,
                       "odometry jumps": 0}
        self.last_reason = ""

    def run(self, progress: Callable[[float], object] | None = None) -> PosedScans:
        from .api import refine_pose

        counts, n = self.counts, len(self.scans)
        light = self.settings.replace(fine_points=min(self.settings.search.fine_points, SETTLE_POINTS))
        i = 0
        anchor: tuple[Pose, Pose] | None = None  # (map pose, odometry pose) of the last placed scan
        path = turn = 0.0  # odometry motion since the anchor
        misses = 0
        previous: LaserScan | None = None  # the last scan with odometry
        while i < n:
            if progress is not None and i % 100 == 0:
                progress(i / n)
            scan = self.scans[i]
            odom = scan.odom_pose
            if odom is None or not scan.valid.any():
                counts["left out: without odometry" if odom is None else "left out: no valid beam"] += 1
                i += 1
                continue
            if previous is not None and _jump(previous, scan):
                counts["odometry jumps"] += 1
                anchor = None
            if anchor is None:
                if self._places() >= MAX_PLACES:
                    counts["left out: never placed"] += sum(s.odom_pose is not None for s in self.scans[i:])
                    break
                end, placed = self._place(i)
                counts["left out: in a global localization's drive"] += end - i
                previous, i = self.scans[end], end + 1
                if placed is None:
                    counts["left out: never placed"] += 1
                    continue
                self.poses[end] = placed
                counts["placed by a global localization"] += 1
                anchor, path, turn, misses = (placed, self.scans[end].odom_pose), 0.0, 0.0, 0  # type: ignore[assignment]
                continue
            assert previous is not None  # an anchor was placed on an earlier scan with odometry
            path += _step_m(previous, scan)
            turn += abs(wrap_angle(odom[2] - previous.odom_pose[2]))  # type: ignore[index]
            previous = scan
            i += 1
            predicted = compose(anchor[0], compose(invert(anchor[1]), odom))
            if path < self.settle_m and turn < self.settle_yaw and misses == 0:
                counts["left out: between settled scans"] += 1
                continue
            settled = refine_pose(self.prepared, [scan], predicted, light, T_base_lidar=scan.T_base_lidar)
            shift = math.hypot(settled.pose[0] - predicted[0], settled.pose[1] - predicted[1])
            swing = abs(wrap_angle(settled.pose[2] - predicted[2]))
            if (shift <= ACCEPT_M + ACCEPT_PER_M * path and swing <= ACCEPT_YAW + ACCEPT_YAW_PER_M * path
                    and settled.inlier_fraction >= MIN_INLIERS):
                self.poses[i - 1] = settled.pose
                counts["settled on the map"] += 1
                anchor, path, turn, misses = (settled.pose, odom), 0.0, 0.0, 0
                continue
            counts["left out: settle rejected"] += 1
            misses += 1
            anchor = (predicted, odom)  # carried on by odometry alone; the path since still counts
            if misses >= LOST_AFTER:
                counts["track lost"] += 1
                anchor = None
        if not any(p is not None for p in self.poses):
            why = self.last_reason or "no scan has both odometry and a valid beam"
            raise LocalizerError(f"{self.source}: could not place the first scans on the map: {why}")
        posed = tuple(dataclasses.replace(s, reference_pose=p) for s, p in zip(self.scans, self.poses, strict=True))
        return PosedScans(posed, TRACKED, {k: v for k, v in counts.items() if v})

    def _places(self) -> int:
        return self.counts["placed by a global localization"] + self.counts["global localizations failed"]

    def _place(self, start: int) -> tuple[int, Pose | None]:
        """Localize the scans from ``start`` globally: (the last one's index, its map pose or ``None``)."""
        from .api import localize
        from .drive import shows_motion

        window = self._window(start)
        end = window[-1]
        scans = [self.scans[k] for k in window]
        tried = self._places()
        try:
            hyps = localize(self.prepared, scans, self.settings, profile=None)
        except LocalizerError as err:
            return self._failed(end, tried, str(err))
        if not hyps.candidates:
            return self._failed(end, tried, "the search found no pose")
        best = hyps.candidates[0]
        what = f"{len(scans)} scans" + (" driving" if shows_motion(scans) else "")
        if hyps.ambiguous:
            return self._failed(end, tried, f"{what} localized ambiguously ({hyps.ambiguity_note})")
        if best.inlier_fraction < MIN_INLIERS:
            return self._failed(end, tried, f"{what} fit the map poorly at the best pose "
                                f"({best.inlier_fraction:.0%} of the points on walls, {MIN_INLIERS:.0%} needed)")
        return end, best.pose

    def _failed(self, end: int, tried: int, reason: str) -> tuple[int, None]:
        self.counts["global localizations failed"] += 1
        self.last_reason = reason
        if not any(p is not None for p in self.poses) and tried + 1 >= FIRST_TRIES:
            raise LocalizerError(f"{self.source}: could not place the first scans on the map: {reason}")
        return end, None

    def _window(self, start: int) -> list[int]:
        """The scans with odometry from ``start`` over `START_M` of path (within the drive limits)."""
        limit = DriveConfig().max_distance_m
        window = [start]
        path = 0.0
        for k in range(start + 1, len(self.scans)):
            scan = self.scans[k]
            if scan.odom_pose is None or not scan.valid.any() or _jump(self.scans[window[-1]], scan):
                break
            step = _step_m(self.scans[window[-1]], scan)
            if path + step > limit:
                break
            window.append(k)
            path += step
            if path >= START_M:
                break
        return window


def _jump(a: LaserScan, b: LaserScan) -> bool:
    """Whether odometry jumps from ``a`` to ``b`` (further than a robot drives between scans)."""
    dt = b.stamp - a.stamp
    return _step_m(a, b) > max(JUMP_M, JUMP_SPEED * dt if dt > 0.0 else 0.0)


def _step_m(a: LaserScan, b: LaserScan) -> float:
    pa, pb = a.odom_pose, b.odom_pose
    return 0.0 if pa is None or pb is None else math.hypot(pb[0] - pa[0], pb[1] - pa[1])


__all__ = ["CARMEN", "LOGGED", "TRACKED", "PosedScans", "posed_scans"]
