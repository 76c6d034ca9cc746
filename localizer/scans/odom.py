"""Odometry in a bag: ``nav_msgs/Odometry`` or ``/tf`` odom → base, interpolated to each scan.

`read_odometry` picks the source (an ``Odometry`` topic first, ``/odom`` when there are
several; else the ``/tf`` transforms from ``odom`` to a base frame), and
`OdometryTrack.at` interpolates it to a scan's stamp: x, y linearly and yaw along the
shorter way round. A scan outside the track, or in a gap longer than `MAX_GAP_S`, gets
no odometry (`attach_odometry` counts them in a warning).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .. import limits
from .._validate import check_pose
from ..errors import ScanError, shown
from ..geometry import Pose, quaternion_to_yaw, wrap_angle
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

    def at(self, stamp: float) -> Pose | None:
        """The pose at ``stamp``, or ``None`` outside the track or in a gap over `MAX_GAP_S`."""
        t = self.stamps
        if len(t) == 0 or stamp < t[0] or stamp > t[-1]:
            return None
        i = int(np.searchsorted(t, stamp))
        if t[i] == stamp:
            p = self.poses[i]
            return (float(p[0]), float(p[1]), wrap_angle(float(p[2])))
        if t[i] - t[i - 1] > MAX_GAP_S:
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
    found = _tf_messages(reader, info, label, bag)
    for child in bases:
        samples = found.get(("odom", child))
        if samples:
            return odometry_track(samples, f"/tf odom -> {child}")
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


def odometry_pose(msg: object, where: str) -> Pose:
    """The planar base pose of a ``nav_msgs/Odometry`` (from a bag, or live), checked."""
    pose = _field(_field(msg, "pose", where), "pose", where)
    return _planar(_field(pose, "position", where), _field(pose, "orientation", where), where)


_Samples = list[tuple[float, Pose]]


def _tf_messages(reader: AnyReader, info: Any, label: str, bag: Path) -> dict[tuple[str, str], _Samples]:
    """Every ``odom`` → child transform of ``/tf``, by (parent, child)."""
    found: dict[tuple[str, str], _Samples] = {}
    count = 0
    for connection, t_ns, raw in _guarded(reader.messages(connections=info.connections), label, bag):
        msg = _call(label, bag, reader.deserialize, raw, connection.msgtype)
        where = f"{label}: /tf message {count + 1}"
        for tf in _field(msg, "transforms", where):
            header = _field(tf, "header", where)
            key = (_frame(_field(header, "frame_id", where)), _frame(_field(tf, "child_frame_id", where)))
            if key[0] != "odom":
                continue
            count += 1
            if count > _budget():
                raise ScanError(f"{label}: more than {_budget()} /tf odom transforms, {limits.over('scans')}")
            transform = _field(tf, "transform", where)
            pose = _planar(_field(transform, "translation", where), _field(transform, "rotation", where),
                           f"{where}: odom -> {shown(key[1])}")
            found.setdefault(key, []).append((header_stamp(header, t_ns, where), pose))
    return found


def _planar(position: object, orientation: object, where: str) -> Pose:
    """(x, y, yaw) of a position and a quaternion, checked finite and in bounds."""
    try:
        x, y = float(_field(position, "x", where)), float(_field(position, "y", where))
        qx, qy, qz, qw = (float(_field(orientation, c, where)) for c in "xyzw")
    except (TypeError, ValueError, OverflowError):
        raise ScanError(f"{where}: the odometry pose is not made of numbers") from None
    norm = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
    if not (math.isfinite(norm) and norm > 0.0 and math.isfinite(x) and math.isfinite(y)):
        raise ScanError(f"{where}: the odometry pose is not finite (or its quaternion is zero)")
    pose = (x, y, quaternion_to_yaw(qx / norm, qy / norm, qz / norm, qw / norm))
    check_pose("odometry pose", pose, where=f"{where}: ", error=ScanError)
    return pose


def odometry_track(samples: Sequence[tuple[float, Pose]], source: str) -> OdometryTrack | None:
    """The samples sorted by stamp (ties: the last kept), yaw unwrapped."""
    if not samples:
        return None
    stamps = np.array([s for s, _ in samples])
    poses = np.array([p for _, p in samples], dtype=np.float64)
    order = np.argsort(stamps, kind="stable")
    stamps, poses = stamps[order], poses[order]
    keep = np.append(np.diff(stamps) > 0.0, True)  # of equal stamps, the last
    stamps, poses = stamps[keep], poses[keep]
    poses[:, 2] = np.unwrap(poses[:, 2])
    return OdometryTrack(stamps, poses, source)


__all__ = ["MAX_GAP_S", "OdometryTrack", "attach_odometry", "odometry_pose", "odometry_track", "read_odometry"]
