"""globloc on a live ROS 2 robot: the ``globloc`` node and the message conversions it needs.

Installed with the ``globloc[ros]`` extra (rclpy, Fast DDS and the message packages from
the package index; no ROS installation needed). Importing this package is cheap and
imports no rclpy: names load on first use, as in `localizer`; `localizer.ros.convert`
and `localizer.ros.status` are plain Python, and `localizer.ros.node.RosLink` imports
rclpy when it starts (a `RosError` naming the install command when it is missing).
`localizer.ros.cli` (the ``--ros`` flags) loads neither NumPy nor rclpy to build a parser.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

_LAZY = {
    ".convert": ("fill_message", "grid_from_message", "pose_message_values", "scan_from_message"),
    ".node": ("INSTALL", "RosConfig", "RosLink", "require_rclpy"),
    ".status": ("PublishResult", "RosStatus"),
}
_MODULE_OF = {name: module for module, names in _LAZY.items() for name in names}


def __getattr__(name: str) -> Any:
    module = _MODULE_OF.get(name)
    if module is None:
        try:
            return importlib.import_module(f".{name}", __name__)
        except ModuleNotFoundError:
            raise AttributeError(f"module {__name__!r} has no attribute {name!r}") from None
    value = getattr(importlib.import_module(module, __name__), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_MODULE_OF))


if TYPE_CHECKING:
    from .convert import fill_message, grid_from_message, pose_message_values, scan_from_message
    from .node import INSTALL, RosConfig, RosLink, require_rclpy
    from .status import PublishResult, RosStatus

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
