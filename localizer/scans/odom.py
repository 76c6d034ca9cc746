"""Odometry in a bag: ``nav_msgs/Odometry`` or ``/tf`` odom → base, interpolated to each scan;
and the base's pose on the map, when the bag has one (`map_poses`).

`read_odometry` picks the source (an ``Odometry`` topic first, ``/odom`` when there are
several; else the ``/tf`` transforms from ``odom`` to a base frame), and
`OdometryTrack.at` interpolates it to a scan's stamp: x, y linearly and yaw along the
shorter way round. A scan outside the track, or in a gap longer than `MAX_GAP_S`, gets
no odometry (`attach_odometry` counts them in a warning).

`map_poses` reads what a localizer or SLAM running while the bag was recorded said of
each scan's base (``globloc calibrate`` learns from them): ``/tf`` map → base (directly,
or map → odom → base), else ``/amcl_pose`` (with the odometry between its updates). Each
``/tf`` link is kept as planar arrays only, and one whose time runs backwards is refused.
"""

from __future__ import annotations

import dataclasses
import math
from array import array
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .. import limits
from .._validate import check_pose
from ..errors import ScanError, shown
from ..geometry import Pose, compose, invert, quaternion_to_yaw, wrap_angle
from .bagio import _call, _field, _guarded, header_stamp
from .laserscan import LaserScan
from .tf import _BASE_FRAMES, _TF_TYPES, _frame

if TYPE_CHECKING:
    from rosbags.highlevel import AnyReader

ODOMETRY_TYPE = "nav_msgs/msg/Odometry"
#: A scan farther than this from the nearest odometry message on either side gets none [s].
MAX_GAP_S = 0.5
#: Odometry messages read from one bag, at most per scan the ``scans`` limit allows.
PER_SCAN_LIMIT = 20
#: A map pose is held this far beyond the first or last sample of its link [s] (never further:
#: a pose extrapolated is no measurement).
MAP_BEYOND_S = 0.1
#: ``/amcl_pose`` updates only when the robot moved: its map → odom is interpolated over gaps up to this [s].
AMCL_GAP_S = 30.0
#: A ``/tf`` link whose stamps run backwards by more than this is refused [s] (two runs in one bag).
BACKWARDS_S = 1.0
#: A quaternion whose squared norm is further than this from 1 is refused (tf2's own tolerance).
UNIT_TOLERANCE = 0.01
POSE_COV_TYPE = "geometry_msgs/msg/PoseWithCovarianceStamped"


@dataclass(frozen=True)
class OdometryTrack:
    """Base poses in the odometry frame over time.

    Attributes
    ----------
    stamps : (N,) seconds, increasing.
    poses : (N, 3) x, y and an unwrapped yaw (continuous over the track).
    source : where it came from, in words ("/odom (nav_msgs/Odometry)").
    """

    stamps: np.ndarray
    poses: np.ndarray
    source: str

    def at(self, stamp: float, max_gap_s: float = MAX_GAP_S, beyond_s: float = 0.0) -> Pose | None:
        """The pose at ``stamp``, or ``None`` outside the track or in a gap over ``max_gap_s``.

        ``beyond_s``: the first (last) pose is held this far before (after) the track.
        """
        t = self.stamps
        if len(t) == 0 or stamp < t[0] - beyond_s or stamp > t[-1] + beyond_s:
            return None
        i = int(np.searchsorted(t, stamp))
        if i == 0 or i == len(t) or t[i] == stamp:
            p = self.poses[min(i, len(t) - 1)]
            return (float(p[0]), float(p[1]), wrap_angle(float(p[2])))
        if t[i] - t[i - 1] > max_gap_s:
            return None
        w = (stamp - t[i - 1]) / (t[i] - t[i - 1])
        p = self.poses[i - 1] + w * (self.poses[i] - self.poses[i - 1])
        return (float(p[0]), float(p[1]), wrap_angle(float(p[2])))


