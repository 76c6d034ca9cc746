"""3-D lidars: a point cloud cut by a height band into a planar scan for the same search.

A 3-D lidar sees the floor and the ceiling as well as the walls of a 2-D map. The band
``z_min <= z <= z_max`` (base frame) keeps the points at wall height; each kept point
gives a range ``hypot(x, y)`` and a bearing ``atan2(y, x)`` in the lidar frame, and each
of `CloudConfig.beams` bearing bins keeps its nearest point, as ROS's
``pointcloud_to_laserscan`` does. The result is a `LaserScan` like any other.

Sources: ``sensor_msgs/PointCloud2`` (`pointcloud2_xyz`: a live message or one from a
bag, read by field name, offset and datatype) and PCL ``.pcd`` files, ASCII and binary
(`read_pcd`). PCD is parsed here by a small strict reader rather than ``pypcd4`` 1.5.1
(the well-kept one on the package index): that one brings pydantic, pydantic-core and an
LZF extension into the core, returns 7 of 10 points without a word for a binary file cut
short, and fails on bad files with ``UnicodeDecodeError``, ``ValueError`` or ``TypeError``;
the limits need their own look at the header anyway. ``binary_compressed`` is refused
with the PCL command that converts it.
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass
from typing import Any, BinaryIO

import numpy as np

from .. import limits
from .._types import FloatArray
from ..errors import ConfigError, ScanError, shown
from .common import ScanRead, _make_scan
from .laserscan import LaserScan
from .source import Format, Input, ScanSource, open_input

_HEADER_BYTES = 64 * 1024
#: Bytes one value of ASCII PCD data may take at most, its separator included (PCL writes
#: at most about 25): the ASCII data read is bounded by the header's POINTS before any read.
_ASCII_VALUE_BYTES = 64
#: Bytes after the points that are only warned about; more is refused before it is read.
_TRAILING_BYTES = 4096
#: Bytes of point data read at a time.
_BLOCK_BYTES = 1 << 20
_PCD_KEYS = ("VERSION", "FIELDS", "SIZE", "TYPE", "COUNT", "WIDTH", "HEIGHT", "VIEWPOINT", "POINTS", "DATA")
_PCD_TYPES = {("F", 4): "f4", ("F", 8): "f8", ("U", 1): "u1", ("U", 2): "u2", ("U", 4): "u4", ("U", 8): "u8",
              ("I", 1): "i1", ("I", 2): "i2", ("I", 4): "i4", ("I", 8): "i8"}
#: ``sensor_msgs/PointField`` datatypes: INT8 .. FLOAT64.
_PC2_TYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}
_IDENTITY_VIEWPOINT = (0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0)
_NUMBER = re.compile(r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?|[-+]?(?:nan|inf)", re.IGNORECASE)


@dataclass(frozen=True)
class CloudConfig:
    """How a 3-D cloud becomes a planar scan.

    Attributes
    ----------
    z_min, z_max : the height band in the robot base frame [m]; points outside are the
        floor, the ceiling, or above and below the map's walls.
    lidar_z : height of the lidar origin in the base frame [m]; ``None`` takes it from
        ``/tf_static`` when a bag or the robot has it, else 0 (the cloud is in the base frame).
    beams : bearing bins over 360°; each keeps its nearest point.
    range_min, range_max : planar ranges kept [m].
    """

    z_min: float = 0.1
    z_max: float = 2.0
    lidar_z: float | None = None
    beams: int = 1440
    range_min: float = 0.05
    range_max: float = 100.0

    def __post_init__(self) -> None:
        bound = limits.LIDAR_OFFSET_M
        for name in ("z_min", "z_max", "range_min", "range_max"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ConfigError(f"{name} must be a finite number, got {shown(value)}")
        if self.lidar_z is not None and not (math.isfinite(self.lidar_z) and abs(self.lidar_z) <= bound):
            raise ConfigError(f"lidar_z must lie in [{-bound:g}, {bound:g}] m, got {shown(self.lidar_z)}")
        if not (-bound <= self.z_min < self.z_max <= bound):
            raise ConfigError(f"need -{bound:g} <= z_min < z_max <= {bound:g} m, got {self.z_min}, {self.z_max}")
        if not 0.0 <= self.range_min < self.range_max <= limits.RANGE_M:
            raise ConfigError(f"need 0 <= range_min < range_max <= {limits.RANGE_M:g} m, "
                              f"got {self.range_min}, {self.range_max}")
        if isinstance(self.beams, bool) or not isinstance(self.beams, int) or not 4 <= self.beams <= 100_000:
            raise ConfigError(f"beams must be an integer in 4..100000, got {shown(self.beams)}")


def cloud_to_scan(
    xyz: FloatArray, config: CloudConfig, where: str, *, lidar_z: float | None = None, **extra: Any
) -> LaserScan:
    """Cut an ``(n, 3)`` cloud in the lidar frame to a planar `LaserScan`.

    Parameters
    ----------
    xyz : points in the lidar frame [m]; non-finite points are dropped.
    config : the band and the bins; ``config.lidar_z`` wins over ``lidar_z``.
    where : names the cloud in messages.
    lidar_z : the lidar's height in the base frame from ``/tf_static`` (0 when neither says).
    extra : passed to the `LaserScan` (``frame_id``, ``stamp``, ``source``, ``T_base_lidar``).

    Examples
    --------
    >>> pts = np.array([[2.0, 0.0, 0.5], [2.0, 0.0, -0.5], [0.0, 1.0, 0.2], [0.0, 3.0, 0.3]])
    >>> scan = cloud_to_scan(pts, CloudConfig(z_min=0.0, z_max=1.0, beams=8), "demo")
    >>> scan.ranges.tolist()
    [inf, inf, inf, inf, 2.0, inf, 1.0, inf]
    """
    height = config.lidar_z if config.lidar_z is not None else (lidar_z or 0.0)
    pts = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
    with np.errstate(all="ignore"):
        z = pts[:, 2] + height
        r = np.hypot(pts[:, 0], pts[:, 1])
        keep = np.isfinite(pts).all(axis=1) & (z >= config.z_min) & (z <= config.z_max)
        keep &= (r >= config.range_min) & (r <= config.range_max)
    r = r[keep]
    bearing = np.arctan2(pts[keep, 1], pts[keep, 0])
    inc = 2.0 * math.pi / config.beams
    bins = np.floor((bearing + math.pi) / inc).astype(np.int64) % config.beams
    ranges = np.full(config.beams, np.inf)
    np.minimum.at(ranges, bins, r)
    return _make_scan(ranges, -math.pi, inc, config.range_min, config.range_max, where, **extra)


def _check_points(n: int, where: str) -> None:
    if n > limits.active().cloud_points:
        raise ScanError(f"{where}: {n} points in one cloud, {limits.over('cloud_points')}")


def _xyz_dtype(fields: dict[str, tuple[int, str]], itemsize: int, big_endian: bool) -> np.dtype[Any]:
    order = ">" if big_endian else "<"
    names = ("x", "y", "z")
    return np.dtype({"names": list(names), "formats": [order + fields[k][1] for k in names],
                     "offsets": [fields[k][0] for k in names], "itemsize": itemsize})


def _to_xyz(records: np.ndarray) -> FloatArray:
    with np.errstate(all="ignore"):
        return np.column_stack([records[k].astype(np.float64) for k in ("x", "y", "z")])


def _int(value: object, name: str, where: str, high: int = 2**32 - 1) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not 0 <= int(value) <= high:
        raise ScanError(f"{where}: {name} must be an integer in 0..{high}, got {shown(value)}")
    return int(value)


def pointcloud2_xyz(msg: Any, where: str) -> FloatArray:
    """The x, y, z of every point of a ``sensor_msgs/PointCloud2`` (rclpy or rosbags message).

    The fields are found by name (``x``, ``y``, ``z``, any `_PC2_TYPES` datatype, count 1);
    ``point_step``, ``row_step``, ``height``, ``width`` and the data length are checked
    against each other and the ``cloud_points`` limit before any array is made.
    """
    try:
        height, width = _int(msg.height, "height", where), _int(msg.width, "width", where)
        point_step, row_step = _int(msg.point_step, "point_step", where), _int(msg.row_step, "row_step", where)
        big_endian, raw_fields, data = bool(msg.is_bigendian), list(msg.fields), msg.data
    except (AttributeError, TypeError) as err:
        raise ScanError(f"{where}: not a sensor_msgs/PointCloud2 ({err})") from None
    n = height * width
    _check_points(n, where)
    fields: dict[str, tuple[int, str]] = {}
    for f in raw_fields[:1000]:
        name = str(getattr(f, "name", ""))
        if name in ("x", "y", "z"):
            kind = _PC2_TYPES.get(getattr(f, "datatype", -1))
            offset = _int(getattr(f, "offset", -1), f"field {name} offset", where)
            if kind is None:
                raise ScanError(f"{where}: field {name} has datatype {shown(getattr(f, 'datatype', None))}, not 1..8")
            if getattr(f, "count", 1) != 1:
                raise ScanError(f"{where}: field {name} has count {shown(getattr(f, 'count', None))}, need 1")
            if offset + np.dtype(kind).itemsize > point_step:
                raise ScanError(f"{where}: field {name} at offset {offset} does not fit point_step {point_step}")
            fields[name] = (offset, kind)
    missing = [k for k in ("x", "y", "z") if k not in fields]
    if missing:
        names = [str(getattr(f, "name", "?")) for f in raw_fields[:12]]
        raise ScanError(f"{where}: no field {missing[0]} (fields: {shown(names)})")
    if n and row_step < width * point_step:
        raise ScanError(f"{where}: row_step {row_step} is less than width {width} x point_step {point_step}")
    try:
        buf = np.frombuffer(data, dtype=np.uint8) if not isinstance(data, np.ndarray) else data.reshape(-1)
    except (TypeError, ValueError) as err:
        raise ScanError(f"{where}: data is not bytes ({err})") from None
    if buf.dtype != np.uint8:
        raise ScanError(f"{where}: data is not bytes (dtype {buf.dtype})")
    if buf.size < height * row_step:
        raise ScanError(f"{where}: data has {buf.size} bytes, height {height} x row_step {row_step} "
                        f"needs {height * row_step} (truncated?)")
    if n == 0:
        return np.zeros((0, 3))
    rows = np.ascontiguousarray(buf[: height * row_step].reshape(height, row_step)[:, : width * point_step])
    return _to_xyz(rows.reshape(-1).view(_xyz_dtype(fields, point_step, big_endian)))


# --------------------------------------------------------------------------------------
# PCD files


@dataclass(frozen=True)
class _PcdHeader:
    fields: tuple[str, ...]
    size: tuple[int, ...]
    type: tuple[str, ...]
    count: tuple[int, ...]
    points: int
    data: str
    viewpoint: tuple[float, ...]
    header_bytes: int

    @property
    def point_bytes(self) -> int:
        return sum(s * c for s, c in zip(self.size, self.count, strict=True))

    def xyz_fields(self, where: str) -> dict[str, tuple[int, str]]:
        """``name -> (byte offset in a point, numpy kind)`` of x, y and z."""
        out: dict[str, tuple[int, str]] = {}
        offset = 0
        for name, size, kind, count in zip(self.fields, self.size, self.type, self.count, strict=True):
            if name in ("x", "y", "z"):
                if count != 1:
                    raise ScanError(f"{where}: field {name} has COUNT {count}, need 1")
                out[name] = (offset, _PCD_TYPES[(kind, size)])
            offset += size * count
        missing = [k for k in ("x", "y", "z") if k not in out]
        if missing:
            raise ScanError(f"{where}: no field {missing[0]} in FIELDS {shown(list(self.fields))}")
        return out


def _header_ints(values: list[str], key: str, where: str, low: int = 1) -> tuple[int, ...]:
    try:
        out = tuple(int(v) for v in values)
    except ValueError:
        raise ScanError(f"{where}: {key} must be integers, got {shown(' '.join(values))}") from None
    if any(v < low or v > 2**40 for v in out):
        raise ScanError(f"{where}: {key} values must lie in {low}..2^40, got {shown(out)}")
    return out


def _parse_pcd_header(head: bytes, where: str) -> _PcdHeader:
    """The header up to and including the ``DATA`` line; every key checked, in PCL's order."""
    entries: dict[str, list[str]] = {}
    pos = 0
    while True:
        end = head.find(b"\n", pos)
        if end < 0:
            raise ScanError(f"{where}: no DATA line in the first {_HEADER_BYTES} bytes (not a PCD file, or truncated)")
        line = head[pos:end].decode("ascii", "replace").strip()
        pos = end + 1
        if not line or line.startswith("#"):
            continue
        key, *values = line.split()
        if key not in _PCD_KEYS:
            raise ScanError(f"{where}: unknown PCD header line {shown(line)}")
        if key in entries:
            raise ScanError(f"{where}: {key} appears twice in the header")
        entries[key] = values
        if key == "DATA":
            break
    for key in ("FIELDS", "SIZE", "TYPE", "WIDTH", "DATA"):
        if key not in entries or not entries[key]:
            raise ScanError(f"{where}: PCD header has no {key} line")
    for key in ("COUNT", "HEIGHT", "POINTS", "VIEWPOINT"):
        if key in entries and not entries[key]:
            raise ScanError(f"{where}: PCD header line {key} has no value")
    fields = tuple(entries["FIELDS"])
    size = _header_ints(entries["SIZE"], "SIZE", where)
    kinds = tuple(entries["TYPE"])
    count = _header_ints(entries.get("COUNT", ["1"] * len(fields)), "COUNT", where)
    if not len(fields) == len(size) == len(kinds) == len(count) or len(fields) > 1000:
        raise ScanError(f"{where}: FIELDS, SIZE, TYPE and COUNT have {len(fields)}, {len(size)}, "
                        f"{len(kinds)}, {len(count)} entries; need as many of each")
    for name, s, k in zip(fields, size, kinds, strict=True):
        if (k, s) not in _PCD_TYPES:
            raise ScanError(f"{where}: field {shown(name)} has TYPE {shown(k)} SIZE {s}; need F 4/8, U or I 1/2/4/8")
    width = _header_ints(entries["WIDTH"][:1], "WIDTH", where, low=0)[0]
    height = _header_ints(entries.get("HEIGHT", ["1"])[:1], "HEIGHT", where, low=0)[0]
    points = _header_ints(entries.get("POINTS", [str(width * height)])[:1], "POINTS", where, low=0)[0]
    if points != width * height:
        raise ScanError(f"{where}: POINTS {points} is not WIDTH {width} x HEIGHT {height}")
    _check_points(points, where)
    try:
        viewpoint = tuple(float(v) for v in entries.get("VIEWPOINT", [str(v) for v in _IDENTITY_VIEWPOINT]))
    except ValueError:
        raise ScanError(f"{where}: VIEWPOINT must be 7 numbers, got {shown(entries['VIEWPOINT'])}") from None
    if len(viewpoint) != 7 or not all(math.isfinite(v) for v in viewpoint):
        raise ScanError(f"{where}: VIEWPOINT must be 7 finite numbers, got {shown(viewpoint)}")
    data = entries["DATA"][0].lower()
    if data == "binary_compressed":
        raise ScanError(f"{where}: DATA binary_compressed is not read; convert it first: "
                        "pcl_convert_pcd_ascii_binary IN.pcd OUT.pcd 1")
    if data not in ("ascii", "binary"):
        raise ScanError(f"{where}: DATA must be ascii or binary, got {shown(data)}")
    return _PcdHeader(fields, size, kinds, count, points, data, viewpoint, pos)


