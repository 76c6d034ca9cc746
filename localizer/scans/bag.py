"""ROS 1 ``.bag`` files and ROS 2 bags (a folder, or one ``.db3``/``.mcap``) through ``rosbags``.

`read_bag` reads the ``sensor_msgs/LaserScan`` messages of one topic, with ``T_base_lidar``
from ``/tf_static`` (see `localizer.scans.tf`) and ``odom_pose`` from ``nav_msgs/Odometry``
or ``/tf`` (see `localizer.scans.odom`); `list_scan_topics` lists the LaserScan
topics, for a topic picker. An upload is read from a temporary copy, removed afterwards.
"""

from __future__ import annotations

import contextlib
import math
import os
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path, PurePath
from typing import TYPE_CHECKING, Any

import numpy as np
import yaml

from .. import limits
from .._yaml import Refused, TooManyNodes, load_document
from ..errors import ScanError, shown
from ..geometry import Pose
from .bagcheck import refuse_compressed
from .bagio import _call, _field, _guarded, _number, _open_bag, header_stamp
from .cloudbag import _read_clouds
from .common import ScanRead, _count_mismatch, _make_scan
from .laserscan import LaserScan
from .odom import MapPoses, attach_odometry, map_poses, read_odometry
from .pointcloud import CloudConfig
from .source import Format, Input, ScanBudget, ScanSource, _check_file, _check_size, open_input
from .tf import _lidar_mount, _read_static_tf

if TYPE_CHECKING:
    from rosbags.highlevel import AnyReader

_LASERSCAN_TYPE = "sensor_msgs/msg/LaserScan"
_CLOUD_TYPE = "sensor_msgs/msg/PointCloud2"
_BAG_FORMATS = {".bag": Format.BAG1, ".db3": Format.DB3, ".mcap": Format.MCAP}
_LOOKS_LIKE = {Format.CARMEN: "a CARMEN log", Format.ECHO: "a YAML echo dump"}


def read_bag(source: ScanSource, topic: str | None = None, cloud: CloudConfig | None = None) -> ScanRead:
    """Read the ``sensor_msgs/LaserScan`` messages of a ROS 1 or ROS 2 bag.

    Parameters
    ----------
    source : str, path-like or Upload
        A ROS 1 ``.bag`` file; a ROS 2 bag folder, its ``metadata.yaml``, or a ``.db3`` or
        ``.mcap`` file (its folder is read when it has a ``metadata.yaml``, else the file
        alone). An upload must be a ``.bag``, ``.db3`` or ``.mcap`` file.
    topic : str, optional
        The topic to read (a missing leading ``/`` is tolerated). Without it the bag must
        have exactly one LaserScan topic, or none and one ``sensor_msgs/PointCloud2`` topic.
    cloud : CloudConfig, optional
        For a PointCloud2 topic: the height band that cuts each cloud to a planar scan
        (`localizer.scans.pointcloud`); the lidar's height comes from ``/tf_static``.

    Returns
    -------
    ScanRead
        The scans in bag order. ``stamp`` is ``header.stamp`` (the record time when that
        is zero). Its format is `Format.BAG_DIR` when a folder was read, else that of the
        file.

    Raises
    ------
    ScanError
        If the bag cannot be opened or read (truncated, corrupt, unindexed), the topic is
        missing or not a LaserScan, no topic was named and there are several, the topic has
        no messages, or a message has a bad field.

    Notes
    -----
    When the bag has ``/tf_static`` (``tf2_msgs/TFMessage``), ``T_base_lidar`` (the lidar
    pose in the base frame: to ``base`` from ``header.frame_id``) is found by chaining
    the static transforms from ``base_link`` (else ``base_footprint``, else the root of
    the lidar's tree) to the scan frame and projecting each onto the plane (x, y, yaw);
    a warning is returned when a transform on the chain is tilted by more than 0.05 rad
    (the projection then only approximates the mounting, and an upside-down lidar mirrors
    the beams). Without a path between the two frames ``T_base_lidar`` is ``None``, with a
    warning. A ``len(ranges)`` that differs by more than one beam from what ``angle_max``
    implies gives a warning too (the ranges are trusted).
    """
    return _read_bag(open_input(source), topic)


def read_map_poses(source: ScanSource, stamps: Sequence[float]) -> MapPoses | None:
    """The base's pose on the map at each of ``stamps`` as the bag recorded it (``/tf`` map → base,
    else ``/amcl_pose``), or ``None`` when it has neither (`localizer.scans.odom.map_poses`).
    """
    inp = open_input(source)
    with _bag_at(inp) as bag, _open_bag(bag, inp.label) as reader:
        return map_poses(reader, _call(inp.label, bag, getattr, reader, "topics"), inp.label, bag, stamps)


