"""3-D lidars (`localizer.scans.pointcloud`, `localizer.scans.cloudbag`): PCD files and PointCloud2 bags.

The clouds are ray cast in a shared map (the nav2 depot) by a 16-beam lidar with a
floor and a ceiling (`tests.ros_fixtures.lidar_16`): the height band must drop both and
the planar scan must localize to the pose it was cast from.
"""

from __future__ import annotations

import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys.store import Typestore

from localizer import Settings, limits, load_map, localize, prepare
from localizer.errors import ConfigError, ScanError, format_error
from localizer.geometry import wrap_angle, yaw_to_quaternion
from localizer.scans import Format, Upload, list_scan_topics, read_scans
from localizer.scans.pointcloud import CloudConfig, cloud_to_scan, pointcloud2_xyz, read_pcd
from localizer.simulate import random_free_poses
from tests.ros_fixtures import DEPOT, lidar_16, pcd_bytes, pointcloud2_fields

HEIGHT, CEILING = 0.6, 2.5
MOUNT = (0.1, 0.0, 0.0)


@pytest.fixture(scope="module")
def depot():
    if not DEPOT.is_file():
        pytest.skip("shared data (../shared/data) is absent")
    grid = load_map(DEPOT)
    pose = random_free_poses(grid, 1, seed=4, clearance=0.6)[0]
    return grid, prepare(grid), pose


def _close(hyps, pose) -> None:
    x, y, yaw = hyps.best.pose
    assert math.hypot(x - pose[0], y - pose[1]) < 0.1, (hyps.best.pose, pose)
    assert abs(wrap_angle(yaw - pose[2])) < math.radians(2.0)


def test_band_keeps_walls_and_drops_floor_and_ceiling() -> None:
    pts = np.array([[3.0, 0.0, -HEIGHT], [2.0, 0.0, 0.4], [0.0, 1.5, CEILING - HEIGHT], [0.0, 2.5, 0.0],
                    [np.nan, 1.0, 0.0], [1e300, 0.0, 0.0], [0.0, -4.0, 1e300]])
    scan = cloud_to_scan(pts, CloudConfig(z_min=0.2, z_max=2.0, beams=4), "t", lidar_z=HEIGHT)
    # bins of 90° from -180°: [-180, -90), [-90, 0), [0, 90), [90, 180)
    assert scan.ranges.tolist() == [math.inf, math.inf, 2.0, 2.5]
    lidar_z_wins = cloud_to_scan(pts, CloudConfig(z_min=-0.1, z_max=0.1, lidar_z=0.0, beams=4), "t", lidar_z=5.0)
    assert lidar_z_wins.ranges.tolist() == [math.inf, math.inf, math.inf, 2.5]


@pytest.mark.parametrize("bad", [{"z_min": 2.0, "z_max": 1.0}, {"z_min": math.nan}, {"beams": 3},
                                 {"lidar_z": 1e300}, {"range_max": 1e300}])
def test_cloud_config_refuses(bad) -> None:
    with pytest.raises(ConfigError):
        CloudConfig(**bad)


@pytest.mark.realdata
@pytest.mark.parametrize("data", ["binary", "ascii"])
def test_pcd_file_localizes(tmp_path: Path, depot, data: str) -> None:
    grid, prepared, pose = depot
    xyz = lidar_16(grid, pose, HEIGHT, CEILING, T_base_lidar=MOUNT)
    assert (xyz[:, 2] < -HEIGHT + 1e-9).any() and (xyz[:, 2] > CEILING - HEIGHT - 1e-9).any()  # floor, ceiling
    path = tmp_path / f"cloud_{data}.pcd"
    path.write_bytes(pcd_bytes(xyz, data))
    read = read_scans(path, cloud=CloudConfig(z_min=0.2, z_max=2.0, lidar_z=HEIGHT))
    assert read.format is Format.PCD and len(read) == 1 and not read.warnings
    assert read[0].valid.sum() > 600
    _close(localize(prepared, read, Settings(), T_base_lidar=MOUNT), pose)
    upload = read_pcd(Upload("c.pcd", path.read_bytes()), CloudConfig(z_min=0.2, z_max=2.0, lidar_z=HEIGHT))
    np.testing.assert_array_equal(upload[0].ranges, read[0].ranges)


