"""``/tf_static`` in a bag: where the lidar sits on the robot (``T_base_lidar``).

`_read_static_tf` collects the static transforms of a bag into a `_StaticTf` forest;
`_lidar_mount` chains them from the base frame to a scan's frame, projected onto the
plane (x, y, yaw), and returns a warning when the chain is missing or tilted.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from .._validate import check_lidar_pose, check_pose
from ..errors import ScanError, shown
from ..geometry import Pose, compose, invert, quaternion_to_yaw
from .bagio import _call, _field, _guarded

if TYPE_CHECKING:
    from rosbags.highlevel import AnyReader

_TF_TYPES = ("tf2_msgs/msg/TFMessage", "tf/msg/tfMessage")
_BASE_FRAMES = ("base_link", "base_footprint")
_TILT_WARN_RAD = 0.05


@dataclass(frozen=True)
class _StaticTf:
    """``/tf_static`` as a forest: each child frame's parent and planar pose in it.

    ``height`` holds each child's z in its parent [m], for the height band of a 3-D
    lidar (`localizer.scans.pointcloud`).
    """

    parent: dict[str, tuple[str, Pose, float]]
    height: dict[str, float] = field(default_factory=dict)

    def z_to_root(self, frame: str) -> tuple[str, float]:
        """``(root, z of frame above root)``, summing the links' z (exact while they are level)."""
        z = 0.0
        seen = {frame}
        while frame in self.parent:
            z += self.height.get(frame, 0.0)
            frame = self.parent[frame][0]
            if frame in seen:
                break
            seen.add(frame)
        return frame, z

    def lidar_height(self, base: str, lidar: str) -> float | None:
        """The height of ``lidar`` above ``base`` [m], or ``None`` when they are not connected."""
        root_l, z_l = self.z_to_root(lidar)
        root_b, z_b = self.z_to_root(base)
        return z_l - z_b if root_l == root_b else None

    def to_root(self, frame: str) -> tuple[str, Pose, float]:
        """``(root, T_root_frame, largest tilt on the way)``."""
        T: Pose = (0.0, 0.0, 0.0)
        tilt = 0.0
        seen = {frame}
        while frame in self.parent:
            parent, T_parent_frame, link_tilt = self.parent[frame]
            T = compose(T_parent_frame, T)
            tilt = max(tilt, link_tilt)
            frame = parent
            if frame in seen:
                break
            seen.add(frame)
        return frame, T, tilt

    def base_to(self, lidar: str) -> tuple[str, Pose, float] | None:
        """``(base frame, T_base_lidar, tilt)``, or ``None`` when no base frame connects.

        The base is ``base_link``, else ``base_footprint``, else (when the tree has
        neither) the root of the lidar's tree.
        """
        frames = set(self.parent) | {p for p, _, _ in self.parent.values()}
        if lidar not in frames:
            return None
        root, T_root_lidar, tilt_lidar = self.to_root(lidar)
        bases = [b for b in _BASE_FRAMES if b in frames]
        if not bases:
            return root, T_root_lidar, tilt_lidar
        for base in bases:
            base_root, T_root_base, tilt_base = self.to_root(base)
            if base_root == root:
                T_base_lidar = compose(invert(T_root_base), T_root_lidar)
                return base, T_base_lidar, max(tilt_lidar, tilt_base)
        return None


def _frame(name: object) -> str:
    """A tf frame name without the ROS 1 leading slash."""
    return str(name).lstrip("/")


def _read_static_tf(
    reader: AnyReader, topics: Mapping[str, Any], label: str, bag: Path
) -> _StaticTf | None:
    """Collect ``/tf_static`` into a `_StaticTf`, or ``None`` when the bag has none."""
    info = topics.get("/tf_static")
    if info is None or info.msgtype not in _TF_TYPES:
        return None
    static_tf = _StaticTf({})
    where = f"{label}: /tf_static"
    messages = _guarded(reader.messages(connections=info.connections), label, bag)
    for connection, _, raw in messages:
        msg = _call(label, bag, reader.deserialize, raw, connection.msgtype)
        _add_transforms(static_tf, msg, where)
    return static_tf


def _add_transforms(static_tf: _StaticTf, msg: object, where: str) -> None:
    """Add the transforms of one ``tf2_msgs/TFMessage`` (from a bag, or live) to ``static_tf``."""
    for tf in _field(msg, "transforms", where):
        child = _frame(_field(tf, "child_frame_id", where))
        frame = _frame(_field(_field(tf, "header", where), "frame_id", where))
        transform = _field(tf, "transform", where)
        t = _field(transform, "translation", where)
        q = _field(transform, "rotation", where)
        link = f"transform {shown(frame)} -> {shown(child)}"
        try:
            qx, qy, qz, qw = (float(_field(q, c, where)) for c in "xyzw")
            norm = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
            pose = (float(_field(t, "x", where)), float(_field(t, "y", where)))
            z = float(_field(t, "z", where))
        except (TypeError, ValueError, OverflowError):
            raise ScanError(f"{where}: {link} is not made of numbers") from None
        if not math.isfinite(norm) or norm == 0.0:
            raise ScanError(f"{where}: {link} has a bad rotation")
        qx, qy, qz, qw = qx / norm, qy / norm, qz / norm, qw / norm
        tilt = math.acos(max(-1.0, min(1.0, 1.0 - 2.0 * (qx * qx + qy * qy))))
        if not all(math.isfinite(v) for v in (*pose, z)):
            raise ScanError(f"{where}: {link} is not finite")
        check_pose(link, (*pose, 0.0), where=f"{where}: ", error=ScanError)
        check_pose(f"{link} z", (z, 0.0, 0.0), where=f"{where}: ", error=ScanError)
        static_tf.parent[child] = (frame, (*pose, quaternion_to_yaw(qx, qy, qz, qw)), tilt)
        static_tf.height[child] = z


def _lidar_mount(
    static_tf: _StaticTf | None, frame: str, label: str, warnings: list[str]
) -> Pose | None:
    """``T_base_lidar`` for ``frame`` from ``/tf_static``; odd mountings append to ``warnings``."""
    if static_tf is None:
        return None
    found = static_tf.base_to(_frame(frame))
    if found is None:
        warnings.append(
            f"{label}: /tf_static has no path from a base frame to {shown(frame)}; T_base_lidar unknown"
        )
        return None
    base, T_base_lidar, tilt = found
    check_lidar_pose(
        f"T_base_lidar of {shown(frame)} from /tf_static", T_base_lidar, where=f"{label}: ", error=ScanError
    )
    if tilt > _TILT_WARN_RAD:
        flipped = " (upside down: beams are mirrored)" if tilt > math.pi / 2.0 else ""
        warnings.append(
            f"{label}: a transform between {shown(base)} and {shown(frame)} is tilted by {tilt:.2f} rad"
            f"{flipped}; T_base_lidar keeps only x, y and yaw"
        )
    return T_base_lidar