def attach_odometry(scans: Sequence[LaserScan], track: OdometryTrack, label: str) -> tuple[list[LaserScan], str | None]:
    """``scans`` with ``odom_pose`` from ``track``, and a warning when some got none."""
    out = []
    missing = 0
    for scan in scans:
        pose = track.at(scan.stamp)
        missing += pose is None
        out.append(dataclasses.replace(scan, odom_pose=pose, odom_source=track.source if pose else ""))
    if not missing:
        return out, None
    return out, (f"{label}: {missing} of {len(scans)} scans fall outside {track.source} "
                 f"(or in a gap over {MAX_GAP_S} s) and have no odometry")


def read_odometry(
    reader: AnyReader, topics: Mapping[str, Any], label: str, bag: Path, base: str | None = None
) -> OdometryTrack | None:
    """The bag's odometry track, or ``None`` when it has none.

    ``base`` is the base frame the scans' ``T_base_lidar`` refers to; ``/tf`` is searched
    for ``odom`` → ``base`` (else ``base_link``, else ``base_footprint``).
    """
    odom_topics = sorted(name for name, info in topics.items() if info.msgtype == ODOMETRY_TYPE)
    if odom_topics:
        name = "/odom" if "/odom" in odom_topics else odom_topics[0]
        return odometry_track(_odometry_messages(reader, topics[name], name, label, bag), f"{name} (nav_msgs/Odometry)")
    info = topics.get("/tf")
    if info is None or info.msgtype not in _TF_TYPES:
        return None
    bases = (base, *_BASE_FRAMES) if base else _BASE_FRAMES
    found = _tf_links(reader, info, label, bag, lambda parent, _: parent == "odom", "odom")
    for child in bases:
        link = found.get(("odom", child))
        track = None if link is None else link.track(f"/tf odom -> {child}")
        if track is not None:
            return track
    return None


def _budget() -> int:
    return PER_SCAN_LIMIT * limits.active().scans


def _odometry_messages(reader: AnyReader, info: Any, name: str, label: str, bag: Path) -> list[tuple[float, Pose]]:
    samples: list[tuple[float, Pose]] = []
    for connection, t_ns, raw in _guarded(reader.messages(connections=info.connections), label, bag):
        if len(samples) >= _budget():
            raise ScanError(f"{label}: more than {_budget()} {name} messages, {limits.over('scans')}")
        msg = _call(label, bag, reader.deserialize, raw, connection.msgtype)
        where = f"{label}: {name} message {len(samples) + 1}"
        samples.append((header_stamp(_field(msg, "header", where), t_ns, where), odometry_pose(msg, where)))
    return samples


def odometry_pose(msg: object, where: str, what: str = "odometry pose") -> Pose:
    """The planar pose of a ``nav_msgs/Odometry`` (from a bag, or live) or of a
    ``PoseWithCovarianceStamped`` (both keep it at ``pose.pose``), checked.
    """
    pose = _field(_field(msg, "pose", where), "pose", where)
    return _planar(_field(pose, "position", where), _field(pose, "orientation", where), where, what)


class _Link:
    """One ``/tf`` link's samples as planar columns (t, x, y, yaw): 32 bytes a sample, not a tuple's 200."""

    def __init__(self) -> None:
        self.columns = tuple(array("d") for _ in range(4))
        self.backwards = 0.0  # the most its stamps ran backwards, in message order [s]

    def add(self, stamp: float, pose: Pose) -> None:
        t = self.columns[0]
        if t:
            self.backwards = max(self.backwards, t[-1] - stamp)
        for column, value in zip(self.columns, (stamp, *pose), strict=True):
            column.append(value)

    def track(self, source: str) -> OdometryTrack | None:
        t, x, y, yaw = (np.frombuffer(c, dtype=np.float64) if len(c) else np.zeros(0) for c in self.columns)
        return _sorted_track(t, np.stack([x, y, yaw], axis=1), source)


#: The most distinct (parent, child) links `_tf_links` keeps: a robot's tree has tens.
MAX_LINKS = 1000


