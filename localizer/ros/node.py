"""The ``globloc`` ROS 2 node: ``/map``, ``/scan`` (or a cloud) and ``/tf_static`` in, ``/initialpose`` out.

`RosLink` starts one node in its own rclpy context (its own ``ROS_DOMAIN_ID``, no signal
handlers) and spins it in a daemon thread. It subscribes with the QoS each source
publishes with: the map with map_server's reliable, transient-local profile (so a map
published before globloc started still arrives), the lidar with sensor-data QoS (best
effort, which matches reliable publishers too), ``/tf_static`` transient local as tf2
does. It keeps the last ``keep`` scans; `RosLink.scans` hands them over with the mount
from ``/tf_static`` as a stationary set. It publishes on ``/initialpose`` only when
`RosLink.send_pose` is called: the GUI's **Send to robot** click, or ``localize --ros
--publish``. rclpy is imported when a `RosLink` is made, never on import.
"""

from __future__ import annotations

import atexit
import collections
import dataclasses
import math
import os
import re
import threading
import time
from dataclasses import dataclass, field
from typing import Any

from ..errors import ConfigError, LocalizerError, RosError, format_error
from ..geometry import Pose
from ..hypotheses import Candidate
from ..maps import OccupancyMap
from ..scans.cloudbag import lidar_height
from ..scans.laserscan import LaserScan
from ..scans.odom import attach_odometry, odometry_track
from ..scans.odom import odometry_pose as odom_from_message
from ..scans.pointcloud import CloudConfig, cloud_to_scan, pointcloud2_xyz
from ..scans.tf import _add_transforms, _lidar_mount, _StaticTf
from .convert import fill_message, grid_from_message, pose_message_values, scan_from_message, stamp_seconds
from .status import PublishResult, RosStatus, hints

INSTALL = "pip install 'globloc[ros]'"
_TOPIC = re.compile(r"/?[A-Za-z_~][A-Za-z0-9_/~{}]*")
_MAX_DOMAIN = 232
#: Odometry messages kept (at 50 Hz, over three minutes).
ODOM_KEEP = 10_000


def require_rclpy() -> Any:
    """Import rclpy and the message packages, or raise the one-line `RosError` naming the install."""
    try:
        import geometry_msgs.msg  # noqa: F401
        import nav_msgs.msg  # noqa: F401
        import rclpy
        import sensor_msgs.msg  # noqa: F401
    except ImportError as err:
        raise RosError(f"ROS 2 support is not installed ({err.name or err}); install it with: {INSTALL}") from err
    return rclpy


