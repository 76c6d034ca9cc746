"""Tests for `localizer.readers`: every input is built in ``tmp_path``."""

from __future__ import annotations

import gzip
import math
import shutil
import tempfile
from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from localizer import readers
from localizer.errors import ScanError
from localizer.geometry import compose, invert, yaw_to_quaternion
from localizer.readers import (
    list_scan_topics,
    list_scan_topics_bytes,
    read_bag,
    read_carmen,
    read_echo_yaml,
    read_scans,
    read_scans_bytes,
)

DATA = Path(__file__).parent.parent.parent / "shared" / "data"
DEG = math.pi / 180.0

# --------------------------------------------------------------------------------------
# YAML echo dumps


def echo_doc(
    ranges: list[str],
    *,
    ros1: bool = False,
    flow: bool = False,
    sec: int = 1700000000,
    nsec: int = 250000000,
    frame: str = "laser",
    angle_min: str = "-1.0",
    angle_max: str | None = "1.0",
    increment: str = "0.5",
    range_min: str = "0.1",
    range_max: str = "10.0",
    intensities: bool = True,
    end: str = "---\n",
) -> str:
    """One echo document as ``ros2 topic echo`` (or ``rostopic echo``) prints it."""
    if ros1:
        head = (
            f"header: \n  seq: 7\n  stamp: \n    secs: {sec}\n    nsecs: {nsec}\n"
            f'  frame_id: "{frame}"\n'
        )
    else:
        head = f"header:\n  stamp:\n    sec: {sec}\n    nanosec: {nsec}\n  frame_id: {frame}\n"
    body = f"angle_min: {angle_min}\n"
    if angle_max is not None:
        body += f"angle_max: {angle_max}\n"
    body += (
        f"angle_increment: {increment}\ntime_increment: 0.0\nscan_time: 0.1\n"
        f"range_min: {range_min}\nrange_max: {range_max}\n"
    )
    if flow or ros1:
        body += f"ranges: [{', '.join(ranges)}]\n"
    else:
        body += "ranges:\n" + "".join(f"- {r}\n" for r in ranges)
    if intensities:
        body += "intensities: []\n"
    return head + body + end


FIVE = ["1.0", ".inf", "2.5", ".nan", "-.inf"]


def write(tmp_path: Path, name: str, text: str | bytes) -> Path:
    path = tmp_path / name
    path.write_bytes(text.encode() if isinstance(text, str) else text)
    return path


def test_echo_ros2_block_lists_several_documents(tmp_path: Path) -> None:
    text = echo_doc(FIVE) + echo_doc(["0.05", "3.0", "12.0", "4.0", "5.0"], sec=1700000001, nsec=5)
    scans = read_echo_yaml(write(tmp_path, "scan.yaml", text))
    assert len(scans) == 2
    first, second = scans
    np.testing.assert_array_equal(first.ranges[[0, 2]], [1.0, 2.5])
    assert first.ranges[1] == math.inf and math.isnan(first.ranges[3])
    assert first.ranges[4] == -math.inf
    np.testing.assert_allclose(first.angles, [-1.0, -0.5, 0.0, 0.5, 1.0])
    assert (first.range_min, first.range_max) == (0.1, 10.0)
    assert first.stamp == pytest.approx(1700000000.25)
    assert first.frame_id == "laser"
    assert first.T_base_lidar is None and first.reference_pose is None
    np.testing.assert_array_equal(first.valid, [True, False, True, False, False])
    # 0.05 < range_min and 12.0 > range_max are filtered
    np.testing.assert_array_equal(second.valid, [False, True, False, True, True])
    assert second.stamp == pytest.approx(1700000001.0, abs=1e-6)


def test_echo_ros2_flow_list_once_and_no_intensities(tmp_path: Path) -> None:
    text = echo_doc(FIVE, flow=True, intensities=False)
    (scan,) = read_echo_yaml(write(tmp_path, "once.txt", text))
    assert scan.ranges[0] == 1.0 and scan.ranges[1] == math.inf


def test_echo_without_final_separator_is_one_document(tmp_path: Path) -> None:
    (scan,) = read_echo_yaml(write(tmp_path, "one.yaml", echo_doc(FIVE, end="")))
    assert len(scan.ranges) == 5


def test_echo_ros1_rostopic(tmp_path: Path) -> None:
    ranges = ["1.0", "inf", "2.5", "nan", "-inf"]
    text = echo_doc(ranges, ros1=True, sec=12, nsec=500000000, frame="/base_laser")
    text += echo_doc(ranges, ros1=True, sec=13, nsec=0)
    scans = read_echo_yaml(write(tmp_path, "ros1.yaml", text))
    assert [s.stamp for s in scans] == [12.5, 13.0]
    assert scans[0].frame_id == "/base_laser"
    assert scans[0].ranges[1] == math.inf and math.isnan(scans[0].ranges[3])
    assert scans[0].ranges[4] == -math.inf