def _tf_links(reader: AnyReader, info: Any, label: str, bag: Path, wanted: Callable[[str, str], bool],
              what: str) -> dict[tuple[str, str], _Link]:
    """The ``/tf`` transforms of the (parent, child) links ``wanted`` keeps, by link."""
    found: dict[tuple[str, str], _Link] = {}
    count = 0
    for connection, t_ns, raw in _guarded(reader.messages(connections=info.connections), label, bag):
        msg = _call(label, bag, reader.deserialize, raw, connection.msgtype)
        where = f"{label}: /tf message {count + 1}"
        for tf in _field(msg, "transforms", where):
            header = _field(tf, "header", where)
            key = (_frame(_field(header, "frame_id", where)), _frame(_field(tf, "child_frame_id", where)))
            if not wanted(*key):
                continue
            count += 1
            if count > _budget():
                raise ScanError(f"{label}: more than {_budget()} /tf {what} transforms, {limits.over('scans')}")
            transform = _field(tf, "transform", where)
            pose = _planar(_field(transform, "translation", where), _field(transform, "rotation", where),
                           f"{where}: {shown(key[0])} -> {shown(key[1])}", "transform")
            if key not in found and len(found) >= MAX_LINKS:
                raise ScanError(f"{label}: more than {MAX_LINKS} distinct /tf {what} links (parent -> child frames): "
                                "not a robot's transform tree")
            found.setdefault(key, _Link()).add(header_stamp(header, t_ns, where), pose)
    return found


def _planar(position: object, orientation: object, where: str, what: str = "odometry pose") -> Pose:
    """(x, y, yaw) of a position and a quaternion, checked finite, unit and in bounds."""
    try:
        x, y = float(_field(position, "x", where)), float(_field(position, "y", where))
        qx, qy, qz, qw = (float(_field(orientation, c, where)) for c in "xyzw")
    except (TypeError, ValueError, OverflowError):
        raise ScanError(f"{where}: the {what} is not made of numbers") from None
    norm = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
    if not (math.isfinite(norm) and norm > 0.0 and math.isfinite(x) and math.isfinite(y)):
        raise ScanError(f"{where}: the {what} is not finite (or its quaternion is zero)")
    if abs(norm * norm - 1.0) > UNIT_TOLERANCE:
        raise ScanError(f"{where}: the rotation is not a unit quaternion (norm {norm:.3g})")
    pose = (x, y, quaternion_to_yaw(qx / norm, qy / norm, qz / norm, qw / norm))
    check_pose(what, pose, where=f"{where}: ", error=ScanError)
    return pose


def odometry_track(samples: Sequence[tuple[float, Pose]], source: str) -> OdometryTrack | None:
    """The samples sorted by stamp (ties: the last kept), yaw unwrapped."""
    if not samples:
        return None
    return _sorted_track(np.array([s for s, _ in samples]), np.array([p for _, p in samples], dtype=np.float64),
                         source)


def _sorted_track(stamps: np.ndarray, poses: np.ndarray, source: str) -> OdometryTrack | None:
    if not len(stamps):
        return None
    order = np.argsort(stamps, kind="stable")
    stamps, poses = stamps[order], poses[order]
    keep = np.append(np.diff(stamps) > 0.0, True)  # of equal stamps, the last
    stamps, poses = stamps[keep], poses[keep]
    poses[:, 2] = np.unwrap(poses[:, 2])
    return OdometryTrack(stamps, poses, source)


@dataclass(frozen=True)
class MapPoses:
    """Each scan's base pose on the map as the bag recorded it (``None``: none at its time), and from where."""

    poses: tuple[Pose | None, ...]
    source: str