def _check_body_size(size: int, header: _PcdHeader, where: str) -> None:
    """Refuse data after the header that is far more than its POINTS need (checked on the file's size)."""
    if header.data == "binary":
        need = header.points * header.point_bytes
        if size - need > _TRAILING_BYTES:
            raise ScanError(f"{where}: {size - need} bytes after the last point (POINTS {header.points} x "
                            f"{header.point_bytes} bytes needs {need}): not a PCD file as PCL writes it")
        return
    values = sum(header.count) * header.points
    if size > _ASCII_VALUE_BYTES * values + _TRAILING_BYTES:
        raise ScanError(f"{where}: {size} bytes of ASCII data for POINTS {header.points} x {sum(header.count)} "
                        f"values: more than {_ASCII_VALUE_BYTES} bytes a value (trailing data?)")
    if size > limits.active().text_bytes:
        raise ScanError(f"{where}: ASCII data of {size} bytes, {limits.over('text_bytes', 'bytes')}")


def _pcd_ascii(stream: BinaryIO, header: _PcdHeader, where: str) -> np.ndarray:
    """The x, y, z of ASCII data, parsed block by block: memory stays at one block and the points."""
    per_point = sum(header.count)
    need = header.points * per_point
    columns = np.cumsum((0, *header.count))[:-1]
    index = {name: int(columns[k]) for k, name in enumerate(header.fields)}
    header.xyz_fields(where)
    xyz = np.empty((header.points, 3))
    done = 0
    tail = b""
    while True:
        block = stream.read(_BLOCK_BYTES)
        data = tail + block
        cut = len(data) if not block else max(data.rfind(c) for c in (b" ", b"\n", b"\t", b"\r")) + 1
        if block and cut == 0:
            raise ScanError(f"{where}: ASCII data holds a value of more than {len(data)} bytes, not a number")
        tokens, tail = data[:cut].split(), data[cut:]
        if done + len(tokens) > need:
            raise ScanError(f"{where}: more than {need} values in the ASCII data, POINTS {header.points} x "
                            f"{per_point} per point needs {need}")
        try:
            values = np.array(tokens, dtype=np.float64)
        except ValueError:
            bad = next((t for t in tokens if not _NUMBER.fullmatch(t.decode("ascii", "replace"))), b"?")
            text = shown(bad.decode("ascii", "replace"))
            raise ScanError(f"{where}: ASCII data holds {text}, not a number") from None
        at = done + np.arange(len(values))
        point, column = np.divmod(at, per_point)
        for axis, name in enumerate(("x", "y", "z")):
            mine = column == index[name]
            xyz[point[mine], axis] = values[mine]
        done += len(values)
        if not block:
            break
    if done != need:
        raise ScanError(f"{where}: {done} values in the ASCII data, POINTS {header.points} x "
                        f"{per_point} per point needs {need} (truncated?)")
    return xyz


