"""`localizer.ros.convert` and `localizer.ros.status`: messages to globloc's types, and the hints; no rclpy.

Messages are stand-ins (`types.SimpleNamespace`) with the fields of the real ones, so
that these run wherever the core runs.
"""

from __future__ import annotations

import dataclasses
import math
from types import SimpleNamespace

import numpy as np
import pytest

from localizer import OccupancyMap, limits, load_map
from localizer.errors import LocalizerError, RosError, ScanError, format_error
from localizer.ros import RosStatus, fill_message, grid_from_message, scan_from_message
from localizer.ros.status import hints
from tests.ros_fixtures import DEPOT, fill_grid, fill_scan


def grid_msg() -> SimpleNamespace:
    ns = SimpleNamespace
    return ns(header=ns(frame_id="", stamp=ns(sec=0, nanosec=0)),
              info=ns(resolution=0.0, width=0, height=0,
                      origin=ns(position=ns(x=0.0, y=0.0, z=0.0), orientation=ns(x=0.0, y=0.0, z=0.0, w=1.0))),
              data=[])


def scan_msg() -> SimpleNamespace:
    ns = SimpleNamespace
    return ns(header=ns(frame_id="", stamp=ns(sec=0, nanosec=0)), angle_min=0.0, angle_max=0.0,
              angle_increment=0.0, range_min=0.0, range_max=0.0, ranges=[])


def small_map(yaw: float = 0.3) -> OccupancyMap:
    data = np.array([[100, -1, 0, 0], [0, 0, 55, 100], [100, 100, 100, 0]], np.int8)
    return OccupancyMap(data, 0.05, (1.5, -2.0, yaw), mode="scale", frame_id="map")


def test_occupancy_grid_is_the_same_map_as_the_file() -> None:
    grid = small_map()
    got = grid_from_message(fill_grid(grid_msg(), grid))
    np.testing.assert_array_equal(got.data, grid.data)  # row 0 at the top again
    assert got.resolution == pytest.approx(0.05) and got.origin == pytest.approx(grid.origin)
    assert got.mode == "scale" and got.frame_id == "map" and got.source == "/map"
    np.testing.assert_array_equal(got.occupied, grid.occupied)
    np.testing.assert_array_equal(got.free, grid.free)
    np.testing.assert_array_equal(got.unknown, grid.unknown)
    trinary = dataclasses.replace(grid, data=np.where(grid.data == 55, 0, grid.data).astype(np.int8))
    assert grid_from_message(fill_grid(grid_msg(), trinary)).mode == "trinary"


@pytest.mark.realdata
def test_shared_map_through_a_message() -> None:
    if not DEPOT.is_file():
        pytest.skip("shared data (../shared/data) is absent")
    grid = dataclasses.replace(load_map(DEPOT), origin=(-3.25, 7.5, -0.4))
    got = grid_from_message(fill_grid(grid_msg(), grid))
    np.testing.assert_array_equal(got.data, grid.data)
    assert got.origin == pytest.approx(grid.origin) and got.size_m == pytest.approx(grid.size_m)


def _bad(**changes: object) -> SimpleNamespace:
    msg = fill_grid(grid_msg(), small_map())
    for path, value in changes.items():
        obj = msg
        *head, last = path.split("__")
        for name in head:
            obj = getattr(obj, name)
        setattr(obj, last, value)
    return msg


@pytest.mark.parametrize(("msg", "match"), [
    (_bad(info__width=0), "empty map"),
    (_bad(info__width=10**6, info__height=10**6), "--max-cells"),
    (_bad(info__width=-3), "must be a count"),
    (_bad(info__width=True), "must be a count"),
    (_bad(data=[0] * 11), "data has 11 cells"),
    (_bad(data=[0] * 11 + [101]), "outside -1..100"),
    (_bad(data=[0] * 11 + [-7]), "outside -1..100"),
    (_bad(data=[0] * 11 + ["x"]), "not a list of integers"),
    (_bad(data=None), "not a list of cells"),
    (_bad(info__resolution=math.nan), "resolution must be finite"),
    (_bad(info__resolution=0.0), "resolution must be > 0"),
    (_bad(info__resolution=1e300), "resolution must lie in"),
    (_bad(info__origin__position__x=1e300), "position.x must lie in"),
    (_bad(info__origin__position__y=math.inf), "position.y must be finite"),
    (_bad(info__origin__orientation__w=math.nan), "not a rotation"),
    (_bad(info__origin__orientation__w=0.0, info__origin__orientation__z=0.0), "not a rotation"),
    (_bad(info__origin__orientation__x=0.5), "out of the plane"),
    (_bad(header__frame_id="f" * 5000), "frame_id of 5000 characters"),
    (SimpleNamespace(info=None), "no field info.width"),
])
def test_bad_grids_are_one_line_errors(msg: SimpleNamespace, match: str) -> None:
    with pytest.raises(RosError, match=match) as info:
        grid_from_message(msg)
    assert isinstance(info.value, LocalizerError) and "\n" not in format_error(info.value)


