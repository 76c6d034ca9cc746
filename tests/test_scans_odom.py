"""Odometry read with the scans: a bag's ``nav_msgs/Odometry`` or ``/tf`` odom → base, and
CARMEN laser lines' odometry fields (`localizer.scans.odom`, `localizer.scans.carmen`)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys.store import Typestore

from localizer.errors import ScanError, format_error
from localizer.geometry import yaw_to_quaternion
from localizer.scans import read_scans
from localizer.scans.odom import OdometryTrack, odometry_track
from tests.test_scans_bag import ros1_store, ros2_store, scan_msg
from tests.test_scans_carmen import HEADER, flaser, robotlaser1


def _header(ts: Typestore, sec: float, frame: str) -> object:
    cls = ts.types["std_msgs/msg/Header"]
    extra = {"seq": 0} if "seq" in cls.__dataclass_fields__ else {}
    whole = int(math.floor(sec))
    return cls(stamp=ts.types["builtin_interfaces/msg/Time"](sec=whole, nanosec=int(round((sec - whole) * 1e9))),
               frame_id=frame, **extra)


def odom_msg(ts: Typestore, sec: float, x: float, y: float, yaw: float,
             quat: tuple[float, ...] | None = None) -> object:
    t = ts.types
    qx, qy, qz, qw = quat if quat is not None else yaw_to_quaternion(yaw)
    pose = t["geometry_msgs/msg/Pose"](position=t["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
                                       orientation=t["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw))
    twist = t["geometry_msgs/msg/Twist"](linear=t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
                                         angular=t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0))
    return t["nav_msgs/msg/Odometry"](
        header=_header(ts, sec, "odom"), child_frame_id="base_link",
        pose=t["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
        twist=t["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=np.zeros(36)))


def tf_odom_msg(ts: Typestore, sec: float, x: float, y: float, yaw: float, child: str = "base_link") -> object:
    t = ts.types
    qx, qy, qz, qw = yaw_to_quaternion(yaw)
    tf = t["geometry_msgs/msg/TransformStamped"](
        header=_header(ts, sec, "odom"), child_frame_id=child,
        transform=t["geometry_msgs/msg/Transform"](
            translation=t["geometry_msgs/msg/Vector3"](x=x, y=y, z=0.0),
            rotation=t["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw)))
    return t["tf2_msgs/msg/TFMessage"](transforms=[tf])


def write_drive_bag(path: Path, kind: str, odom: list[object] | None = None, tf: list[object] | None = None,
                    scan_secs: tuple[int, ...] = (5, 6, 7)) -> Path:
    """Scans at ``scan_secs`` (x.5 s) and the given odometry messages, in a bag of ``kind``."""
    ts = ros1_store() if kind == "bag1" else ros2_store()
    writer = Writer1(path) if kind == "bag1" else Writer2(path, version=9)
    serialize = ts.serialize_ros1 if kind == "bag1" else ts.serialize_cdr
    with writer:
        if odom is not None:
            conn = writer.add_connection("/odom", "nav_msgs/msg/Odometry", typestore=ts)
            for i, msg in enumerate(odom):
                writer.write(conn, 100 + i, serialize(msg, "nav_msgs/msg/Odometry"))
        if tf is not None:
            conn = writer.add_connection("/tf", "tf2_msgs/msg/TFMessage", typestore=ts)
            for i, msg in enumerate(tf):
                writer.write(conn, 100 + i, serialize(msg, "tf2_msgs/msg/TFMessage"))
        conn = writer.add_connection("/scan", "sensor_msgs/msg/LaserScan", typestore=ts)
        for i, sec in enumerate(scan_secs):
            writer.write(conn, 1000 + i, serialize(scan_msg(ts, [1.0, 2.0, 3.0, 4.0, 5.0], sec=sec),
                                                   "sensor_msgs/msg/LaserScan"))
    return path


@pytest.mark.parametrize("kind", ["bag1", "db3"])
def test_bag_odometry_is_interpolated_to_each_scan(tmp_path: Path, kind: str) -> None:
    ts = ros1_store() if kind == "bag1" else ros2_store()
    odom = [odom_msg(ts, 5.0 + 0.25 * i, 0.1 * i, 0.0, 0.05 * i) for i in range(12)]  # 5.0 .. 7.75 s
    scans = read_scans(write_drive_bag(tmp_path / ("run.bag" if kind == "bag1" else "run"), kind, odom=odom))
    assert not scans.warnings
    for scan, sec in zip(scans, (5.5, 6.5, 7.5), strict=True):
        i = (sec - 5.0) / 0.25
        assert scan.odom_pose == pytest.approx((0.1 * i, 0.0, 0.05 * i), abs=1e-6)
        assert scan.odom_source == "/odom (nav_msgs/Odometry)"


def test_bag_tf_odom_to_base_is_used_without_an_odometry_topic(tmp_path: Path) -> None:
    ts = ros2_store()
    tf = [tf_odom_msg(ts, 5.0 + 0.5 * i, 0.0, 0.2 * i, math.pi - 0.01 + 0.01 * i) for i in range(6)]  # across ±π
    scans = read_scans(write_drive_bag(tmp_path / "run", "db3", tf=tf))
    assert scans[0].odom_source == "/tf odom -> base_link"
    assert scans[0].odom_pose == pytest.approx((0.0, 0.2, math.pi - 0.01 + 0.01), abs=1e-6)
    assert abs(abs(scans[2].odom_pose[2]) - math.pi) < 0.05  # interpolated the short way round


def test_scans_outside_the_odometry_get_none_with_a_warning(tmp_path: Path) -> None:
    ts = ros2_store()
    odom = [odom_msg(ts, 5.0 + 0.1 * i, 0.0, 0.0, 0.0) for i in range(10)]  # 5.0 .. 5.9 s
    scans = read_scans(write_drive_bag(tmp_path / "run", "db3", odom=odom))
    assert scans[0].odom_pose is not None and scans[1].odom_pose is None and scans[2].odom_pose is None
    assert len(scans.warnings) == 1 and "2 of 3 scans fall outside /odom" in scans.warnings[0]


def test_a_gap_in_the_odometry_leaves_the_scan_without(tmp_path: Path) -> None:
    ts = ros2_store()
    odom = [odom_msg(ts, s, 0.0, 0.0, 0.0) for s in (5.0, 5.6, 6.4, 6.6, 7.0, 7.8)]
    scans = read_scans(write_drive_bag(tmp_path / "run", "db3", odom=odom))
    assert [s.odom_pose is not None for s in scans] == [False, True, False]


@pytest.mark.parametrize(("fields", "words"), [
    ({"x": math.nan}, "not finite"),
    ({"x": 1e300}, "odometry pose"),
    ({"quat": (0.0, 0.0, 0.0, 0.0)}, "quaternion is zero"),
    ({"quat": (math.nan, 0.0, 0.0, 1.0)}, "not finite"),
])
def test_bad_odometry_is_one_line(tmp_path: Path, fields: dict[str, object], words: str) -> None:
    ts = ros2_store()
    x = float(fields.get("x", 0.0))  # type: ignore[arg-type]
    odom = [odom_msg(ts, 5.0, 0.0, 0.0, 0.0), odom_msg(ts, 6.0, x, 0.0, 0.0, fields.get("quat"))]  # type: ignore[arg-type]
    with pytest.raises(ScanError) as info:
        read_scans(write_drive_bag(tmp_path / "run", "db3", odom=odom))
    text = format_error(info.value)
    assert "\n" not in text and words in text and "/odom message 2" in text


def test_odometry_track_sorts_and_keeps_the_last_of_equal_stamps() -> None:
    track = odometry_track([(1.4, (2.0, 0.0, 0.0)), (1.0, (1.0, 0.0, 0.0)), (1.4, (3.0, 0.0, 0.0))], "t")
    assert isinstance(track, OdometryTrack)
    assert track.at(1.2) == pytest.approx((2.0, 0.0, 0.0))
    assert track.at(0.5) is None and track.at(1.5) is None
    assert odometry_track([], "t") is None


def test_carmen_laser_lines_carry_their_odometry(tmp_path: Path) -> None:
    text = HEADER + flaser([1, 2, 3, 4, 5], (1.0, 2.0, 0.5)) + robotlaser1([1.0, 2.0], (0.2, 0.0, 0.0), (3.0, 4.0, 1.0))
    path = tmp_path / "odo.log"
    path.write_text(text)
    scans = read_scans(path)
    assert scans[0].odom_pose == (1.0, 2.0, 0.5) and scans[0].odom_source == "the FLASER lines' odometry fields"
    assert scans[1].odom_pose == (3.0, 4.0, 1.0) and scans[1].odom_source == "the ROBOTLASER1 lines' robot pose"


@pytest.mark.parametrize("bad", ["nan", "1e300", "inf"])
def test_carmen_bad_odometry_field_is_one_line(tmp_path: Path, bad: str) -> None:
    line = flaser([1, 2, 3, 4, 5], (1.0, 2.0, 0.5)).split()
    line[2 + 5 + 3] = bad  # odom_x
    path = tmp_path / "bad.log"
    path.write_text(HEADER + " ".join(line) + "\n")
    with pytest.raises(ScanError) as info:
        read_scans(path)
    text = format_error(info.value)
    assert "\n" not in text and "line" in text


def test_too_many_odometry_messages_are_refused_before_they_pile_up(tmp_path: Path) -> None:
    from localizer import limits

    ts = ros2_store()
    odom = [odom_msg(ts, 5.0 + 0.04 * i, 0.0, 0.0, 0.0) for i in range(25)]  # 5.0 .. 5.96 s
    path = write_drive_bag(tmp_path / "run", "db3", odom=odom, scan_secs=(5,))
    with limits.override(scans=1), pytest.raises(ScanError, match="more than 20 /odom messages"):
        read_scans(path)
    assert read_scans(path)[0].odom_pose is not None  # within the default limits