def map_poses(reader: AnyReader, topics: Mapping[str, Any], label: str, bag: Path,
              stamps: Sequence[float]) -> MapPoses | None:
    """The base's map pose at each of ``stamps``: ``/tf`` map → base, else ``/amcl_pose``; ``None`` without either.

    A stamp beyond a link's first or last sample by more than `MAP_BEYOND_S`, or in a gap
    of it over `MAX_GAP_S`, gets ``None``.
    """
    info = topics.get("/tf")
    links: dict[tuple[str, str], _Link] = {}
    if info is not None and info.msgtype in _TF_TYPES:
        links = _tf_links(reader, info, label, bag, lambda p, c: p == "map" or c in _BASE_FRAMES, "map / base")
    for (parent, child), link in links.items():
        if link.backwards > BACKWARDS_S:
            raise ScanError(f"{label}: /tf {shown(parent)} -> {shown(child)}: time runs backwards by "
                            f"{link.backwards:.3g} s (several runs in one bag? calibrate needs one)")
    found = _map_chain(links, stamps)
    if found is not None:
        return found
    amcl = topics.get("/amcl_pose")
    if amcl is None or amcl.msgtype != POSE_COV_TYPE:
        return None
    track = _amcl_link(reader, amcl, label, bag).track("/amcl_pose")
    if track is None:
        return None
    odom = read_odometry(reader, topics, label, bag)
    if odom is None:
        return MapPoses(tuple(track.at(t, MAX_GAP_S, MAP_BEYOND_S) for t in stamps), "/amcl_pose")
    # map → odom at each update, interpolated between updates: odometry carries the pose between them
    corrections = [(float(t), compose((float(p[0]), float(p[1]), float(p[2])), invert(o)))
                   for t, p in zip(track.stamps, track.poses, strict=True) if (o := odom.at(float(t))) is not None]
    map_odom = odometry_track(corrections, "/amcl_pose")
    poses = [None if map_odom is None else _chained(map_odom.at(t, AMCL_GAP_S, MAP_BEYOND_S), odom.at(t))
             for t in stamps]
    return MapPoses(tuple(poses), f"/amcl_pose with {odom.source}")


def _map_chain(links: Mapping[tuple[str, str], _Link], stamps: Sequence[float]) -> MapPoses | None:
    """The map pose: map → base directly, else map → X → base, at each stamp."""
    for base in _BASE_FRAMES:
        direct = links.get(("map", base))
        if direct is not None:
            track = direct.track(f"/tf map->{base}")
            if track is not None:
                return MapPoses(tuple(track.at(t, MAX_GAP_S, MAP_BEYOND_S) for t in stamps), track.source)
    for base in _BASE_FRAMES:
        for (parent, child), link in sorted(links.items()):
            below = links.get((child, base))
            if parent != "map" or below is None:
                continue
            upper, lower = link.track("map"), below.track(child)
            if upper is None or lower is None:
                continue
            poses = [_chained(upper.at(t, MAX_GAP_S, MAP_BEYOND_S), lower.at(t, MAX_GAP_S, MAP_BEYOND_S))
                     for t in stamps]
            return MapPoses(tuple(poses), f"/tf map->{child}->{base}")
    return None


def _chained(a: Pose | None, b: Pose | None) -> Pose | None:
    return None if a is None or b is None else compose(a, b)


def _amcl_link(reader: AnyReader, info: Any, label: str, bag: Path) -> _Link:
    """``/amcl_pose``'s planar poses, as a `_Link`'s columns."""
    link = _Link()
    for connection, t_ns, raw in _guarded(reader.messages(connections=info.connections), label, bag):
        count = len(link.columns[0])
        if count >= _budget():
            raise ScanError(f"{label}: more than {_budget()} /amcl_pose messages, {limits.over('scans')}")
        msg = _call(label, bag, reader.deserialize, raw, connection.msgtype)
        where = f"{label}: /amcl_pose message {count + 1}"
        link.add(header_stamp(_field(msg, "header", where), t_ns, where), odometry_pose(msg, where, "map pose"))
    return link


__all__ = ["MAX_GAP_S", "MapPoses", "OdometryTrack", "attach_odometry", "map_poses", "odometry_pose", "odometry_track",
           "read_odometry"]