def _tf_static(ts: Typestore, parent: str, child: str, xyz: tuple[float, float, float], yaw: float):
    t = ts.types
    qx, qy, qz, qw = yaw_to_quaternion(yaw)
    header = t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=0, nanosec=0), frame_id=parent)
    tf = t["geometry_msgs/msg/TransformStamped"](
        header=header, child_frame_id=child,
        transform=t["geometry_msgs/msg/Transform"](translation=t["geometry_msgs/msg/Vector3"](x=xyz[0], y=xyz[1],
                                                                                            z=xyz[2]),
                                                   rotation=t["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw)))
    return t["tf2_msgs/msg/TFMessage"](transforms=[tf])


def cloud_msg(ts: Typestore, xyz: np.ndarray, sec: int = 3):
    t = ts.types
    f = pointcloud2_fields(xyz)
    header = t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=sec, nanosec=0), frame_id="velodyne")
    fields = [t["sensor_msgs/msg/PointField"](name=n, offset=o, datatype=d, count=c) for n, o, d, c in f["fields"]]
    return t["sensor_msgs/msg/PointCloud2"](header=header, height=f["height"], width=f["width"], fields=fields,
                                            is_bigendian=False, point_step=f["point_step"], row_step=f["row_step"],
                                            data=f["data"], is_dense=True)


def write_cloud_bag(path: Path, ts: Typestore, xyz: np.ndarray, count: int = 2, tf: bool = True) -> Path:
    cloud_type, tf_type = "sensor_msgs/msg/PointCloud2", "tf2_msgs/msg/TFMessage"
    with Writer2(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        if tf:
            conn = writer.add_connection("/tf_static", tf_type, typestore=ts)
            writer.write(conn, 1, ts.serialize_cdr(_tf_static(ts, "base_link", "velodyne", (*MOUNT[:2], HEIGHT),
                                                              MOUNT[2]), tf_type))
        conn = writer.add_connection("/points", cloud_type, typestore=ts)
        for i in range(count):
            writer.write(conn, 10 + i, ts.serialize_cdr(cloud_msg(ts, xyz, 3 + i), cloud_type))
    return path


@pytest.mark.realdata
def test_pointcloud2_bag_localizes_with_mount_and_height_from_tf_static(tmp_path: Path, depot, ts2) -> None:
    grid, prepared, pose = depot
    xyz = lidar_16(grid, pose, HEIGHT, CEILING, T_base_lidar=MOUNT)
    bag = write_cloud_bag(tmp_path / "clouds", ts2, xyz)
    assert list_scan_topics(bag) == ["/points"]
    read = read_scans(bag, cloud=CloudConfig(z_min=0.2, z_max=2.0))  # lidar height from /tf_static
    assert len(read) == 2 and read.format is Format.BAG_DIR
    assert read[0].T_base_lidar == pytest.approx(MOUNT) and read[0].frame_id == "velodyne"
    assert [s.stamp for s in read] == [3.0, 4.0]
    _close(localize(prepared, read, Settings()), pose)
    # without /tf_static the cloud's z is the height over the base: the band then cuts the walls lower
    plain = read_scans(write_cloud_bag(tmp_path / "plain", ts2, xyz, tf=False), topic="/points")
    assert any("no /tf_static" in w for w in plain.warnings)


def _pc2(**changes):
    f = pointcloud2_fields(np.array([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]))
    f["fields"] = [SimpleNamespace(name=n, offset=o, datatype=d, count=c) for n, o, d, c in f["fields"]]
    f.update(changes)
    return SimpleNamespace(**f)


def test_pointcloud2_decodes_by_field_and_refuses_bad_messages() -> None:
    np.testing.assert_array_equal(pointcloud2_xyz(_pc2(), "m"), [[1, 2, 3], [4, 5, 6]])
    pad = np.zeros(4, np.uint8)
    padded = _pc2(height=2, width=1, row_step=20,
                  data=np.concatenate([_pc2().data[:16], pad, _pc2().data[16:], pad]))
    np.testing.assert_array_equal(pointcloud2_xyz(padded, "m"), [[1, 2, 3], [4, 5, 6]])
    big = np.arange(6, dtype=">f8").tobytes()
    fields = [SimpleNamespace(name=n, offset=8 * k, datatype=8, count=1) for k, n in enumerate("xyz")]
    msg = SimpleNamespace(height=1, width=2, fields=fields, is_bigendian=True, point_step=24, row_step=48, data=big)
    np.testing.assert_array_equal(pointcloud2_xyz(msg, "m"), [[0, 1, 2], [3, 4, 5]])
    cases = [
        (_pc2(data=_pc2().data[:20]), "truncated"),
        (_pc2(width=10**9, height=10**9), "max-cloud-points"),
        (_pc2(fields=_pc2().fields[:2]), "no field z"),
        (_pc2(point_step=8), "does not fit"),
        (_pc2(row_step=4), "row_step"),
        (_pc2(width=-1), "width must be"),
        (_pc2(fields=[SimpleNamespace(name="x", offset=0, datatype=99, count=1)]), "datatype"),
        (SimpleNamespace(height=1), "not a sensor_msgs/PointCloud2"),
    ]
    for msg, match in cases:
        with pytest.raises(ScanError, match=match) as info:
            pointcloud2_xyz(msg, "/points")
        assert "\n" not in format_error(info.value)


GOOD = pcd_bytes(np.array([[1.0, 0.0, 0.5], [0.0, 2.0, 0.5], [-3.0, 0.0, 0.5]]), "ascii")


@pytest.mark.parametrize(("content", "match"), [
    (b"", "empty file"),
    (GOOD.replace(b"DATA ascii\n", b""), "unknown PCD header line .1 0 0.5 7"),
    (GOOD.replace(b"POINTS 3", b"POINTS 4"), "POINTS 4 is not WIDTH 3"),
    (GOOD.replace(b"WIDTH 3", b"WIDTH 99999999999").replace(b"POINTS 3", b"POINTS 99999999999"), "max-cloud-points"),
    (GOOD.replace(b"SIZE 4 4 4 4", b"SIZE 4 4 4"), "as many of each"),
    (GOOD.replace(b"TYPE F F F F", b"TYPE F F F Q"), "TYPE"),
    (GOOD.replace(b"FIELDS x y z", b"FIELDS a y z"), "no field x"),
    (GOOD.replace(b"DATA ascii", b"DATA binary_compressed"), "pcl_convert_pcd_ascii_binary"),
    (GOOD.replace(b"1 0 0.5", b"1 zz 0.5"), "not a number"),
    (GOOD[:-8], "truncated"),
    (GOOD.replace(b"VERSION 0.7", b"VERSION 0.7\nVERSION 0.7"), "twice"),
    (GOOD.replace(b"VIEWPOINT 0 0 0 1 0 0 0", b"VIEWPOINT nan 0 0 1 0 0 0"), "VIEWPOINT"),
    (pcd_bytes(np.ones((5, 3)), "binary")[:-7], "truncated"),
    (GOOD.replace(b"VERSION 0.7", b"VERSION 0.7\nBOGUS 1"), "unknown PCD header line"),
    (GOOD.replace(b"POINTS 3", b"POINTS "), "POINTS has no value"),  # found by scripts/fuzz.py
    (GOOD.replace(b"HEIGHT 1", b"HEIGHT"), "HEIGHT has no value"),
])
def test_pcd_refuses_bad_files(tmp_path: Path, content: bytes, match: str) -> None:
    path = tmp_path / "bad.pcd"
    path.write_bytes(content)
    with pytest.raises(ScanError, match=match) as info:
        read_scans(path)
    text = format_error(info.value)
    assert "\n" not in text and len(text) < 400


def test_pcd_nan_and_huge_values_are_dropped(tmp_path: Path) -> None:
    pts = np.array([[np.nan, 0.0, 0.5], [1e300, 0.0, 0.5], [0.0, 2.0, 0.5], [0.0, -1.0, 1e300]])
    path = tmp_path / "odd.pcd"
    header = pcd_bytes(np.zeros((4, 3)), "ascii", extra_field=False).split(b"DATA ascii\n")[0]
    path.write_bytes(header + b"DATA ascii\n" + b"".join(b"%r %r %r\n" % tuple(p) for p in pts.tolist()))
    (scan,) = read_scans(path, cloud=CloudConfig(z_min=0.0, z_max=1.0, beams=8))
    assert scan.valid.sum() == 1 and scan.ranges[6] == 2.0
    with limits.override(cloud_points=3), pytest.raises(ScanError, match="--max-cloud-points"):
        read_scans(path)
    viewpoint = GOOD.replace(b"VIEWPOINT 0 0 0 1 0 0 0", b"VIEWPOINT 1 0 0 1 0 0 0")
    path.write_bytes(viewpoint)
    assert any("VIEWPOINT" in w for w in read_scans(path, cloud=CloudConfig(z_min=0.0, z_max=1.0)).warnings)


def _refused_or_read(read) -> None:
    """``read()`` returns, or raises one `LocalizerError` on one short line; nothing else."""
    import warnings

    from localizer.errors import LocalizerError

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        try:
            read()
        except LocalizerError as err:
            text = format_error(err)
            assert "\n" not in text and len(text) <= 400, text


@pytest.mark.parametrize("data", ["ascii", "binary"])
def test_damaged_pcd_files_are_read_or_refused_in_one_line(data: str) -> None:
    import random

    from tests.test_fuzz_readers import mutate

    seed = pcd_bytes(np.array([[1.0, 0.0, 0.5], [0.0, 2.0, 0.5], [-3.0, 0.0, 0.5], [0.5, -0.5, 1e300]]), data)
    rng = random.Random(10)
    for _ in range(150):
        content = mutate(seed, rng)
        if content:
            _refused_or_read(lambda c=content: read_pcd(Upload("f.pcd", c), CloudConfig(z_min=0.0, z_max=1.0)))


def test_damaged_pointcloud2_and_grids_are_read_or_refused_in_one_line() -> None:
    import random

    from localizer.ros import grid_from_message
    from tests.ros_fixtures import fill_grid
    from tests.test_ros_convert import grid_msg, small_map

    rng = random.Random(11)
    good = _pc2()
    for _ in range(150):
        data = np.frombuffer(bytes(rng.randrange(256) for _ in range(rng.choice((0, 8, 31, 32, 40)))), np.uint8)
        msg = _pc2(data=data, width=rng.choice((0, 1, 2, 3, 2**31)), point_step=rng.choice((0, 4, 12, 16, 2**32 - 1)),
                   row_step=rng.choice((0, 16, 32, 2**32 - 1)), height=rng.choice((0, 1, 2)))
        _refused_or_read(lambda m=msg: pointcloud2_xyz(m, "/points"))
    _refused_or_read(lambda: pointcloud2_xyz(good, "/points"))
    for _ in range(150):
        msg = fill_grid(grid_msg(), small_map())
        msg.data = [rng.choice((-2, -1, 0, 55, 100, 101, 127, -128, 2**40)) for _ in range(rng.choice((11, 12, 13)))]
        msg.info.resolution = rng.choice((0.05, math.nan, -1.0, 1e300, 1e-9))
        msg.info.origin.position.x = rng.choice((0.0, math.inf, 1e300, -5.0))
        msg.info.origin.orientation.z = rng.choice((0.0, 0.5, math.nan, 1e300))
        _refused_or_read(lambda m=msg: grid_from_message(m))