def list_scan_topics(source: ScanSource) -> list[str]:
    """List the ``sensor_msgs/LaserScan`` topics of a scan file, for a topic picker.

    Parameters
    ----------
    source : str, path-like or Upload
        Any file `read_scans` accepts.

    Returns
    -------
    list of str
        Sorted topic names; empty for formats without topics (CARMEN, YAML echo) and for
        an uploaded ``metadata.yaml`` (no bag beside it).

    Raises
    ------
    ScanError
        If the file cannot be read or its format is unknown.
    """
    inp = open_input(source)
    fmt = inp.format
    if fmt.bag_suffix is None and not (fmt is Format.BAG_DIR and inp.path is not None):
        return []
    with _bag_at(inp) as bag, _open_bag(bag, inp.label) as reader:
        return _scan_topics(_call(inp.label, bag, getattr, reader, "topics"))


def _read_bag(inp: Input, topic: str | None = None, cloud: CloudConfig | None = None) -> ScanRead:
    """The bag reader of the `read_scans` registry (see `read_bag`)."""
    warnings: list[str] = []
    with _bag_at(inp) as bag:
        scans = _read_bag_at(bag, topic, inp.label, warnings, cloud)
        fmt = Format.BAG_DIR if bag.is_dir() else _BAG_FORMATS[bag.suffix]
    return ScanRead(tuple(scans), tuple(warnings), fmt, inp.label)


@contextlib.contextmanager
def _bag_at(inp: Input) -> Iterator[Path]:
    """The path to hand to ``AnyReader``: resolved on disk, or an upload's temporary copy."""
    if inp.path is not None:
        yield _resolve_bag(inp.path, inp)
        return
    fmt = inp.format
    if fmt is Format.BAG_DIR:
        raise ScanError(f"{inp.label}: a metadata.yaml alone is not a bag; upload the .db3 or .mcap")
    if fmt.bag_suffix is None:
        raise ScanError(f"{inp.label}: not a ROS bag (the content looks like {_LOOKS_LIKE[fmt]})")
    with inp.on_disk() as path:
        yield path


def _resolve_bag(path: Path, inp: Input) -> Path:
    """The path to hand to ``AnyReader`` for a bag file, bag folder or ``metadata.yaml``.

    The content is sniffed (through ``inp.format``) only for a file that is neither a
    ``metadata.yaml`` nor a storage file beside one.
    """
    label = inp.label
    if inp.is_dir:
        return _resolve_dir(path, label)
    if path.name == "metadata.yaml":
        return _resolve_dir(path.parent, label)
    if path.suffix in (".db3", ".mcap") and (path.parent / "metadata.yaml").is_file():
        return _resolve_dir(path.parent, label)
    fmt = inp.format
    suffix = fmt.bag_suffix
    if suffix is None:
        what = _LOOKS_LIKE.get(fmt, "bag metadata")
        raise ScanError(f"{label}: not a ROS bag (the content looks like {what})")
    if path.suffix != suffix:
        raise ScanError(
            f"{label}: looks like a {suffix} bag; rename it to end in "
            f"{suffix} (rosbags picks the reader by suffix)"
        )
    return path


def _resolve_dir(path: Path, label: str) -> Path:
    """A ROS 2 bag folder (with ``metadata.yaml``), or its one storage file (without)."""
    if (path / "metadata.yaml").is_file():
        _check_size(sum(f.stat().st_size for f in path.iterdir() if f.is_file()), label, "bag")
        _check_metadata(path / "metadata.yaml", label)
        return path
    storage = sorted(f for f in path.iterdir() if f.suffix in (".db3", ".mcap"))
    if len(storage) == 1:
        _check_file(storage[0], str(storage[0]))
        return storage[0]
    raise ScanError(f"{label}: folder is not a ROS 2 bag (no metadata.yaml)")


def _scan_topics(topics: Mapping[str, Any], types: tuple[str, ...] = (_LASERSCAN_TYPE, _CLOUD_TYPE)) -> list[str]:
    """Sorted names of the LaserScan (and PointCloud2) topics."""
    return sorted(name for name, info in topics.items() if info.msgtype in types)


def _pick_topic(topics: Mapping[str, Any], topic: str | None, label: str) -> str:
    """The LaserScan (or PointCloud2) topic to read, by name or as the only one."""
    scan_topics = _scan_topics(topics)
    listed = ", ".join(scan_topics) or "none"
    if topic is None:
        lasers, clouds = _scan_topics(topics, (_LASERSCAN_TYPE,)), _scan_topics(topics, (_CLOUD_TYPE,))
        if len(lasers) == 1 or (not lasers and len(clouds) == 1):
            return (lasers or clouds)[0]
        if not scan_topics:
            others = ", ".join(f"{n} [{i.msgtype}]" for n, i in sorted(topics.items()))
            raise ScanError(f"{label}: no {_LASERSCAN_TYPE} topic (topics: {others or 'none'})")
        raise ScanError(
            f"{label}: {len(scan_topics)} LaserScan topics ({listed}); name the one to read"
        )
    for name in (topic, "/" + topic.lstrip("/"), topic.lstrip("/")):
        if name in topics:
            if topics[name].msgtype not in (_LASERSCAN_TYPE, _CLOUD_TYPE):
                raise ScanError(
                    f"{label}: topic {name} is {topics[name].msgtype}, not {_LASERSCAN_TYPE} or {_CLOUD_TYPE}"
                )
            return name
    raise ScanError(f"{label}: no topic {topic} in the bag (LaserScan topics: {listed})")


