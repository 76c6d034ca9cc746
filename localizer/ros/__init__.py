"""globloc on a live ROS 2 robot: the ``globloc`` node and the message conversions it needs.

Installed with the ``globloc[ros]`` extra (rclpy, Fast DDS and the message packages from
the package index; no ROS installation needed). Importing this package is cheap and
imports no rclpy: names load on first use, as in `localizer`; `localizer.ros.convert`
and `localizer.ros.status` are plain Python, and `localizer.ros.node.RosLink` imports
rclpy when it starts (a `RosError` naming the install command when it is missing), as
`localizer.ros.watch.WatchLink`, the lost-robot watchdog over it, needs it running.
`localizer.ros.cli` (the ``--ros`` flags) loads neither NumPy nor rclpy to build a parser.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from .._lazy import lazy_names

_LAZY = {
    ".convert": ("fill_message", "grid_from_message", "pose_message_values", "scan_from_message"),
    ".node": ("INSTALL", "RosConfig", "RosLink", "require_rclpy"),
    ".status": ("PublishResult", "RosStatus"),
    ".watch": ("WatchLink",),
}
__getattr__, __dir__ = lazy_names(__name__, globals(), _LAZY)


if TYPE_CHECKING:
    from .convert import fill_message, grid_from_message, pose_message_values, scan_from_message
    from .node import INSTALL, RosConfig, RosLink, require_rclpy
    from .status import PublishResult, RosStatus
    from .watch import WatchLink

__all__ = [
    "INSTALL",
    "PublishResult",
    "RosConfig",
    "RosLink",
    "RosStatus",
    "WatchLink",
    "fill_message",
    "grid_from_message",
    "pose_message_values",
    "require_rclpy",
    "scan_from_message",
]