def _pcd_binary(stream: BinaryIO, size: int, header: _PcdHeader, where: str, warnings: list[str]) -> np.ndarray:
    """The x, y, z of binary data, read block by block of whole points."""
    need = header.points * header.point_bytes
    if size < need:
        raise ScanError(f"{where}: {size} bytes of binary data, POINTS {header.points} x "
                        f"{header.point_bytes} bytes needs {need} (truncated?)")
    if size > need:
        warnings.append(f"{where}: {size - need} bytes after the last point are ignored")
    if need == 0:
        return np.zeros((0, 3))
    dtype = _xyz_dtype(header.xyz_fields(where), header.point_bytes, big_endian=False)
    xyz = np.empty((header.points, 3))
    step = max(1, _BLOCK_BYTES // header.point_bytes)
    for first in range(0, header.points, step):
        count = min(step, header.points - first)
        block = stream.read(count * header.point_bytes)
        if len(block) < count * header.point_bytes:
            raise ScanError(f"{where}: binary data ends at point {first + len(block) // header.point_bytes} of "
                            f"{header.points} (truncated?)")
        xyz[first : first + count] = _to_xyz(np.frombuffer(block, dtype=dtype, count=count))
    return xyz


def _read_pcd(inp: Input, cloud: CloudConfig | None = None) -> ScanRead:
    """The PCD reader of the `read_scans` registry (see `read_pcd`)."""
    config = cloud or CloudConfig()
    where = inp.label
    warnings: list[str] = []
    with inp.open_binary() as stream:
        try:  # the header first: it and the file's size say how much to read, before reading it
            header = _parse_pcd_header(stream.read(_HEADER_BYTES), where)
            size = stream.seek(0, os.SEEK_END) - header.header_bytes
            _check_body_size(size, header, where)
            stream.seek(header.header_bytes)
            if header.data == "binary":
                xyz = _pcd_binary(stream, size, header, where, warnings)
            else:
                xyz = _pcd_ascii(stream, header, where)
        except OSError as err:
            raise ScanError(f"{where}: cannot read ({err.strerror or err})") from err
    if header.viewpoint != _IDENTITY_VIEWPOINT:
        warnings.append(f"{where}: VIEWPOINT {shown(header.viewpoint)} is ignored; the points are taken "
                        "as in the lidar frame")
    scan = cloud_to_scan(xyz, config, where, frame_id="pcd", source=f"{where}#1")
    return ScanRead((scan,), tuple(warnings), Format.PCD, where)


def read_pcd(source: ScanSource, cloud: CloudConfig | None = None) -> ScanRead:
    """Read a PCL ``.pcd`` file (``DATA ascii`` or ``binary``) as one planar scan.

    Parameters
    ----------
    source : a path or an `Upload`.
    cloud : the height band and bins (`CloudConfig`; defaults when ``None``). The points
        are taken as in the lidar frame (a PCD file does not say the mount: pass
        ``T_base_lidar`` to the search, or ``--lidar-pose``).

    Raises
    ------
    ScanError
        On a header that is not PCL's (a missing, repeated or unknown key, FIELDS/SIZE/
        TYPE/COUNT of unequal length, a type PCL does not write, POINTS that is not
        WIDTH x HEIGHT), no x, y or z field, data shorter than the header says, a value
        that is not a number, ``binary_compressed`` data, or the ``cloud_points``,
        ``file_bytes`` or ``text_bytes`` limits (checked on the header, before reading).
    """
    return _read_pcd(open_input(source), cloud)
