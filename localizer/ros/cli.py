"""The ``--ros`` flags of ``globloc localize`` and ``globloc serve``, and the height band flags.

`add_ros_args` adds them; `ros_inputs` starts the node and waits for the map and the
scans (headless); `finish_ros` publishes the best pose with ``--publish`` only, reports
on stderr and stops the node. rclpy is imported only when ``--ros`` is given, so that a
missing extra is one line naming ``pip install 'globloc[ros]'`` and nothing else changes.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from ..errors import ConfigError, RosError, one_line

#: `CloudConfig`'s band, written here so that building a parser loads no NumPy (a test checks they agree).
Z_MIN, Z_MAX = 0.1, 2.0

if TYPE_CHECKING:
    from ..hypotheses import Hypotheses
    from ..maps import OccupancyMap
    from ..scans import LaserScan
    from ..scans.pointcloud import CloudConfig
    from .node import RosConfig, RosLink


def add_cloud_args(p: argparse.ArgumentParser) -> None:
    """``--z-min``, ``--z-max``, ``--lidar-z``: the height band that cuts a 3-D cloud to a scan."""
    g = p.add_argument_group("3-D lidar (.pcd, PointCloud2 in a bag or live)")
    g.add_argument("--z-min", type=float, default=None, help=f"lowest point kept, base frame [m] ({Z_MIN})")
    g.add_argument("--z-max", type=float, default=None, help=f"highest point kept, base frame [m] ({Z_MAX})")
    g.add_argument("--lidar-z", type=float, default=None,
                   help="lidar height above the base frame [m] (default: /tf_static, else 0)")


def add_ros_args(p: argparse.ArgumentParser, headless: bool) -> None:
    """The live-robot flags; ``headless`` (``localize``) adds ``--publish`` and the waiting limits."""
    g = p.add_argument_group("live ROS 2 robot (needs: pip install 'globloc[ros]')")
    g.add_argument("--ros", action="store_true",
                   help="start the ROS 2 node 'globloc': map from /map (unless --map), scans from /scan")
    g.add_argument("--map-topic", default="/map", help="nav_msgs/OccupancyGrid topic (/map)")
    g.add_argument("--scan-topic", default="/scan", help="sensor_msgs/LaserScan topic (/scan)")
    g.add_argument("--cloud-topic", default=None, help="sensor_msgs/PointCloud2 topic of a 3-D lidar, instead")
    g.add_argument("--pose-topic", default="/initialpose", help="where the pose is published (/initialpose)")
    g.add_argument("--keep", type=int, default=10, help="scans kept: the last N, taken as one stationary set (10)")
    g.add_argument("--ros-domain", type=int, default=None, help="ROS domain id (default: $ROS_DOMAIN_ID, else 0)")
    if headless:
        g.add_argument("--publish", action="store_true",
                       help="with --ros, publish the best pose on /initialpose (never without this flag)")
        g.add_argument("--ros-timeout", type=float, default=30.0, help="seconds to wait for the map and scans (30)")
        g.add_argument("--scans", type=int, default=3, dest="ros_scans",
                       help="with --ros, scans to collect before searching (3)")


def cloud_config(args: argparse.Namespace) -> CloudConfig | None:
    """The band flags as a `CloudConfig`; ``None`` when none was given (the defaults apply)."""
    from ..scans.pointcloud import CloudConfig

    given = {k: getattr(args, k, None) for k in ("z_min", "z_max", "lidar_z")}
    if all(v is None for v in given.values()):
        return None
    d = CloudConfig()
    return CloudConfig(z_min=d.z_min if given["z_min"] is None else given["z_min"],
                       z_max=d.z_max if given["z_max"] is None else given["z_max"], lidar_z=given["lidar_z"])


def ros_config(args: argparse.Namespace) -> RosConfig:
    """The `RosConfig` of the flags (raises `ConfigError`)."""
    from ..scans.pointcloud import CloudConfig
    from .node import RosConfig

    return RosConfig(map_topic=args.map_topic, scan_topic=args.scan_topic, pose_topic=args.pose_topic,
                     cloud_topic=args.cloud_topic, keep=args.keep, domain_id=args.ros_domain,
                     cloud=cloud_config(args) or CloudConfig())


def start_link(args: argparse.Namespace) -> RosLink:
    """Start the node of the flags; `RosError` naming the install command when rclpy is missing."""
    from .node import RosLink

    return RosLink(ros_config(args))


def ros_inputs(
    args: argparse.Namespace, load_map: Callable[[Path], OccupancyMap]
) -> tuple[RosLink, OccupancyMap, list[LaserScan]]:
    """Headless: start the node, wait for the map (unless ``--map``) and ``--scans`` scans."""
    if args.scan:
        raise ConfigError("--scan and --ros are two sources of scans: give one")
    if not 1 <= args.ros_scans <= args.keep:
        raise ConfigError(f"--scans must lie in 1..--keep ({args.keep}), got {args.ros_scans}")
    if not 0.0 < args.ros_timeout <= 3600.0:
        raise ConfigError(f"--ros-timeout must lie in (0, 3600] s, got {args.ros_timeout}")
    grid = load_map(args.map) if args.map is not None else None
    link = start_link(args)
    try:
        if not link.wait(args.ros_scans, need_map=grid is None, timeout=args.ros_timeout):
            status = link.status()
            have_map = grid is not None or status.map_shape is not None
            checks = (("a map", have_map), (f"{args.ros_scans} scans", status.scans_kept >= args.ros_scans))
            missing = [what for what, ok in checks if not ok]
            hint = status.hints[0] if status.hints else "; ".join(status.lines()[1:3])
            raise RosError(f"waited {args.ros_timeout:g} s on ROS domain {status.domain_id} for "
                           f"{' and '.join(missing)}: {hint}")
        used = grid if grid is not None else link.map()
        if used is None:
            raise RosError(f"no map on {args.map_topic}")
        return link, used, link.scans(args.ros_scans)
    except BaseException:
        link.close()
        raise


def finish_ros(link: RosLink, hyps: Hypotheses, grid: OccupancyMap, publish: bool) -> None:
    """Report on stderr (first scan to candidates), publish with ``--publish`` only, stop the node."""
    try:
        if link.first_scan_time is not None:
            took = time.monotonic() - link.first_scan_time
            print(f"globloc: ros: candidates {took:.2f} s after the first scan arrived", file=sys.stderr)
        if publish:
            from ..export import candidate_pose_yaml

            candidate_pose_yaml(hyps.best, "not publishing: candidate #1")  # refuse before sending
            result = link.send_pose(hyps.best, grid.frame_id)
            print(f"globloc: ros: {one_line(result.text)}", file=sys.stderr)
            if not result.sent:
                raise RosError(result.text)
    finally:
        link.close()