def test_echo_skips_other_documents(tmp_path: Path) -> None:
    text = "data: hello\n---\n" + echo_doc(FIVE) + "pose:\n  x: 1.0\n---\n"
    scans = read_echo_yaml(write(tmp_path, "mixed.yaml", text))
    assert len(scans) == 1
    assert scans[0].source.endswith("#2")


def test_echo_no_laserscan_documents(tmp_path: Path) -> None:
    path = write(tmp_path, "odom.yaml", "pose:\n  x: 1.0\n---\npose:\n  x: 2.0\n---\n")
    with pytest.raises(ScanError, match="no sensor_msgs/LaserScan documents"):
        read_echo_yaml(path)


def test_echo_ros2_truncated_arrays(tmp_path: Path) -> None:
    path = write(tmp_path, "short.yaml", echo_doc(["1.0", "2.0", "'...'"]))
    with pytest.raises(ScanError, match="--full-length"):
        read_echo_yaml(path)


def test_echo_cut_mid_block_list(tmp_path: Path) -> None:
    text = echo_doc(FIVE) + echo_doc(FIVE)
    cut = text[: text.rindex("- 2.5")]
    with pytest.raises(ScanError, match=r"document 2 \(line 2\d\).*truncated"):
        read_echo_yaml(write(tmp_path, "cut.yaml", cut))


def test_echo_cut_mid_flow_list(tmp_path: Path) -> None:
    text = echo_doc(FIVE, flow=True)
    cut = text[: text.index("2.5")]
    with pytest.raises(ScanError, match=r"line 13: not valid YAML.*truncated"):
        read_echo_yaml(write(tmp_path, "cut.yaml", cut))


def test_echo_cut_before_ranges(tmp_path: Path) -> None:
    text = echo_doc(FIVE) + echo_doc(FIVE)
    cut = text[: text.rindex("range_min")]
    with pytest.raises(ScanError, match="stops before its ranges"):
        read_echo_yaml(write(tmp_path, "cut.yaml", cut))


def test_echo_length_mismatch_warns_and_trusts_ranges(tmp_path: Path) -> None:
    path = write(tmp_path, "odd.yaml", echo_doc(FIVE, angle_max="3.0"))
    with pytest.warns(UserWarning, match="using len\\(ranges\\)"):
        (scan,) = read_echo_yaml(path)
    assert len(scan.ranges) == 5


@pytest.mark.parametrize(
    ("fields", "message"),
    [
        ({"increment": "0.0"}, "angle_increment is 0.0"),
        ({"increment": ".nan"}, "angle_increment is nan"),
        ({"angle_min": ".inf"}, "angle_min is inf"),
        ({"angle_max": ".nan"}, "angle_max is nan"),
        ({"increment": "28.6"}, "more than a full turn"),
        ({"range_max": "0.01"}, "range_max 0.01 is below range_min 0.1"),
        ({"range_min": "abc"}, "range_min is not a number"),
    ],
)
def test_echo_bad_fields(tmp_path: Path, fields: dict[str, str], message: str) -> None:
    path = write(tmp_path, "bad.yaml", echo_doc(FIVE, **({"angle_max": None} | fields)))
    with pytest.raises(ScanError, match=message):
        read_echo_yaml(path)


def test_echo_bad_range_value(tmp_path: Path) -> None:
    path = write(tmp_path, "bad.yaml", echo_doc(["1.0", "oops", "2.0", "3.0", "4.0"]))
    with pytest.raises(ScanError, match=r"document 1 \(line 1\): ranges\[1\] is not a number"):
        read_echo_yaml(path)


def test_echo_missing_field(tmp_path: Path) -> None:
    path = write(tmp_path, "bad.yaml", "ranges: [1.0, 2.0]\nangle_min: 0.0\n---\n")
    with pytest.raises(ScanError, match="no angle_increment"):
        read_echo_yaml(path)


def test_echo_no_arr(tmp_path: Path) -> None:
    text = echo_doc(FIVE).replace("ranges:\n", "ranges: '<sequence type: float, length: 5>'\n")
    text = "\n".join(line for line in text.splitlines() if not line.startswith("- ")) + "\n"
    with pytest.raises(ScanError, match="--no-arr"):
        read_echo_yaml(write(tmp_path, "noarr.yaml", text))


def test_echo_gzip(tmp_path: Path) -> None:
    path = write(tmp_path, "scan.yaml.gz", gzip.compress(echo_doc(FIVE).encode()))
    assert len(read_scans(path)) == 1