def _read_bag_at(
    bag: Path, topic: str | None, label: str, warnings: list[str], cloud: CloudConfig | None = None
) -> list[LaserScan]:
    """Read the LaserScan messages of the resolved bag at ``bag``, appending to ``warnings``."""
    with _open_bag(bag, label) as reader:
        topics = _call(label, bag, getattr, reader, "topics")
        name = _pick_topic(topics, topic, label)
        static_tf = _read_static_tf(reader, topics, label, bag)
        if topics[name].msgtype == _CLOUD_TYPE:
            clouds = _read_clouds(reader, topics[name], name, (label, bag), static_tf, warnings, cloud)
            return _with_odometry(clouds, reader, topics, label, bag, warnings)
        T_cache: dict[str, Pose | None] = {}
        scans: list[LaserScan] = []
        mismatched = 0
        budget = ScanBudget(label)
        messages = _guarded(reader.messages(connections=topics[name].connections), label, bag)
        for connection, t_ns, raw in messages:
            msg = _call(label, bag, reader.deserialize, raw, connection.msgtype)
            where = f"{label}: {name} message {len(scans) + 1}"
            header = _field(msg, "header", where)
            stamp = header_stamp(header, t_ns, where)
            frame = str(_field(header, "frame_id", where))
            ranges = _ranges(_field(msg, "ranges", where), where)
            budget.add(ranges.size, where)
            angle_min = _number(msg, "angle_min", where)
            angle_max = _number(msg, "angle_max", where)
            increment = _number(msg, "angle_increment", where)
            if not math.isfinite(angle_max):
                raise ScanError(f"{where}: angle_max is {angle_max}")
            if math.isfinite(angle_min) and math.isfinite(increment) and increment != 0.0:
                mismatched += _count_mismatch(ranges.size, angle_min, angle_max, increment)
            if frame not in T_cache:
                T_cache[frame] = _lidar_mount(static_tf, frame, label, warnings)
            scans.append(
                _make_scan(
                    ranges,
                    angle_min,
                    increment,
                    _number(msg, "range_min", where),
                    _number(msg, "range_max", where),
                    where,
                    frame_id=frame,
                    stamp=stamp,
                    source=f"{label}:{name}#{len(scans) + 1}",
                    T_base_lidar=T_cache[frame],
                )
            )
        if not scans:
            raise ScanError(f"{label}: topic {name} has no messages")
        scans = _with_odometry(scans, reader, topics, label, bag, warnings)
    if mismatched:
        warnings.append(
            f"{label}: {mismatched} {name} messages have a ranges length that does not match "
            "angle_min/angle_max/angle_increment; using len(ranges)"
        )
    return scans


def _with_odometry(scans: list[LaserScan], reader: AnyReader, topics: Mapping[str, Any], label: str, bag: Path,
                   warnings: list[str]) -> list[LaserScan]:
    """``scans`` with the bag's odometry (`localizer.scans.odom`), when it has any."""
    track = read_odometry(reader, topics, label, bag)
    if track is None:
        return scans
    scans, missing = attach_odometry(scans, track, label)
    if missing:
        warnings.append(missing)
    return scans


def _check_metadata(path: Path, label: str) -> None:
    """Refuse a ``metadata.yaml`` that ``rosbags`` should not parse: too large, aliases, too many values."""
    active = limits.active()
    try:
        if path.stat().st_size > active.record_bytes:
            raise ScanError(f"{label}: metadata.yaml is larger than {active.record_bytes} bytes, "
                            f"{limits.over('record_bytes', 'bytes')}")
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise ScanError(f"{label}: cannot read metadata.yaml ({getattr(err, 'strerror', None) or err})") from err
    try:
        doc = load_document(text, active.yaml_nodes)
    except yaml.YAMLError as err:
        first = str(err).splitlines()[0] if str(err) else "syntax error"
        raise ScanError(f"{label}: metadata.yaml is not valid YAML ({first})") from err
    except (Refused, TooManyNodes) as err:
        raise ScanError(f"{label}: metadata.yaml is not a plain bag description ({err})") from err
    refuse_compressed(doc, label)
    _check_storage_files(doc, path.parent)


def _check_storage_files(doc: object, folder: Path) -> None:
    """Refuse a storage file that ``metadata.yaml`` names and that is there but is no regular file (a FIFO)."""
    info = doc.get("rosbag2_bagfile_information") if isinstance(doc, dict) else None
    names = info.get("relative_file_paths") if isinstance(info, dict) else None
    for name in names[:1000] if isinstance(names, list) else ():
        path = folder / PurePath(str(name)).name  # where rosbags looks for it
        if os.path.lexists(path):
            _check_file(path, str(path))


def _ranges(value: object, where: str) -> np.ndarray:
    """The ``ranges`` field as a 1-D float64 array."""
    try:
        with np.errstate(all="ignore"):
            ranges = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        raise ScanError(f"{where}: ranges is not a list of numbers: {shown(value)}") from None
    if ranges.ndim != 1:
        raise ScanError(f"{where}: ranges is not a list of numbers (shape {ranges.shape})")
    return ranges
