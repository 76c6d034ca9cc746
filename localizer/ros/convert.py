"""ROS 2 messages to globloc's types and back, without importing rclpy.

The functions read messages by attribute, so that they take an rclpy message, a
``rosbags`` one or a test's stand-in alike:

* `grid_from_message`: ``nav_msgs/OccupancyGrid`` → the same `OccupancyMap` that
  `localizer.maps.load_map` gives for the file map_server published it from: -1 unknown,
  0..100 occupancy, the origin pose with its yaw, rows flipped to image order (the
  message's row 0 is the bottom of the map, the image's the top).
* `scan_from_message`: ``sensor_msgs/LaserScan`` → `LaserScan`, checked as the file
  readers check theirs.
* `pose_message_values`: a candidate → the fields of the
  ``geometry_msgs/PoseWithCovarianceStamped`` for ``/initialpose``, through the same
  `localizer.export.candidate_pose_yaml` that the file export writes; `fill_message`
  copies them into a message, refusing any key the message does not have.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import yaml

from .. import limits
from .._validate import check_coordinate, check_resolution, check_stamp
from ..errors import RosError, ScanError, shown
from ..export import candidate_pose_yaml
from ..geometry import quaternion_to_yaw
from ..hypotheses import Candidate
from ..maps import OccupancyMap
from ..scans.common import _make_scan
from ..scans.laserscan import LaserScan

_MAX_FRAME_ID = 1024
_TILT_RAD = 1e-3


def _get(msg: object, path: str, where: str) -> Any:
    """``msg.a.b.c`` for ``path = "a.b.c"``, as a `RosError` naming the field when missing."""
    value = msg
    for name in path.split("."):
        try:
            value = getattr(value, name)
        except AttributeError:
            raise RosError(f"{where}: message has no field {path}") from None
    return value


def _number(msg: object, path: str, where: str) -> float:
    value = _get(msg, path, where)
    if isinstance(value, bool):
        raise RosError(f"{where}: {path} is not a number: {shown(value)}")
    try:
        out = float(value)
    except (TypeError, ValueError, OverflowError):
        raise RosError(f"{where}: {path} is not a number: {shown(value)}") from None
    return out


def _frame_id(msg: object, where: str) -> str:
    frame = _get(msg, "header.frame_id", where)
    if not isinstance(frame, str):
        raise RosError(f"{where}: header.frame_id is not text: {shown(frame)}")
    if len(frame) > _MAX_FRAME_ID:
        raise RosError(f"{where}: header.frame_id of {len(frame)} characters, more than {_MAX_FRAME_ID}")
    return frame


def stamp_seconds(msg: object, where: str) -> float:
    """``header.stamp`` in seconds, checked (`localizer.limits.TIME_S`)."""
    stamp = _number(msg, "header.stamp.sec", where) + 1e-9 * _number(msg, "header.stamp.nanosec", where)
    check_stamp("header.stamp", stamp, where=f"{where}: ", error=RosError)
    return stamp


def grid_from_message(msg: Any, where: str = "/map") -> OccupancyMap:
    """A ``nav_msgs/OccupancyGrid`` as an `OccupancyMap` (see the module docstring).

    Raises
    ------
    RosError
        On a size over the ``cells`` limit (checked before any array is made), data whose
        length is not width x height, cell values outside -1..100, a resolution or origin
        out of bounds (as for a map YAML), a non-finite or zero origin quaternion, or an
        origin tilted out of the plane.
    """
    width = _get(msg, "info.width", where)
    height = _get(msg, "info.height", where)
    for name, value in (("info.width", width), ("info.height", height)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
            raise RosError(f"{where}: {name} must be a count, got {shown(value)}")
    width, height = int(width), int(height)
    if width == 0 or height == 0:
        raise RosError(f"{where}: empty map ({width} x {height} cells)")
    if width * height > limits.active().cells:
        raise RosError(f"{where}: map of {width} x {height} cells, {limits.over('cells')}")
    resolution = _number(msg, "info.resolution", where)
    check_resolution("info.resolution", resolution, where=f"{where}: ", error=RosError)
    ox, oy = _number(msg, "info.origin.position.x", where), _number(msg, "info.origin.position.y", where)
    for name, v in (("info.origin.position.x", ox), ("info.origin.position.y", oy)):
        check_coordinate(name, v, where=f"{where}: ", error=RosError)
    q = [_number(msg, f"info.origin.orientation.{c}", where) for c in "xyzw"]
    norm = math.sqrt(sum(v * v for v in q)) if all(math.isfinite(v) for v in q) else math.nan
    if not math.isfinite(norm) or norm == 0.0:
        raise RosError(f"{where}: info.origin.orientation is not a rotation: {shown(q)}")
    qx, qy, qz, qw = (v / norm for v in q)
    if qx * qx + qy * qy > _TILT_RAD**2:
        raise RosError(f"{where}: info.origin.orientation tilts the map out of the plane: {shown(q)}")
    data = _get(msg, "data", where)
    try:
        n = len(data)
    except TypeError:
        raise RosError(f"{where}: data is not a list of cells: {shown(data)}") from None
    if n != width * height:
        raise RosError(f"{where}: data has {n} cells, info says {width} x {height} = {width * height}")
    try:
        cells = np.asarray(data, dtype=np.int64) if not isinstance(data, (bytes, bytearray)) else \
            np.frombuffer(data, dtype=np.int8).astype(np.int64)
    except (TypeError, ValueError, OverflowError):
        raise RosError(f"{where}: data is not a list of integers") from None
    if cells.shape != (n,):
        raise RosError(f"{where}: data is not a flat list of cells (shape {cells.shape})")
    bad = (cells < -1) | (cells > 100)
    if bad.any():
        raise RosError(f"{where}: {int(bad.sum())} cells outside -1..100 (first {int(cells[bad][0])})")
    grid = np.flipud(cells.astype(np.int8).reshape(height, width)).copy()
    scale = bool(((grid > 0) & (grid < 100)).any())
    return OccupancyMap(grid, resolution, (ox, oy, quaternion_to_yaw(qx, qy, qz, qw)),
                        mode="scale" if scale else "trinary", source=where, frame_id=_frame_id(msg, where) or "map")


def scan_from_message(msg: Any, where: str = "/scan") -> LaserScan:
    """A ``sensor_msgs/LaserScan`` as a `LaserScan` (`ScanError` / `RosError` on a bad field)."""
    raw = _get(msg, "ranges", where)
    try:
        n = len(raw)
    except TypeError:
        raise RosError(f"{where}: ranges is not a list of numbers: {shown(raw)}") from None
    if n > limits.active().beams:
        raise ScanError(f"{where}: {n} beams in one scan, {limits.over('beams')}")
    try:
        with np.errstate(all="ignore"):
            ranges = np.asarray(raw, dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        raise RosError(f"{where}: ranges is not a list of numbers") from None
    if ranges.shape != (n,):
        raise RosError(f"{where}: ranges is not a flat list (shape {ranges.shape})")
    return _make_scan(ranges, _number(msg, "angle_min", where), _number(msg, "angle_increment", where),
                      _number(msg, "range_min", where), _number(msg, "range_max", where), where,
                      frame_id=_frame_id(msg, where), stamp=stamp_seconds(msg, where), source=where)


def pose_message_values(candidate: Candidate, frame_id: str, stamp: tuple[int, int]) -> dict[str, Any]:
    """The fields of the ``/initialpose`` message for ``candidate``, as nested dicts.

    They are `localizer.export.candidate_pose_yaml` read back, so the message sent
    equals the exported file, field for field. Raises `ExportError` when the candidate
    has no valid covariance.
    """
    values: dict[str, Any] = yaml.safe_load(candidate_pose_yaml(candidate, "the selected candidate", frame_id, stamp))
    return values


def fill_message(msg: Any, values: dict[str, Any], where: str = "message") -> Any:
    """Copy nested ``values`` into ``msg`` field by field, as ``ros2 topic pub`` does; returns ``msg``.

    Raises `RosError` on a key that is not a field of the message (a typo must not be
    dropped silently).
    """
    fields = msg.get_fields_and_field_types()
    for key, value in values.items():
        if key not in fields:
            raise RosError(f"{where}: {type(msg).__name__} has no field {key!r}")
        if isinstance(value, dict):
            fill_message(getattr(msg, key), value, f"{where}.{key}")
        else:
            setattr(msg, key, value)
    return msg