# --------------------------------------------------------------------------------------
# CARMEN


def flaser(ranges: list[float], pose: tuple[float, float, float], ts: str = "12.5") -> str:
    r = " ".join(f"{v:.2f}" for v in ranges)
    p = " ".join(repr(float(v)) for v in pose)
    return f"FLASER {len(ranges)} {r} {p} {p} 1000.0 host {ts}\n"


def robotlaser1(
    ranges: list[float],
    laser: tuple[float, float, float],
    robot: tuple[float, float, float],
    remissions: tuple[float, ...] = (),
    maxrange: float = 80.0,
    res: float = 0.5,
) -> str:
    r = " ".join(f"{v:.2f}" for v in ranges)
    rem = " ".join(f"{v:g}" for v in remissions)
    lp = " ".join(repr(float(v)) for v in laser)
    rp = " ".join(repr(float(v)) for v in robot)
    return (
        f"ROBOTLASER1 0 -1.570796 3.150447 {res} {maxrange} 0.01 0 {len(ranges)} {r} "
        f"{len(remissions)} {rem} {lp} {rp} 0.1 0.0 0.5 0.3 0.0 1000.0 b21 42.5\n"
    ).replace("  ", " ")


HEADER = (
    "# CARMEN Logfile\n# message formats defined: PARAM SYNC ODOM FLASER\n"
    "PARAM robot_rearlaser_offset 0.0 nohost 0\n"
)


def test_flaser_odd_beams_angles_pose_stamp(tmp_path: Path) -> None:
    text = HEADER + "ODOM 0 0 0 0 0 0 0.1 pippo 0.1\n" + flaser([1, 2, 3, 4, 5], (1.0, 2.0, 0.5))
    text += "NEFF 90.1 0 pippo 0\n" + flaser([1, 2, 3, 4, 5], (1.5, 2.0, 7.0), ts="bad")
    scans = read_carmen(write(tmp_path, "odd.log", text))
    assert len(scans) == 2
    np.testing.assert_allclose(scans[0].angles, np.array([-90, -45, 0, 45, 90]) * DEG)
    np.testing.assert_array_equal(scans[0].ranges, [1, 2, 3, 4, 5])
    assert scans[0].reference_pose == (1.0, 2.0, 0.5)
    assert scans[1].reference_pose == pytest.approx((1.5, 2.0, 7.0 - 2 * math.pi))
    assert scans[0].stamp == 12.5
    assert scans[1].stamp == 1000.0  # logger_ts unparsable -> ipc_ts
    assert scans[0].T_base_lidar is None  # no robot_frontlaser_offset PARAM
    assert scans[0].source.endswith("odd.log:5")


def test_flaser_even_beams_carmen_style(tmp_path: Path) -> None:
    (scan,) = read_carmen(write(tmp_path, "even.log", flaser([1, 2, 3, 4], (0, 0, 0))))
    np.testing.assert_allclose(scan.angles, np.array([-90, -45, 0, 45]) * DEG)


def test_flaser_frontlaser_offset(tmp_path: Path) -> None:
    text = "PARAM robot_frontlaser_offset -0.04 1.0 merci 1.0\n" + flaser([1, 2, 3], (0, 0, 0))
    (scan,) = read_carmen(write(tmp_path, "off.log", text))
    assert scan.T_base_lidar == (-0.04, 0.0, 0.0)


def test_flaser_saturation_rule(tmp_path: Path) -> None:
    sat = 81.91
    lines = flaser([0.0, 1.0, sat, 80.0, 2.0], (0, 0, 0)) + flaser(
        [sat, 3.0, sat, 1.5, 2.0], (0, 0, 0)
    )
    scans = read_carmen(write(tmp_path, "sat.log", lines))
    assert scans[0].range_max == math.nextafter(sat, 0.0)
    assert 0.0 < scans[0].range_min < 1e-300
    # zero and 81.91 dropped, the real 80.0 reading kept
    np.testing.assert_array_equal(scans[0].valid, [False, True, False, True, True])
    np.testing.assert_array_equal(scans[1].valid, [False, True, False, True, True])


def test_flaser_no_saturation_keeps_everything(tmp_path: Path) -> None:
    # the maximum occurs twice, but fewer times than the readings just below it
    lines = flaser([9.5, 10.0, 9.8, 9.7, 10.0], (0, 0, 0)) + flaser(
        [9.1, 9.2, 2.0, 1.0, 3.0], (0, 0, 0)
    )
    scans = read_carmen(write(tmp_path, "nosat.log", lines))
    assert scans[0].range_max == 10.0
    assert scans[0].valid.all()