@dataclass(frozen=True)
class RosConfig:
    """What the node subscribes to and keeps.

    Attributes
    ----------
    map_topic, scan_topic, pose_topic : the topics (``/map``, ``/scan``, ``/initialpose``).
    cloud_topic : a ``sensor_msgs/PointCloud2`` topic of a 3-D lidar, cut to planar scans by
        ``cloud``; ``None`` reads only ``scan_topic``.
    keep : scans kept (the last ones); the stationary set the search takes.
    odom_topic : the robot's ``nav_msgs/Odometry``; scans taken while it shows motion are
        searched as a drive (`scans_since`, `localizer.drive`).
    drive_keep : scans kept for a drive (the last ones; at 10 Hz, a minute).
    domain_id : the ROS domain; ``None`` takes ``ROS_DOMAIN_ID`` (0 when unset).
    cloud : the height band of the cloud topic.
    """

    map_topic: str = "/map"
    scan_topic: str = "/scan"
    pose_topic: str = "/initialpose"
    cloud_topic: str | None = None
    keep: int = 10
    odom_topic: str = "/odom"
    drive_keep: int = 600
    domain_id: int | None = None
    cloud: CloudConfig = field(default_factory=CloudConfig)

    def __post_init__(self) -> None:
        for name in ("map_topic", "scan_topic", "pose_topic", "cloud_topic", "odom_topic"):
            value = getattr(self, name)
            if value is not None and (not isinstance(value, str) or not _TOPIC.fullmatch(value) or len(value) > 256):
                raise ConfigError(f"{name} must be a ROS topic name like /scan, got {value!r}")
        for name, top in (("keep", 1000), ("drive_keep", 10000)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= top:
                raise ConfigError(f"{name} must be an integer in 1..{top}, got {value!r}")
        if self.domain_id is not None and not 0 <= self.domain_id <= _MAX_DOMAIN:
            raise ConfigError(f"ROS domain id must lie in 0..{_MAX_DOMAIN}, got {self.domain_id}")

    def resolved_domain(self) -> int:
        """The domain id in force: ``domain_id``, else ``ROS_DOMAIN_ID``, else 0."""
        if self.domain_id is not None:
            return self.domain_id
        text = os.environ.get("ROS_DOMAIN_ID", "").strip()
        try:
            value = int(text) if text else 0
        except ValueError:
            raise ConfigError(f"ROS_DOMAIN_ID must be an integer, got {text!r}") from None
        if not 0 <= value <= _MAX_DOMAIN:
            raise ConfigError(f"ROS_DOMAIN_ID must lie in 0..{_MAX_DOMAIN}, got {value}")
        return value


class RosLink:
    """One running ``globloc`` node; thread-safe. Close it with `close` (or use ``with``).

    Raises `RosError` when rclpy is not installed (naming ``pip install 'globloc[ros]'``).
    """

    def __init__(self, config: RosConfig | None = None, node_name: str = "globloc") -> None:
        self.config = config = config or RosConfig()
        self.domain_id = config.resolved_domain()
        rclpy = require_rclpy()
        from geometry_msgs.msg import PoseWithCovarianceStamped
        from nav_msgs.msg import OccupancyGrid, Odometry
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
        from rclpy.signals import SignalHandlerOptions
        from sensor_msgs.msg import LaserScan as LaserScanMsg
        from sensor_msgs.msg import PointCloud2

        self._lock = threading.Lock()
        self._map: OccupancyMap | None = None
        self._map_error = ""
        self._map_time: float | None = None
        self.map_generation = 0
        self._scans: collections.deque[LaserScan] = collections.deque(maxlen=max(config.keep, config.drive_keep))
        self._odom: collections.deque[tuple[float, Pose]] = collections.deque(maxlen=ODOM_KEEP)
        self._odom_error = ""
        self._times: collections.deque[float] = collections.deque(maxlen=50)
        self._scan_error = ""
        self.first_scan_time: float | None = None
        self.scans_received = 0  # a cheap "anything new?" for a poller (`localizer.ros.watch`)
        self._static_tf = _StaticTf({})
        self._tf_note = "waiting"
        self._started = time.monotonic()
        self._published = 0
        self._context = rclpy.Context()
        rclpy.init(context=self._context, domain_id=self.domain_id, signal_handler_options=SignalHandlerOptions.NO)
        try:
            self._node = rclpy.create_node(node_name, context=self._context)
            latched = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE,
                                 durability=DurabilityPolicy.TRANSIENT_LOCAL)
            self._node.create_subscription(OccupancyGrid, config.map_topic, self._on_map, latched)
            self._node.create_subscription(LaserScanMsg, config.scan_topic, self._on_scan, qos_profile_sensor_data)
            if config.cloud_topic is not None:
                self._node.create_subscription(PointCloud2, config.cloud_topic, self._on_cloud, qos_profile_sensor_data)
            self._node.create_subscription(Odometry, config.odom_topic, self._on_odom, qos_profile_sensor_data)
            self._subscribe_tf(QoSProfile(depth=100, history=HistoryPolicy.KEEP_LAST,
                                          reliability=ReliabilityPolicy.RELIABLE,
                                          durability=DurabilityPolicy.TRANSIENT_LOCAL))
            self._pose_pub = self._node.create_publisher(PoseWithCovarianceStamped, config.pose_topic, 10)
            self._pose_type = PoseWithCovarianceStamped
            self._executor = SingleThreadedExecutor(context=self._context)
            self._executor.add_node(self._node)
        except BaseException:
            self._context.try_shutdown()
            raise
        self._thread = threading.Thread(target=self._spin, name="globloc-ros", daemon=True)
        self._thread.start()
        atexit.register(self.close)  # a CLI run that fails before its close still leaves the graph cleanly

    # ------------------------------------------------------------------ node side
    def _subscribe_tf(self, qos: Any) -> None:
        """``/tf_static`` as tf2's static listener takes it; skipped when tf2_msgs is missing.

        tf2_msgs is not on the package index (a ROS install has it), so a pip-only install
        reads no ``/tf_static`` and says so in the status.
        """
        try:
            from tf2_msgs.msg import TFMessage
        except ImportError:
            self._tf_note = "not read (tf2_msgs is not installed here; set the lidar mount by hand)"
            return
        self._node.create_subscription(TFMessage, "/tf_static", self._on_tf, qos)

    def _spin(self) -> None:
        while self._context.ok():
            try:
                self._executor.spin_once(timeout_sec=0.1)
            except Exception:  # shutting down under the executor, or a callback bug: stop quietly
                if not self._context.ok():
                    return
                time.sleep(0.1)

    def _on_map(self, msg: Any) -> None:
        try:
            grid = grid_from_message(msg, self.config.map_topic)
        except LocalizerError as err:
            with self._lock:
                self._map_error = format_error(err)
            return
        with self._lock:
            self._map, self._map_error, self._map_time = grid, "", time.monotonic()
            self.map_generation += 1

    def _keep_scan(self, scan: LaserScan) -> None:
        now = time.monotonic()
        with self._lock:
            if self.first_scan_time is None:
                self.first_scan_time = now
            self._scans.append(scan)
            self.scans_received += 1
            self._times.append(now)
            self._scan_error = ""

    def _on_scan(self, msg: Any) -> None:
        try:
            self._keep_scan(scan_from_message(msg, self.config.scan_topic))
        except LocalizerError as err:
            with self._lock:
                self._scan_error = format_error(err)

    def _on_cloud(self, msg: Any) -> None:
        where = self.config.cloud_topic or "cloud"
        try:
            frame = str(msg.header.frame_id)
            with self._lock:
                height = lidar_height(self._static_tf, frame) if self._static_tf.parent else None
            scan = cloud_to_scan(pointcloud2_xyz(msg, where), self.config.cloud, where, lidar_z=height,
                                 frame_id=frame, stamp=stamp_seconds(msg, where), source=where)
            self._keep_scan(scan)
        except LocalizerError as err:
            with self._lock:
                self._scan_error = format_error(err)

    def _on_odom(self, msg: Any) -> None:
        where = self.config.odom_topic
        try:
            pose = odom_from_message(msg, where)
            stamp = stamp_seconds(msg, where)
        except LocalizerError as err:
            with self._lock:
                self._odom_error = format_error(err)
            return
        with self._lock:
            self._odom.append((stamp, pose))
            self._odom_error = ""

    def _on_tf(self, msg: Any) -> None:
        try:
            with self._lock:
                _add_transforms(self._static_tf, msg, "/tf_static")
                self._tf_note = f"{len(self._static_tf.parent)} static transforms"
        except LocalizerError as err:
            with self._lock:
                self._tf_note = format_error(err)

    # ------------------------------------------------------------------ caller side
    def map(self) -> OccupancyMap | None:
        """The last map received (``None`` before the first)."""
        with self._lock:
            return self._map

    def scans(self, n: int | None = None) -> list[LaserScan]:
        """The last ``n`` scans (``keep`` when ``None``), with ``T_base_lidar`` from ``/tf_static``
        and ``odom_pose`` from the odometry topic (when it covers them).
        """
        with self._lock:
            kept = list(self._scans)[-(n or self.config.keep):] if self._scans else []
        return self._completed(kept)

    def scans_since(self, seconds: float) -> list[LaserScan]:
        """The scans of the last ``seconds`` (by their stamps, up to ``drive_keep``), completed
        as `scans` does: a drive when their odometry shows motion.
        """
        with self._lock:
            kept = list(self._scans)
        if kept:
            end = kept[-1].stamp
            kept = [s for s in kept if end - seconds <= s.stamp <= end]
        return self._completed(kept)

    def _completed(self, kept: list[LaserScan]) -> list[LaserScan]:
        """``kept`` with the mount ``/tf_static`` gives and the odometry topic's poses (as a bag's)."""
        with self._lock:
            odom = list(self._odom)
            warnings: list[str] = []
            mounts = ({s.frame_id: _lidar_mount(self._static_tf, s.frame_id, "/tf_static", warnings) for s in kept}
                      if self._static_tf.parent else {})
        out = [s if mounts.get(s.frame_id) is None else dataclasses.replace(s, T_base_lidar=mounts[s.frame_id])
               for s in kept]
        track = odometry_track(odom, f"{self.config.odom_topic} (nav_msgs/Odometry)")
        return out if track is None else attach_odometry(out, track, self.config.odom_topic)[0]

    def odometry(self, stamp: float | None = None) -> Pose | None:
        """The odometry pose at ``stamp`` (interpolated, ``None`` outside what arrived); the last one when ``None``."""
        with self._lock:
            if stamp is None:
                return self._odom[-1][1] if self._odom else None
            odom = list(self._odom)
        track = odometry_track(odom, self.config.odom_topic)
        return None if track is None else track.at(stamp)

    @property
    def node(self) -> Any:
        """The rclpy node, for a companion that adds its own topics (`localizer.ros.watch`)."""
        return self._node

    def wait(self, scans: int = 1, need_map: bool = True, timeout: float = 30.0) -> bool:
        """Block until a map (if ``need_map``) and ``scans`` scans arrived; ``False`` on timeout."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self._lock:
                if (self._map is not None or not need_map) and len(self._scans) >= min(scans, self.config.keep):
                    return True
            time.sleep(0.05)
        return False

    def status(self) -> RosStatus:
        """What the page shows: domain, topics seen, map, scan age and rate, and plain hints."""
        now = time.monotonic()
        node = self._node
        try:
            topics = tuple((name, tuple(types)) for name, types in node.get_topic_names_and_types())
            others = tuple(n for n in node.get_node_names() if n != node.get_name() and not n.startswith("_"))
            pubs = {t: self._publishers(t) for t in (self.config.map_topic, self.config.scan_topic)}
        except Exception:  # the context went down under us (closing)
            topics, others, pubs = (), (), {}
        with self._lock:
            times = list(self._times)
            grid = self._map
            status = RosStatus(
                domain_id=self.domain_id,
                topics=topics,
                nodes=others,
                map_topic=self.config.map_topic,
                scan_topic=self.config.cloud_topic or self.config.scan_topic,
                map_shape=grid.shape if grid is not None else None,
                map_resolution=grid.resolution if grid is not None else None,
                map_frame=grid.frame_id if grid is not None else None,
                map_error=self._map_error,
                scans_kept=len(self._scans),
                scan_age_s=now - times[-1] if times else None,
                scan_rate_hz=(len(times) - 1) / (times[-1] - times[0]) if len(times) > 1 and times[-1] > times[0]
                else None,
                scan_error=self._scan_error or self._odom_error,
                tf_static=self._tf_note,
                waited_s=now - self._started,
                publishers=pubs,
                published=self._published,
            )
        return dataclasses.replace(status, hints=hints(status))

    def _publishers(self, topic: str) -> tuple[tuple[str, str, str], ...]:
        """``(node, reliability, durability)`` of each publisher on ``topic``."""
        out = []
        for info in self._node.get_publishers_info_by_topic(topic):
            qos = info.qos_profile
            out.append((info.node_name, qos.reliability.name.lower(), qos.durability.name.lower()))
        return tuple(out)

    def send_pose(self, candidate: Candidate, frame_id: str | None = None, wait_s: float = 2.0) -> PublishResult:
        """Publish ``candidate`` on ``/initialpose`` once, if a subscriber listens.

        Waits up to ``wait_s`` for the publisher to match a subscriber (AMCL); publishes
        only then, and says how many matched. ``frame_id`` defaults to the map's header
        frame. Raises `ExportError` when the candidate has no valid covariance.
        """
        grid = self.map()
        frame = frame_id or (grid.frame_id if grid is not None else "map")
        now = self._node.get_clock().now().to_msg()
        msg = fill_message(self._pose_type(), pose_message_values(candidate, frame, (now.sec, now.nanosec)))
        topic = self.config.pose_topic
        deadline = time.monotonic() + max(wait_s, 0.0)
        while self._pose_pub.get_subscription_count() == 0 and time.monotonic() < deadline:
            time.sleep(0.02)
        count = self._pose_pub.get_subscription_count()
        if count == 0:
            return PublishResult(False, 0, f"No subscriber on {topic} (is AMCL running, on ROS domain "
                                           f"{self.domain_id}?): nothing was sent.")
        self._pose_pub.publish(msg)
        with self._lock:
            self._published += 1
        x, y, yaw = candidate.pose
        return PublishResult(True, count, f"Sent x {x:.3f} m, y {y:.3f} m, yaw {math.degrees(yaw):.1f}° "
                                          f"(frame {frame}) on {topic}; {count} subscriber(s) matched.")

    def close(self) -> None:
        """Stop the node and its thread; safe to call twice."""
        if not self._context.ok():
            return
        atexit.unregister(self.close)
        self._context.try_shutdown()
        self._thread.join(timeout=2.0)
        try:
            self._executor.shutdown(timeout_sec=1.0)
            self._node.destroy_node()
        except Exception:  # already gone with the context
            pass

    def __enter__(self) -> RosLink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


__all__ = ["INSTALL", "RosConfig", "RosLink", "require_rclpy"]