def test_grid_size_is_checked_before_the_data() -> None:
    with limits.override(cells=11), pytest.raises(RosError, match="--max-cells"):
        grid_from_message(fill_grid(grid_msg(), small_map()))


def test_laserscan_message() -> None:
    from localizer.scans import LaserScan

    scan = LaserScan(np.array([1.0, np.inf, 2.5, np.nan]), -0.5, 0.25, 0.1, 10.0)
    got = scan_from_message(fill_scan(scan_msg(), scan, "front_laser", (12, 500_000_000)))
    np.testing.assert_array_equal(got.valid, [True, False, True, False])
    assert got.stamp == 12.5 and got.frame_id == "front_laser" and got.angle_min == -0.5
    bad = fill_scan(scan_msg(), scan)
    bad.angle_increment = math.nan
    with pytest.raises(ScanError, match="angle_increment"):
        scan_from_message(bad)
    bad = fill_scan(scan_msg(), scan)
    bad.header.stamp.sec = 10**15
    with pytest.raises(RosError, match="header.stamp"):
        scan_from_message(bad)
    with limits.override(beams=3), pytest.raises(ScanError, match="--max-beams"):
        scan_from_message(fill_scan(scan_msg(), scan))


def test_fill_message_refuses_unknown_fields() -> None:
    class Msg:
        def __init__(self) -> None:
            self.a = 0
            self.b = SimpleNamespace(c=0, get_fields_and_field_types=lambda: {"c": "int"})

        def get_fields_and_field_types(self) -> dict[str, str]:
            return {"a": "int", "b": "B"}

    msg = fill_message(Msg(), {"a": 3, "b": {"c": 4}})
    assert (msg.a, msg.b.c) == (3, 4)
    with pytest.raises(RosError, match="no field 'typo'"):
        fill_message(Msg(), {"typo": 1})


def status(**changes: object) -> RosStatus:
    base = RosStatus(domain_id=7, topics=(), nodes=("amcl",), map_topic="/map", scan_topic="/scan",
                     map_shape=None, map_resolution=None, map_frame=None, map_error="", scans_kept=0,
                     scan_age_s=None, scan_rate_hz=None, scan_error="", tf_static="waiting", waited_s=10.0,
                     publishers={})
    return dataclasses.replace(base, **changes)


def test_hints_point_to_the_likely_cause() -> None:
    assert hints(status(waited_s=0.5)) == ()  # too early to say
    (domain,) = hints(status(nodes=()))
    assert "domain 7" in domain and "ROS_DOMAIN_ID" in domain
    no_map, no_scan = hints(status(topics=(("/front/scan", ("sensor_msgs/msg/LaserScan",)),)))
    assert "map_server" in no_map and "/front/scan" in no_scan and "--scan-topic" in no_scan
    volatile = hints(status(publishers={"/map": (("slam", "reliable", "volatile"),)}, scans_kept=1, scan_age_s=0.1))
    assert len(volatile) == 1 and "transient local" in volatile[0] and "QoS" in volatile[0]
    best_effort = hints(status(publishers={"/map": (("m", "best_effort", "transient_local"),)}))[0]
    assert "best effort" in best_effort
    stale = hints(status(map_shape=(3, 4), scans_kept=3, scan_age_s=9.0))
    assert stale == ("The last scan is 9 s old: has the lidar stopped?",)
    ok = status(map_shape=(3, 4), map_resolution=0.05, map_frame="map", scans_kept=3, scan_age_s=0.1, scan_rate_hz=10.0)
    assert hints(ok) == ()
    assert ok.lines()[1] == "map on /map: 4 x 3 cells at 0.05 m, frame map"
    assert ok.lines()[2] == "scans on /scan: 3 kept, last 0.1 s ago, 10.0 Hz"


def test_ros_flags_build_without_numpy_and_agree_with_the_library() -> None:
    import subprocess
    import sys

    from localizer.ros.cli import Z_MAX, Z_MIN
    from localizer.scans.pointcloud import CloudConfig

    assert (CloudConfig().z_min, CloudConfig().z_max) == (Z_MIN, Z_MAX)
    code = ("import sys, localizer.cli; localizer.cli.build_parser(); "
            "print(sorted(m for m in ('numpy', 'numba', 'cv2', 'yaml', 'rclpy') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