def test_robotlaser1(tmp_path: Path) -> None:
    robot = (2.0, 1.0, math.pi / 2)
    laser = (2.0, 1.25, math.pi / 2 + 0.1)
    text = robotlaser1([1.0, 81.91, 2.0, 81.91], laser, robot, remissions=(0.5, 0.6, 0.7, 0.8))
    text += robotlaser1([81.91, 81.91, 2.0, 3.0], laser, robot)
    scans = read_carmen(write(tmp_path, "rl.log", text))
    scan = scans[0]
    np.testing.assert_allclose(scan.angles, -1.570796 + 0.5 * np.arange(4))
    assert scan.reference_pose == pytest.approx(robot)
    assert scan.T_base_lidar == pytest.approx((0.25, 0.0, 0.1))
    assert scan.T_base_lidar == pytest.approx(compose(invert(robot), laser))
    assert scan.range_max == 80.0  # declared maxrange caps the 81.91 saturation
    np.testing.assert_array_equal(scan.valid, [True, False, True, False])
    assert scan.stamp == 42.5


def test_carmen_gzip_by_magic_not_name(tmp_path: Path) -> None:
    content = gzip.compress((HEADER + flaser([1, 2, 3], (0, 0, 0))).encode())
    assert len(read_carmen(write(tmp_path, "log.txt", content))) == 1
    assert len(read_scans(write(tmp_path, "plain.gz", HEADER + flaser([1, 2, 3], (0, 0, 0))))) == 1


@pytest.mark.parametrize(
    ("line", "message"),
    [
        ("FLASER 3 1.0 2.0 0 0 0 0 0 0 1.0 host 1.0\n", r"line 2: FLASER with 3 beams needs 14"),
        ("FLASER 3 1.0 x 3.0 0 0 0 0 0 0 1.0 h 1.0\n", r"line 2: FLASER field 4 is not a number"),
        ("FLASER three 1.0\n", r"line 2: FLASER field 2 is not a count"),
        ("FLASER 1 1.0 0 0 0 0 0 0 1.0 host 1.0\n", r"line 2: FLASER with 1 beams"),
        ("FLASER 3 1 2 3 0 nan 0 0 0 0 1.0 host 1.0\n", r"line 2: FLASER pose is not finite"),
        ("FLASER 3 1 2 3 0 0 0 0 0 0 a host b\n", r"line 2: FLASER has no numeric timestamp"),
        ("ROBOTLASER1 0 -1.5 3.1 0.5 80 0.01 0 2 1.0 2.0 0 0 0\n", r"line 2: ROBOTLASER1 .*26"),
        ("PARAM robot_frontlaser_offset abc nohost 0\n", r"line 2: PARAM field 3"),
    ],
)
def test_carmen_malformed_line(tmp_path: Path, line: str, message: str) -> None:
    path = write(tmp_path, "bad.log", flaser([1, 2, 3], (0, 0, 0)) + line)
    with pytest.raises(ScanError, match=message):
        read_carmen(path)


def test_robotlaser1_zero_increment(tmp_path: Path) -> None:
    path = write(tmp_path, "rl.log", robotlaser1([1.0, 2.0], (0, 0, 0), (0, 0, 0), res=0.0))
    with pytest.raises(ScanError, match=r"line 1: angle_increment is 0.0"):
        read_carmen(path)


def test_carmen_truncated_plain(tmp_path: Path) -> None:
    text = flaser([1, 2, 3], (0, 0, 0)) * 3
    with pytest.raises(ScanError, match=r"line 3: .*truncated"):
        read_carmen(write(tmp_path, "cut.log", text[:-12]))


