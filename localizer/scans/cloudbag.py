"""``sensor_msgs/PointCloud2`` messages of a bag, each cut to a planar scan (3-D lidars).

`localizer.scans.bag` hands a PointCloud2 topic here; each message is decoded by
`localizer.scans.pointcloud.pointcloud2_xyz` and cut by the `CloudConfig` height band,
with the lidar's mount (x, y, yaw) and height from ``/tf_static`` when the bag has it.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

from .._validate import check_stamp
from ..errors import ScanError
from ..geometry import Pose
from .bagio import _call, _field, _guarded
from .laserscan import LaserScan
from .pointcloud import CloudConfig, cloud_to_scan, pointcloud2_xyz
from .source import ScanBudget
from .tf import _BASE_FRAMES, _frame, _lidar_mount, _StaticTf

if TYPE_CHECKING:
    from rosbags.highlevel import AnyReader


def lidar_height(static_tf: _StaticTf | None, frame: str) -> float | None:
    """The height of ``frame`` above the base frame in ``/tf_static`` (``None``: not connected)."""
    if static_tf is None:
        return None
    found = static_tf.base_to(_frame(frame))
    if found is None:
        return None
    base = found[0]
    return static_tf.lidar_height(base, _frame(frame)) if base in _BASE_FRAMES else None


def _read_clouds(
    reader: AnyReader,
    info: Any,
    name: str,
    at: tuple[str, Path],
    static_tf: _StaticTf | None,
    warnings: list[str],
    cloud: CloudConfig | None,
) -> list[LaserScan]:
    """Every PointCloud2 message of topic ``name`` as a planar scan, in bag order."""
    label, bag = at
    config = cloud or CloudConfig()
    mounts: dict[str, tuple[Pose | None, float | None]] = {}
    scans: list[LaserScan] = []
    budget = ScanBudget(label)
    for connection, t_ns, raw in _guarded(reader.messages(connections=info.connections), label, bag):
        msg = _call(label, bag, reader.deserialize, raw, connection.msgtype)
        where = f"{label}: {name} message {len(scans) + 1}"
        header = _field(msg, "header", where)
        stamp_msg = _field(header, "stamp", where)
        try:
            stamp = float(_field(stamp_msg, "sec", where)) + 1e-9 * float(_field(stamp_msg, "nanosec", where))
        except (TypeError, ValueError, OverflowError):
            raise ScanError(f"{where}: header.stamp is not a number") from None
        check_stamp("header.stamp", stamp, where=f"{where}: ", error=ScanError)
        frame = str(_field(header, "frame_id", where))
        if frame not in mounts:
            mounts[frame] = (_lidar_mount(static_tf, frame, label, warnings), lidar_height(static_tf, frame))
        T_base_lidar, height = mounts[frame]
        xyz = pointcloud2_xyz(msg, where)
        scan = cloud_to_scan(xyz, config, where, lidar_z=height, frame_id=frame,
                             stamp=stamp if stamp > 0.0 else 1e-9 * t_ns,
                             source=f"{label}:{name}#{len(scans) + 1}", T_base_lidar=T_base_lidar)
        budget.add(scan.ranges.size, where)
        scans.append(scan)
    if not scans:
        raise ScanError(f"{label}: topic {name} has no messages")
    if config.lidar_z is None and static_tf is None:
        warnings.append(f"{label}: no /tf_static: the cloud's z is taken as height above the base "
                        f"(band {config.z_min:g}..{config.z_max:g} m); set the lidar height if it is not")
    return scans
