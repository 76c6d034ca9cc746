"""globloc on a live ROS 2 robot: the ``globloc`` node and the message conversions it needs.

Installed with the ``globloc[ros]`` extra (rclpy, Fast DDS and the message packages from
the package index; no ROS installation needed). Importing this package imports no rclpy:
`localizer.ros.convert` and `localizer.ros.status` are plain Python, and
`localizer.ros.node.RosLink` imports rclpy when it starts (a `RosError` naming the
install command when it is missing).
"""

from .convert import fill_message as fill_message
from .convert import grid_from_message as grid_from_message
from .convert import pose_message_values as pose_message_values
from .convert import scan_from_message as scan_from_message
from .node import INSTALL as INSTALL
from .node import RosConfig as RosConfig
from .node import RosLink as RosLink
from .node import require_rclpy as require_rclpy
from .status import PublishResult as PublishResult
from .status import RosStatus as RosStatus

__all__ = [
    "INSTALL",
    "PublishResult",
    "RosConfig",
    "RosLink",
    "RosStatus",
    "fill_message",
    "grid_from_message",
    "pose_message_values",
    "require_rclpy",
    "scan_from_message",
]