def test_carmen_truncated_gzip(tmp_path: Path) -> None:
    content = gzip.compress((flaser([1, 2, 3], (0, 0, 0)) * 200).encode())
    path = write(tmp_path, "cut.log.gz", content[: len(content) // 2])
    with pytest.raises(ScanError, match="truncated or corrupt gzip"):
        read_carmen(path)
    with pytest.raises(ScanError, match="truncated or corrupt gzip"):
        read_scans(path)


def test_carmen_without_laser_lines(tmp_path: Path) -> None:
    path = write(tmp_path, "odom.log", HEADER + "ODOM 0 0 0 0 0 0 0.1 pippo 0.1\n")
    with pytest.raises(ScanError, match="no FLASER or ROBOTLASER1 lines"):
        read_scans(path)


# --------------------------------------------------------------------------------------
# Bags


@pytest.fixture(scope="module")
def ts2() -> Typestore:
    return get_typestore(Stores.ROS2_HUMBLE)


@pytest.fixture(scope="module")
def ts1() -> Typestore:
    store = get_typestore(Stores.ROS1_NOETIC)
    store.register(
        get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage")
    )
    return store


BAG_RANGES = [1.0, 2.0, math.inf, 4.0, 0.05]


def scan_msg(ts: Typestore, ranges: list[float], frame: str = "laser", sec: int = 5) -> object:
    header_cls = ts.types["std_msgs/msg/Header"]
    extra = {"seq": 0} if "seq" in header_cls.__dataclass_fields__ else {}
    header = header_cls(
        stamp=ts.types["builtin_interfaces/msg/Time"](sec=sec, nanosec=500000000),
        frame_id=frame,
        **extra,
    )
    return ts.types["sensor_msgs/msg/LaserScan"](
        header=header,
        angle_min=-1.0,
        angle_max=1.0,
        angle_increment=0.5,
        time_increment=0.0,
        scan_time=0.1,
        range_min=0.1,
        range_max=10.0,
        ranges=np.array(ranges, dtype=np.float32),
        intensities=np.array([], dtype=np.float32),
    )


def tf_msg(ts: Typestore, links: list[tuple[str, str, float, float, float]]) -> object:
    """A TFMessage with one (parent, child, x, y, yaw) transform per link."""
    types = ts.types
    header_cls = types["std_msgs/msg/Header"]
    extra = {"seq": 0} if "seq" in header_cls.__dataclass_fields__ else {}
    transforms = []
    for parent, child, x, y, yaw in links:
        qx, qy, qz, qw = yaw_to_quaternion(yaw)
        transforms.append(
            types["geometry_msgs/msg/TransformStamped"](
                header=header_cls(
                    stamp=types["builtin_interfaces/msg/Time"](sec=0, nanosec=0),
                    frame_id=parent,
                    **extra,
                ),
                child_frame_id=child,
                transform=types["geometry_msgs/msg/Transform"](
                    translation=types["geometry_msgs/msg/Vector3"](x=x, y=y, z=0.3),
                    rotation=types["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw),
                ),
            )
        )
    return types["tf2_msgs/msg/TFMessage"](transforms=transforms)


LINKS = [
    ("base_footprint", "base_link", 0.0, 0.0, 0.0),
    ("base_link", "laser_mount", 0.2, 0.05, math.pi / 2),
    ("laser_mount", "laser", 0.1, 0.0, 0.0),
]
T_BASE_LASER = compose((0.2, 0.05, math.pi / 2), (0.1, 0.0, 0.0))  # (0.2, 0.15, pi/2)


def write_bag(
    path: Path,
    kind: str,
    ts1: Typestore,
    ts2: Typestore,
    topics: tuple[str, ...] = ("/scan",),
    tf: list[tuple[str, str, float, float, float]] | None = None,
    count: int = 2,
    ranges: list[float] = BAG_RANGES,
) -> Path:
    """Write a bag of ``kind`` ("bag1", "db3" or "mcap"); return the path to read."""
    scan_type, tf_type = "sensor_msgs/msg/LaserScan", "tf2_msgs/msg/TFMessage"
    if kind == "bag1":
        ts, writer = ts1, Writer1(path)
        serialize = ts1.serialize_ros1
    else:
        plugin = StoragePlugin.MCAP if kind == "mcap" else StoragePlugin.SQLITE3
        ts, writer = ts2, Writer2(path, version=9, storage_plugin=plugin)
        serialize = ts2.serialize_cdr
    with writer:
        if tf is not None:
            conn = writer.add_connection("/tf_static", tf_type, typestore=ts)
            writer.write(conn, 1, serialize(tf_msg(ts, tf), tf_type))
        odom = writer.add_connection("/odom", "std_msgs/msg/String", typestore=ts)
        writer.write(
            odom, 2, serialize(ts.types["std_msgs/msg/String"](data="x"), "std_msgs/msg/String")
        )
        for topic in topics:
            conn = writer.add_connection(topic, scan_type, typestore=ts)
            for i in range(count):
                msg = scan_msg(ts, ranges, sec=5 + i)
                writer.write(conn, 10 + i, serialize(msg, scan_type))
    return path


BAG_NAMES = {"bag1": "run.bag", "db3": "run_db3", "mcap": "run_mcap"}


@pytest.mark.parametrize("kind", ["bag1", "db3", "mcap"])
def test_bag_scans_and_tf_static(tmp_path: Path, kind: str, ts1: Typestore, ts2: Typestore) -> None:
    path = write_bag(tmp_path / BAG_NAMES[kind], kind, ts1, ts2, tf=LINKS)
    scans = read_bag(path)
    assert len(scans) == 2
    scan = scans[0]
    np.testing.assert_array_equal(scan.ranges, np.array(BAG_RANGES, dtype=np.float32))
    np.testing.assert_allclose(scan.angles, [-1.0, -0.5, 0.0, 0.5, 1.0])
    np.testing.assert_array_equal(scan.valid, [True, True, False, True, False])
    assert scan.range_min == pytest.approx(0.1) and scan.range_max == 10.0
    assert [s.stamp for s in scans] == [5.5, 6.5]
    assert scan.frame_id == "laser"
    assert scan.T_base_lidar == pytest.approx(T_BASE_LASER)
    assert scan.T_base_lidar == pytest.approx((0.2, 0.15, math.pi / 2))
    assert scan.reference_pose is None
    assert read_scans(path)[1].T_base_lidar == pytest.approx(T_BASE_LASER)


@pytest.mark.parametrize("kind", ["db3", "mcap"])
def test_ros2_bag_entry_points(tmp_path: Path, kind: str, ts1: Typestore, ts2: Typestore) -> None:
    folder = write_bag(tmp_path / "bag", kind, ts1, ts2)
    (storage,) = [f for f in folder.iterdir() if f.suffix == f".{kind}"]
    lone = tmp_path / f"lone.{kind}"
    shutil.copy(storage, lone)
    for path in (folder, storage, folder / "metadata.yaml", lone):
        scans = read_scans(path)
        assert len(scans) == 2 and scans[0].T_base_lidar is None
    assert list_scan_topics(lone) == ["/scan"]


def test_tf_without_base_link_uses_root(tmp_path: Path, ts1: Typestore, ts2: Typestore) -> None:
    links = [("chassis", "laser", 0.3, 0.0, math.pi)]
    (scan, _) = read_bag(write_bag(tmp_path / "b", "mcap", ts1, ts2, tf=links))
    assert scan.T_base_lidar == pytest.approx((0.3, 0.0, math.pi))


def test_tf_not_connected_warns(tmp_path: Path, ts1: Typestore, ts2: Typestore) -> None:
    links = [("base_link", "camera", 0.3, 0.0, 0.0)]
    path = write_bag(tmp_path / "b", "mcap", ts1, ts2, tf=links)
    with pytest.warns(UserWarning, match="no path from a base frame to 'laser'"):
        scans = read_bag(path)
    assert scans[0].T_base_lidar is None


def test_several_scan_topics(tmp_path: Path, ts1: Typestore, ts2: Typestore) -> None:
    path = write_bag(tmp_path / "two.bag", "bag1", ts1, ts2, topics=("/scan_front", "/scan_rear"))
    assert list_scan_topics(path) == ["/scan_front", "/scan_rear"]
    with pytest.raises(ScanError, match=r"2 LaserScan topics \(/scan_front, /scan_rear\)"):
        read_scans(path)
    assert len(read_scans(path, topic="/scan_rear")) == 2
    assert read_scans(path, topic="scan_rear")[0].source.endswith(":/scan_rear#1")


def test_missing_topic(tmp_path: Path, ts1: Typestore, ts2: Typestore) -> None:
    path = write_bag(tmp_path / "one.bag", "bag1", ts1, ts2)
    with pytest.raises(ScanError, match=r"no topic /front in the bag \(LaserScan topics: /scan\)"):
        read_bag(path, topic="/front")


def test_topic_of_wrong_type(tmp_path: Path, ts1: Typestore, ts2: Typestore) -> None:
    path = write_bag(tmp_path / "one.bag", "bag1", ts1, ts2)
    with pytest.raises(ScanError, match="topic /odom is std_msgs/msg/String"):
        read_bag(path, topic="/odom")


def test_bag_without_scans(tmp_path: Path, ts1: Typestore, ts2: Typestore) -> None:
    path = write_bag(tmp_path / "none", "db3", ts1, ts2, topics=())
    with pytest.raises(ScanError, match=r"no sensor_msgs/msg/LaserScan topic \(topics: /odom"):
        read_scans(path)


@pytest.mark.parametrize("kind", ["bag1", "db3", "mcap"])
def test_truncated_bag(tmp_path: Path, kind: str, ts1: Typestore, ts2: Typestore) -> None:
    path = write_bag(tmp_path / BAG_NAMES[kind], kind, ts1, ts2, count=20)
    if kind != "bag1":
        (path,) = [f for f in path.iterdir() if f.suffix == f".{kind}"]
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(ScanError, match="cannot read bag"):
        read_scans(path)


def test_bag_length_mismatch_warns(tmp_path: Path, ts1: Typestore, ts2: Typestore) -> None:
    path = write_bag(tmp_path / "long.bag", "bag1", ts1, ts2, ranges=[1.0] * 9)
    with pytest.warns(UserWarning, match="2 /scan messages have a ranges length"):
        scans = read_bag(path)
    assert len(scans[0].ranges) == 9


def test_read_bag_on_text(tmp_path: Path) -> None:
    path = write(tmp_path, "a.log", flaser([1, 2, 3], (0, 0, 0)))
    with pytest.raises(ScanError, match=r"not a ROS bag .*CARMEN log"):
        read_bag(path)


def test_garbage_named_bag(tmp_path: Path) -> None:
    path = write(tmp_path, "x.bag", b"\x00\x01garbage" * 50)
    with pytest.raises(ScanError, match="cannot read bag: File magic is invalid"):
        read_scans(path)


def test_bag_with_wrong_suffix(tmp_path: Path, ts1: Typestore, ts2: Typestore) -> None:
    path = write_bag(tmp_path / "run.bag", "bag1", ts1, ts2)
    renamed = path.rename(tmp_path / "run.data")
    with pytest.raises(ScanError, match=r"rename it to end in \.bag"):
        read_scans(renamed)


def test_folder_that_is_no_bag(tmp_path: Path) -> None:
    (tmp_path / "d").mkdir()
    with pytest.raises(ScanError, match="not a ROS 2 bag"):
        read_scans(tmp_path / "d")


def test_tilted_lidar_warns(tmp_path: Path, ts1: Typestore, ts2: Typestore) -> None:
    ts = ts2
    msg = tf_msg(ts, [("base_link", "laser", 0.1, 0.0, 0.0)])
    tf = msg.transforms[0]  # type: ignore[attr-defined]
    tf.transform.rotation = ts.types["geometry_msgs/msg/Quaternion"](x=1.0, y=0.0, z=0.0, w=0.0)
    path = tmp_path / "flip"
    with Writer2(path, version=9) as writer:
        conn = writer.add_connection("/tf_static", "tf2_msgs/msg/TFMessage", typestore=ts)
        writer.write(conn, 1, ts.serialize_cdr(msg, "tf2_msgs/msg/TFMessage"))
        conn = writer.add_connection("/scan", "sensor_msgs/msg/LaserScan", typestore=ts)
        writer.write(
            conn, 2, ts.serialize_cdr(scan_msg(ts, BAG_RANGES), "sensor_msgs/msg/LaserScan")
        )
    with pytest.warns(UserWarning, match="upside down"):
        read_bag(path)


@pytest.mark.parametrize("kind", ["bag1", "db3", "mcap"])
def test_bag_upload(
    tmp_path: Path, kind: str, ts1: Typestore, ts2: Typestore, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = write_bag(tmp_path / BAG_NAMES[kind], kind, ts1, ts2, tf=LINKS)
    if kind != "bag1":
        (path,) = [f for f in path.iterdir() if f.suffix == f".{kind}"]
    temp = tmp_path / "temp"
    temp.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(temp))
    scans = read_scans_bytes(path.name, path.read_bytes())
    assert len(scans) == 2 and scans[0].T_base_lidar == pytest.approx(T_BASE_LASER)
    assert scans[0].source.startswith(path.name)
    assert list_scan_topics_bytes(path.name, path.read_bytes()) == ["/scan"]
    assert list(temp.iterdir()) == []  # temporary copies removed
    data = path.read_bytes()
    with pytest.raises(ScanError, match=rf"^{path.name}: cannot read bag"):
        read_scans_bytes(path.name, data[: len(data) // 2])
    assert list(temp.iterdir()) == []


# --------------------------------------------------------------------------------------
# Dispatcher, uploads and limits


def test_dispatch_text_formats(tmp_path: Path) -> None:
    assert read_scans(write(tmp_path, "a.log", flaser([1, 2, 3], (0, 0, 0))))[0].reference_pose
    assert read_scans(write(tmp_path, "noext", echo_doc(FIVE)))[0].stamp > 0
    assert list_scan_topics(tmp_path / "a.log") == []


def test_upload_text_formats() -> None:
    carmen = gzip.compress((HEADER + flaser([1, 2, 3], (0, 0, 0))).encode())
    (scan,) = read_scans_bytes("intel.log.gz", carmen)
    assert scan.source == "intel.log.gz:4"
    (scan,) = read_scans_bytes("scan.yaml", echo_doc(FIVE).encode())
    assert scan.source == "scan.yaml#1"
    assert list_scan_topics_bytes("scan.yaml", echo_doc(FIVE).encode()) == []


def test_empty_file(tmp_path: Path) -> None:
    for name in ("empty.log", "empty.yaml", "empty.bag", "empty"):
        with pytest.raises(ScanError, match="empty file"):
            read_scans(write(tmp_path, name, b""))
    with pytest.raises(ScanError, match="empty file"):
        read_scans_bytes("x.log", b"")


def test_garbage(tmp_path: Path) -> None:
    rng = np.random.default_rng(7)
    garbage = rng.integers(0, 256, 4096, dtype=np.uint8).tobytes()
    with pytest.raises(ScanError, match="unknown scan format"):
        read_scans(write(tmp_path, "garbage.bin", garbage))
    with pytest.raises(ScanError, match="unknown scan format"):
        read_scans_bytes("garbage.bin", garbage)
    with pytest.raises(ScanError, match="no FLASER or ROBOTLASER1 lines"):
        read_carmen(write(tmp_path, "garbage.log", garbage))
    with pytest.raises(ScanError, match="binary data"):
        read_echo_yaml(write(tmp_path, "garbage.yaml", garbage))
    with pytest.raises(ScanError, match="unknown scan format"):
        read_scans(write(tmp_path, "notes.txt", "hello\nworld\n"))


def test_missing_path(tmp_path: Path) -> None:
    with pytest.raises(ScanError, match="no such file"):
        read_scans(tmp_path / "nope.bag")


def test_huge_file_refused(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = write(tmp_path, "big.log", flaser([1, 2, 3], (0, 0, 0)) * 10)
    monkeypatch.setattr(readers, "MAX_FILE_BYTES", 100)
    with pytest.raises(ScanError, match="over the limit of 100 bytes"):
        read_scans(path)
    gz = write(tmp_path, "big.gz", gzip.compress(path.read_bytes()))
    assert gz.stat().st_size < 100
    with pytest.raises(ScanError, match=r"decompressed data has .* over the limit"):
        read_scans(gz)


def test_huge_scan_refused(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(readers, "MAX_BEAMS", 4)
    with pytest.raises(ScanError, match="5 beams in one scan, over the limit of 4"):
        read_scans(write(tmp_path, "wide.log", flaser([1, 2, 3, 4, 5], (0, 0, 0))))
    with pytest.raises(ScanError, match="5 beams in one scan"):
        read_scans(write(tmp_path, "wide.yaml", echo_doc(FIVE)))


def test_nan_filled(tmp_path: Path) -> None:
    path = write(tmp_path, "nan.yaml", echo_doc([".nan"] * 5) * 2)
    assert len(read_echo_yaml(path)) == 2  # a reader returns them ...
    with pytest.raises(ScanError, match="no valid ranges in any of the 2 scans"):
        read_scans(path)  # ... the dispatcher refuses them


def test_nan_filled_bag(tmp_path: Path, ts1: Typestore, ts2: Typestore) -> None:
    path = write_bag(tmp_path / "nan.bag", "bag1", ts1, ts2, ranges=[math.nan] * 5)
    with pytest.raises(ScanError, match="no valid ranges"):
        read_scans(path)


def test_some_scans_without_valid_ranges_warn(tmp_path: Path) -> None:
    path = write(tmp_path, "part.yaml", echo_doc(FIVE) + echo_doc([".nan"] * 5))
    with pytest.warns(UserWarning, match="1 of 2 scans have no valid ranges"):
        assert len(read_scans(path)) == 2


# --------------------------------------------------------------------------------------
# Real data (../shared/data)

REAL = [
    ("logs/radish_gmapping_corrected/intel-corrected.log.gz", 910, 180, 81.83, 0.0),
    ("logs/radish_gmapping_corrected/aces-corrected.log.gz", 440, 180, 50.0, 0.0),
    ("logs/radish_gmapping_corrected/csail-corrected.log.gz", 406, 361, 81.91, 0.0),
    ("logs/radish_gmapping_corrected/freiburg-079-corrected.log.gz", 4791, 360, 81.91, -0.04),
    ("logs/csail_robotlaser1_robotmapping_course/csail.log", 686, 361, 80.0, 0.0),
]


@pytest.mark.realdata
@pytest.mark.parametrize(("name", "count", "beams", "saturation", "offset"), REAL)
def test_real_logs(name: str, count: int, beams: int, saturation: float, offset: float) -> None:
    if not DATA.is_dir():
        pytest.skip(f"{DATA} not present")
    scans = read_scans(DATA / name)
    assert len(scans) == count
    assert {len(s.ranges) for s in scans} == {beams}
    assert all(s.reference_pose is not None for s in scans)
    assert scans[0].T_base_lidar == (offset, 0.0, 0.0)
    valid = np.concatenate([s.valid for s in scans])
    kept = np.concatenate([s.ranges[s.valid] for s in scans])
    assert kept.max() < saturation
    assert 0.95 < valid.mean() < 0.995  # only the no-return readings are dropped
    assert scans[0].angle_min == pytest.approx(-math.pi / 2, abs=1e-6)
    span = scans[0].angles[-1] - scans[0].angles[0]
    assert span == pytest.approx(math.pi if beams % 2 else math.pi - math.pi / beams, abs=1e-3)
