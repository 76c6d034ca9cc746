"""Tests for `localizer.scans.bag` and `localizer.scans.tf`: ROS 1 and ROS 2 bags.

Every bag is written in ``tmp_path`` by `write_bag` (shared with the other test modules).
"""

from __future__ import annotations

import functools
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

from localizer import limits
from localizer.errors import ScanError, format_error
from localizer.geometry import compose, yaw_to_quaternion
from localizer.scans import Format, Upload, list_scan_topics, read_bag, read_scans
from tests.test_scans_carmen import flaser
from tests.test_scans_echo import FIVE, echo_doc, has_warning, no_python_warnings, write


@functools.cache
def ros2_store() -> Typestore:
    return get_typestore(Stores.ROS2_HUMBLE)


@functools.cache
def ros1_store() -> Typestore:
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
    with no_python_warnings():
        scans = read_bag(path)
    assert has_warning(scans, "no path from a base frame to 'laser'")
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
    with no_python_warnings():
        scans = read_bag(path)
    assert has_warning(scans, "2 /scan messages have a ranges length")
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
    with no_python_warnings():
        result = read_bag(path)
    assert has_warning(result, "upside down")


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
    scans = read_scans(Upload(path.name, path.read_bytes()))
    assert len(scans) == 2 and scans[0].T_base_lidar == pytest.approx(T_BASE_LASER)
    assert scans[0].source.startswith(path.name)
    assert list_scan_topics(Upload(path.name, path.read_bytes())) == ["/scan"]
    assert list(temp.iterdir()) == []  # temporary copies removed
    data = path.read_bytes()
    with pytest.raises(ScanError, match=rf"^{path.name}: cannot read bag"):
        read_scans(Upload(path.name, data[: len(data) // 2]))
    assert list(temp.iterdir()) == []


def test_nan_filled_bag(tmp_path: Path, ts1: Typestore, ts2: Typestore) -> None:
    path = write_bag(tmp_path / "nan.bag", "bag1", ts1, ts2, ranges=[math.nan] * 5)
    with pytest.raises(ScanError, match="no valid ranges"):
        read_scans(path)



@pytest.mark.parametrize("kind", ["bag1", "db3", "mcap"])
def test_bag_result_format_and_no_warnings(
    tmp_path: Path, kind: str, ts1: Typestore, ts2: Typestore
) -> None:
    path = write_bag(tmp_path / BAG_NAMES[kind], kind, ts1, ts2, tf=LINKS)
    with no_python_warnings():
        result = read_bag(path)
    assert result.warnings == () and result.source == str(path)
    assert result.format is (Format.BAG1 if kind == "bag1" else Format.BAG_DIR)
    if kind != "bag1":
        (storage,) = [f for f in path.iterdir() if f.suffix == f".{kind}"]
        lone = shutil.copy(storage, tmp_path / f"lone.{kind}")
        assert read_bag(lone).format is Format(kind)
        assert read_bag(path / "metadata.yaml").format is Format.BAG_DIR


def test_tf_warnings_name_each_frame_once(tmp_path: Path, ts2: Typestore) -> None:
    path = tmp_path / "frames"
    links = [("base_link", "laser", 0.1, 0.0, 0.0)]
    with Writer2(path, version=9) as writer:
        conn = writer.add_connection("/tf_static", "tf2_msgs/msg/TFMessage", typestore=ts2)
        writer.write(conn, 1, ts2.serialize_cdr(tf_msg(ts2, links), "tf2_msgs/msg/TFMessage"))
        conn = writer.add_connection("/scan", "sensor_msgs/msg/LaserScan", typestore=ts2)
        for i, frame in enumerate(["laser", "camera", "laser", "camera", "sonar"]):
            msg = scan_msg(ts2, BAG_RANGES, frame=frame)
            writer.write(conn, 2 + i, ts2.serialize_cdr(msg, "sensor_msgs/msg/LaserScan"))
    with no_python_warnings():
        result = read_bag(path)
    assert [s.T_base_lidar is None for s in result] == [False, True, False, True, True]
    assert result.warnings == (
        f"{path}: /tf_static has no path from a base frame to 'camera'; T_base_lidar unknown",
        f"{path}: /tf_static has no path from a base frame to 'sonar'; T_base_lidar unknown",
    )


def test_uploaded_metadata_yaml(tmp_path: Path, ts1: Typestore, ts2: Typestore) -> None:
    folder = write_bag(tmp_path / "bag", "mcap", ts1, ts2)
    upload = Upload("metadata.yaml", (folder / "metadata.yaml").read_bytes())
    with pytest.raises(ScanError, match=r"^metadata.yaml: a metadata.yaml alone is not a bag"):
        read_scans(upload)
    assert list_scan_topics(upload) == []
    assert list_scan_topics(folder / "metadata.yaml") == ["/scan"]


def test_read_bag_on_uploaded_text() -> None:
    with pytest.raises(ScanError, match=r"^scan.yaml: not a ROS bag .*YAML echo dump"):
        read_bag(Upload("scan.yaml", echo_doc(FIVE).encode()))
    with pytest.raises(ScanError, match=r"^a.log: not a ROS bag .*CARMEN log"):
        read_bag(Upload("a.log", flaser([1, 2, 3], (0, 0, 0)).encode()))


# --- hostile input: limits first, one line ----------------------------------------------


@pytest.mark.parametrize("kind", ["bag1", "db3", "mcap"])
def test_bag_limits(tmp_path: Path, kind: str, ts1: Typestore, ts2: Typestore) -> None:
    path = write_bag(tmp_path / BAG_NAMES[kind], kind, ts1, ts2, count=5)
    with limits.override(beams=4), pytest.raises(ScanError, match=r"/scan message 1: 5 beams in one scan, over"):
        read_scans(path)
    with limits.override(scans=3), pytest.raises(ScanError, match=r"more than 3 scans in one file.*--max-scans"):
        read_scans(path)
    with limits.override(total_beams=12), pytest.raises(ScanError, match=r"--max-total-beams"):
        read_scans(path)


@pytest.mark.parametrize(
    ("links", "match"),
    [
        ([("base_link", "laser", 1e300, 0.0, 0.0)], r"transform 'base_link' -> 'laser' x and y must lie in"),
        ([("base_link", "laser", 500.0, 0.0, 0.0)], r"T_base_lidar of 'laser' from /tf_static x and y must lie in "
                                                    r"\[-100, 100\] m"),
    ],
)
def test_absurd_tf(tmp_path: Path, ts1: Typestore, ts2: Typestore, links: list[tuple[str, str, float, float, float]],
                   match: str) -> None:
    path = write_bag(tmp_path / "b", "mcap", ts1, ts2, tf=links)
    with pytest.raises(ScanError, match=match):
        read_scans(path)


def test_huge_ranges_are_not_valid_beams(tmp_path: Path, ts1: Typestore, ts2: Typestore) -> None:
    path = write_bag(tmp_path / "b", "db3", ts1, ts2, ranges=[1e30, 1e30, 2.0])
    (scan, _) = read_scans(path)
    np.testing.assert_array_equal(scan.valid, [False, False, True])


def test_metadata_alias_bomb_is_refused_before_rosbags(tmp_path: Path, ts1: Typestore, ts2: Typestore) -> None:
    from tests.test_hostile_files import alias_bomb

    folder = write_bag(tmp_path / "b", "mcap", ts1, ts2)
    meta = folder / "metadata.yaml"
    meta.write_text(meta.read_text() + alias_bomb(10).replace("image:", "x_image:"))
    with pytest.raises(ScanError, match=r"metadata.yaml is not a plain bag description \(line \d+: YAML aliases"):
        read_scans(folder)


def test_bitflipped_mcap_is_one_short_line(tmp_path: Path) -> None:
    from tests.test_hostile_files import flipped_mcap

    with pytest.raises(ScanError, match="cannot read bag: Could not parse") as info:
        read_scans(flipped_mcap(tmp_path))
    line = format_error(info.value)
    assert "\n" not in str(info.value) and "\\x12" in line and len(str(info.value)) < 300


@pytest.mark.parametrize("kind", ["bag1", "mcap"])
def test_a_chunk_that_claims_too_much_is_refused(tmp_path: Path, kind: str, ts1: Typestore, ts2: Typestore) -> None:
    path = write_bag(tmp_path / BAG_NAMES[kind], kind, ts1, ts2, count=3)
    assert len(read_scans(path)) == 3
    with limits.override(chunk_bytes=64), pytest.raises(ScanError, match=r"the chunk at byte \d+ inflates to \d+ "
                                                        r"bytes, over the limit of 64 bytes \(--max-chunk-bytes\)"):
        read_scans(path)
    with limits.override(chunk_bytes=64), pytest.raises(ScanError, match="--max-chunk-bytes"):
        list_scan_topics(path)


def test_a_record_length_past_any_file_is_a_scan_error(tmp_path: Path, ts1: Typestore, ts2: Typestore) -> None:
    folder = write_bag(tmp_path / "b", "mcap", ts1, ts2)
    (src,) = [f for f in folder.iterdir() if f.suffix == ".mcap"]
    data = bytearray(src.read_bytes())
    data[9:17] = (2**62).to_bytes(8, "little")  # the first record's length
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    with pytest.raises(ScanError, match="cannot read bag"):
        read_scans(bad)
