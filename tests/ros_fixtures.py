"""Helpers of the ROS 2 tests: loopback DDS with a domain of its own, a fake robot node, a 3-D lidar.

Importing this module pins DDS discovery to localhost (before any rclpy context starts).
`claim_domain` gives each test its own ``ROS_DOMAIN_ID``, held by a file lock, so that
parallel runs on one machine never share a domain. `FakeRobot` is what a robot runs:
map_server's latched ``/map``, a lidar driver's ``/scan`` or ``/points``, and AMCL's
``/initialpose`` subscription, which records what arrives. `lidar_16` ray casts a
16-beam 3-D lidar (VLP-16 elevations) with a floor and a ceiling in a 2-D map.
"""

from __future__ import annotations

import fcntl
import math
import os
import threading
from pathlib import Path
from typing import Any

import numpy as np

from localizer import OccupancyMap
from localizer.geometry import Pose, wrap_angle, yaw_to_quaternion
from localizer.scans import LaserScan
from localizer.simulate import ScanSimConfig, simulate_scan

os.environ.update(ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", RMW_IMPLEMENTATION="rmw_fastrtps_cpp")
os.environ.pop("ROS_LOCALHOST_ONLY", None)  # deprecated; the range above says it

SHARED = Path(__file__).resolve().parent.parent.parent / "shared" / "data"
INTEL_LOG = SHARED / "logs" / "radish_gmapping_corrected" / "intel-corrected.log.gz"
DEPOT = SHARED / "maps" / "nav2_depot" / "depot.yaml"
_LOCKS: list[Any] = []


def assert_near(pose: Pose, truth: Pose, metres: float = 0.25, degrees: float = 3.0) -> None:
    """``pose`` within ``metres`` and ``degrees`` of ``truth`` (a right answer, by default)."""
    assert math.hypot(pose[0] - truth[0], pose[1] - truth[1]) < metres, (pose, truth)
    assert abs(wrap_angle(pose[2] - truth[2])) < math.radians(degrees), (pose, truth)


def claim_domain() -> int:
    """A ROS domain id no other process on this machine holds (1..200), held until exit."""
    for domain in range(1 + os.getpid() % 150, 201):
        handle = open(f"/tmp/globloc-test-ros-domain-{domain}.lock", "w")  # noqa: SIM115 (held open)
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            handle.close()
            continue
        _LOCKS.append(handle)
        return domain
    raise RuntimeError("no free ROS domain id")


def fill_grid(msg: Any, grid: OccupancyMap) -> Any:
    """An ``OccupancyGrid`` as map_server publishes ``grid`` (rows bottom-up, origin with yaw)."""
    rows, cols = grid.shape
    msg.header.frame_id = grid.frame_id
    msg.info.resolution = float(grid.resolution)
    msg.info.width, msg.info.height = cols, rows
    msg.info.origin.position.x, msg.info.origin.position.y = float(grid.origin[0]), float(grid.origin[1])
    qx, qy, qz, qw = yaw_to_quaternion(grid.origin[2])
    o = msg.info.origin.orientation
    o.x, o.y, o.z, o.w = qx, qy, qz, qw
    msg.data = np.flipud(grid.data).astype(np.int8).ravel().tolist()
    return msg


def fill_scan(msg: Any, scan: LaserScan, frame_id: str = "laser", stamp: tuple[int, int] = (0, 0)) -> Any:
    """A ``sensor_msgs/LaserScan`` of ``scan``."""
    msg.header.frame_id = frame_id
    msg.header.stamp.sec, msg.header.stamp.nanosec = stamp
    n = len(scan.ranges)
    msg.angle_min = float(scan.angle_min)
    msg.angle_increment = float(scan.angle_increment)
    msg.angle_max = float(scan.angle_min + scan.angle_increment * (n - 1))
    msg.range_min, msg.range_max = float(scan.range_min), float(min(scan.range_max, 1e30))
    ranges = np.where(scan.valid, scan.ranges, np.inf)  # a driver sends inf for no return
    msg.ranges = [float(v) for v in ranges.astype(np.float32)]
    return msg


def lidar_16(grid: OccupancyMap, pose: Pose, height: float = 0.6, ceiling: float = 2.5,
             T_base_lidar: Pose = (0.0, 0.0, 0.0), azimuths: int = 900) -> np.ndarray:
    """``(n, 3)`` points in the lidar frame of a VLP-16 at ``height`` over the floor, at base ``pose``.

    Each azimuth's planar distance to the wall comes from the 2-D ray caster; a beam at
    elevation e hits the floor (e < 0) or the ceiling (e > 0) first when that is nearer,
    else the wall at height ``d tan e``. No noise, every beam returns.
    """
    cfg = ScanSimConfig(n_beams=azimuths, sigma_r=0.0, p_missing=0.0, n_obstacles=0, range_max=60.0)
    planar = simulate_scan(grid, pose, cfg, T_base_lidar=T_base_lidar)
    wall = planar.ranges
    azimuth = planar.angles
    pts = []
    for e in np.radians(np.arange(-15.0, 16.0, 2.0)):
        with np.errstate(divide="ignore"):
            floor = height / math.tan(-e) if e < 0 else np.inf
            roof = (ceiling - height) / math.tan(e) if e > 0 else np.inf
        d = np.minimum(np.minimum(wall, floor), roof)
        z = np.where(d == floor, -height, np.where(d == roof, ceiling - height, d * math.tan(e)))
        ok = np.isfinite(d)
        pts.append(np.column_stack([d * np.cos(azimuth), d * np.sin(azimuth), z])[ok])
    return np.concatenate(pts)


def pcd_bytes(xyz: np.ndarray, data: str = "binary", extra_field: bool = True) -> bytes:
    """A PCL PCD v0.7 file of the points, with an intensity field after z as PCL writes it."""
    n = len(xyz)
    fields = "x y z intensity" if extra_field else "x y z"
    k = 4 if extra_field else 3
    header = (f"# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS {fields}\nSIZE {' '.join(['4'] * k)}\n"
              f"TYPE {' '.join(['F'] * k)}\nCOUNT {' '.join(['1'] * k)}\nWIDTH {n}\nHEIGHT 1\n"
              f"VIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA {data}\n")
    values = np.column_stack([xyz, np.full(n, 7.0)]) if extra_field else xyz
    if data == "ascii":
        body = "".join(" ".join(f"{v:.6g}" for v in row) + "\n" for row in values)
        return header.encode() + body.encode()
    with np.errstate(over="ignore"):  # 1e300 in a float32 field is inf, as PCL would write it
        return header.encode() + values.astype("<f4").tobytes()


def pointcloud2_fields(xyz: np.ndarray) -> dict[str, Any]:
    """The fields of a ``PointCloud2`` of the points: x y z float32 and intensity, one row."""
    n = len(xyz)
    data = np.column_stack([xyz, np.full(n, 7.0)]).astype("<f4").tobytes()
    fields = [(name, 4 * k, 7, 1) for k, name in enumerate(("x", "y", "z", "intensity"))]
    return {"height": 1, "width": n, "fields": fields, "is_bigendian": False, "point_step": 16,
            "row_step": 16 * n, "data": np.frombuffer(data, np.uint8), "is_dense": True}


class FakeRobot:
    """The robot's side of the graph in its own rclpy context: map_server, a lidar, AMCL's subscription."""

    def __init__(self, domain: int, scan_topic: str = "/scan") -> None:
        import rclpy
        from geometry_msgs.msg import PoseWithCovarianceStamped
        from nav_msgs.msg import OccupancyGrid
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
        from rclpy.signals import SignalHandlerOptions
        from sensor_msgs.msg import LaserScan as LaserScanMsg
        from sensor_msgs.msg import PointCloud2

        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node("fake_robot", context=self.context)
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.map_pub = self.node.create_publisher(OccupancyGrid, "/map", latched)
        self.scan_pub = self.node.create_publisher(LaserScanMsg, scan_topic, qos_profile_sensor_data)
        self.cloud_pub = self.node.create_publisher(PointCloud2, "/points", qos_profile_sensor_data)
        from nav_msgs.msg import Odometry

        self.odom_pub = self.node.create_publisher(Odometry, "/odom", qos_profile_sensor_data)
        self._odom_type = Odometry
        self.received: list[Any] = []
        self._types = (OccupancyGrid, LaserScanMsg, PointCloud2)
        self.node.create_subscription(PoseWithCovarianceStamped, "/initialpose", self.received.append, 10)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self) -> None:
        while self.context.ok():
            try:
                self.executor.spin_once(timeout_sec=0.05)
            except Exception:
                return

    def publish_map(self, grid: OccupancyMap) -> None:
        self.map_pub.publish(fill_grid(self._types[0](), grid))

    def publish_scan(self, scan: LaserScan, frame_id: str = "laser") -> None:
        now = self.node.get_clock().now().to_msg()
        self.scan_pub.publish(fill_scan(self._types[1](), scan, frame_id, (now.sec, now.nanosec)))

    def publish_odom(self, pose: tuple[float, float, float]) -> None:
        """The base's odometry pose now, as a wheel-odometry driver publishes it."""
        from localizer.geometry import yaw_to_quaternion

        msg = self._odom_type()
        msg.header.stamp = self.node.get_clock().now().to_msg()
        msg.header.frame_id, msg.child_frame_id = "odom", "base_link"
        msg.pose.pose.position.x, msg.pose.pose.position.y = float(pose[0]), float(pose[1])
        qx, qy, qz, qw = yaw_to_quaternion(pose[2])
        o = msg.pose.pose.orientation
        o.x, o.y, o.z, o.w = qx, qy, qz, qw
        self.odom_pub.publish(msg)

    def publish_cloud(self, xyz: np.ndarray, frame_id: str = "velodyne") -> None:
        from sensor_msgs.msg import PointField

        msg = self._types[2]()
        f = pointcloud2_fields(xyz)
        msg.header.frame_id = frame_id
        msg.height, msg.width, msg.is_bigendian = f["height"], f["width"], f["is_bigendian"]
        msg.point_step, msg.row_step, msg.is_dense = f["point_step"], f["row_step"], f["is_dense"]
        msg.fields = [PointField(name=n, offset=o, datatype=d, count=c) for n, o, d, c in f["fields"]]
        msg.data = f["data"].tobytes()
        self.cloud_pub.publish(msg)

    def close(self) -> None:
        self.context.try_shutdown()
        self.thread.join(timeout=2.0)
