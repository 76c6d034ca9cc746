"""Readers that turn scan files into lists of `LaserScan`.

One ``read_<format>`` per format, plus the dispatchers `read_scans` (a path) and
`read_scans_bytes` (a GUI upload) that detect the format from the content first and the
file name second:

- ``ros2 topic echo /scan`` / ``rostopic echo /scan`` YAML dumps: `read_echo_yaml`;
- CARMEN logs (``FLASER``, ``ROBOTLASER1``), plain or gzip: `read_carmen`;
- ROS 1 ``.bag`` files and ROS 2 bags (a folder with ``metadata.yaml``, or one
  ``.db3``/``.mcap`` file) through ``rosbags``: `read_bag`, `list_scan_topics`.

Every problem with the input is raised as `ScanError` with a one-line message that names
the file (and the line, document or message) and the bad value. Doubtful but usable input
(a ``len(ranges)`` that does not match ``angle_max``, a tilted lidar in ``/tf_static``, some
scans without a valid beam) gives one `UserWarning` per file instead.
"""

from __future__ import annotations

import contextlib
import functools
import gzip
import io
import math
import re
import tempfile
import warnings
import zlib
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, BinaryIO, TypeVar

import numpy as np
import yaml

from .errors import ScanError
from .geometry import Pose, compose, invert, quaternion_to_yaw, wrap_angle
from .scans import LaserScan

if TYPE_CHECKING:
    import os

    from rosbags.highlevel import AnyReader
    from rosbags.typesys.store import Typestore

__all__ = [
    "MAX_BEAMS",
    "MAX_FILE_BYTES",
    "list_scan_topics",
    "list_scan_topics_bytes",
    "read_bag",
    "read_carmen",
    "read_echo_yaml",
    "read_scans",
    "read_scans_bytes",
]

MAX_FILE_BYTES = 2 * 1024**3
"""Largest scan file (or bag folder, or decompressed gzip stream) accepted, in bytes."""

MAX_BEAMS = 1_000_000
"""Most beams accepted in one scan."""

_LASERSCAN_TYPE = "sensor_msgs/msg/LaserScan"
_TF_TYPES = ("tf2_msgs/msg/TFMessage", "tf/msg/tfMessage")
_BASE_FRAMES = ("base_link", "base_footprint")

_GZIP_MAGIC = b"\x1f\x8b"
_BAG1_MAGIC = b"#ROSBAG V2.0"
_SQLITE_MAGIC = b"SQLite format 3\x00"
_MCAP_MAGIC = b"\x89MCAP0\r\n"
_SNIFF_BYTES = 64 * 1024
_BAG_SUFFIX = {"bag1": ".bag", "db3": ".db3", "mcap": ".mcap"}

_CARMEN_LINE = re.compile(
    rb"^(?:FLASER|RLASER|ROBOTLASER\d|RAWLASER\d|ODOM|PARAM|NEFF|SYNC|TRUEPOS|LASER\d)[ \t]",
    re.MULTILINE,
)
_ECHO_KEY = re.compile(
    rb"^(?:header|angle_min|angle_max|angle_increment|range_max|ranges)[ \t]*:", re.MULTILINE
)
_DOC_SEPARATOR = re.compile(r"^(?:---|\.\.\.)[ \t]*\r?$", re.MULTILINE)
_YAML_LOADER: Any = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
_LASERSCAN_KEYS = frozenset(
    {
        "header",
        "angle_min",
        "angle_max",
        "angle_increment",
        "time_increment",
        "scan_time",
        "range_min",
        "range_max",
        "ranges",
        "intensities",
    }
)

_CARMEN_RANGE_MIN = math.nextafter(0.0, 1.0)
"""Smallest positive float: with ``valid`` testing ``r >= range_min`` it keeps every r > 0."""

_FRONTLASER_PARAMS = {
    b"robot_frontlaser_offset": 0,
    b"robot_frontlaser_side_offset": 1,
    b"robot_frontlaser_angular_offset": 2,
}

_COUNT_TOLERANCE = 1.5
"""Beams by which ``len(ranges)`` may differ from ``(angle_max - angle_min) / inc + 1``."""

_TILT_WARN_RAD = 0.05

_T = TypeVar("_T")


# --------------------------------------------------------------------------------------
# Public API


def read_scans(path: str | os.PathLike[str], topic: str | None = None) -> list[LaserScan]:
    """Read every scan in a file or bag folder, detecting the format.

    Parameters
    ----------
    path : str or path-like
        A ROS 1 ``.bag``, a ROS 2 bag folder (or its ``metadata.yaml``, ``.db3`` or
        ``.mcap``), a CARMEN log (plain or gzip) or a ``ros2 topic echo`` YAML dump.
    topic : str, optional
        The ``sensor_msgs/LaserScan`` topic to read from a bag. Not needed when the bag
        has one; ignored by the other formats.

    Returns
    -------
    list of LaserScan
        In file order.

    Raises
    ------
    ScanError
        If the format is unknown, the file is empty, truncated, corrupt or too large, or
        no scan in it has a single valid range.

    Notes
    -----
    The format comes from the content (gzip, ROS 1 bag, SQLite and MCAP magic bytes;
    CARMEN message keywords or LaserScan keys in the first 64 KiB of text), then from the
    suffix (``.bag``, ``.db3``, ``.mcap``, ``.log``/``.clf``/``.gz``, ``.yaml``/``.yml``).
    When some but not all scans have no valid range a `UserWarning` says how many.
    """
    p = Path(path)
    label = str(path)
    if p.is_dir():
        return _require_valid(_read_bag_at(p, topic, label), label)
    _check_file(p, label)
    kind = _sniff(_read_head(p, label), p.name, label)
    if kind in _BAG_SUFFIX or kind == "bagdir":
        scans = _read_bag_at(p, topic, label)
    elif kind == "carmen":
        with _open_binary(p, label) as raw:
            scans = _read_carmen_stream(raw, label)
    else:
        with _open_binary(p, label) as raw:
            scans = _read_echo_text(_decode_text(_read_payload(raw, label), label), label)
    return _require_valid(scans, label)


def read_scans_bytes(name: str, content: bytes, topic: str | None = None) -> list[LaserScan]:
    """Read the scans of an uploaded file, as `read_scans` reads a path.

    Parameters
    ----------
    name : str
        The original file name (used to guess the format when the content does not
        tell, and to name the file in messages).
    content : bytes
        The file's bytes. A ROS 2 bag must be one ``.db3`` or ``.mcap`` file.
    topic : str, optional
        As in `read_scans`.

    Returns
    -------
    list of LaserScan

    Raises
    ------
    ScanError
        As `read_scans`.

    Notes
    -----
    Bags are written to a temporary folder (removed before returning) because
    ``rosbags`` reads files only; text formats are parsed in memory.
    """
    label = name or "upload"
    kind = _sniff_bytes(content, label)
    if kind == "bagdir":
        raise ScanError(f"{label}: a metadata.yaml alone is not a bag; upload the .db3 or .mcap")
    if kind in _BAG_SUFFIX:
        with _bag_upload(label, content, kind) as bag:
            scans = _read_bag_at(bag, topic, label)
    elif kind == "carmen":
        scans = _read_carmen_stream(io.BytesIO(content), label)
    else:
        text = _decode_text(_read_payload(io.BytesIO(content), label), label)
        scans = _read_echo_text(text, label)
    return _require_valid(scans, label)


def read_echo_yaml(path: str | os.PathLike[str]) -> list[LaserScan]:
    """Read a ``ros2 topic echo`` or ``rostopic echo`` dump of ``sensor_msgs/LaserScan``.

    Parameters
    ----------
    path : str or path-like
        Text with one or many YAML documents separated by ``---`` lines (gzip accepted).

    Returns
    -------
    list of LaserScan
        One per LaserScan document, in file order.

    Raises
    ------
    ScanError
        If the file is empty or not YAML, holds no LaserScan document, a LaserScan
        document lacks a field or has a bad value, or the last document was cut short.

    Notes
    -----
    Accepted: ROS 2 stamps (``sec``/``nanosec``) and ROS 1 stamps (``secs``/``nsecs``);
    ``ranges`` as a block or flow list; ``.inf``/``-.inf``/``.nan`` (ROS 2) and
    ``inf``/``nan`` (ROS 1) values; no ``intensities``. Documents without ``ranges`` (other
    messages, stray text) are skipped when LaserScan documents exist. ``ranges`` ending in
    ``'...'`` (``ros2 topic echo`` without ``--full-length`` prints only 128 values) is an
    error. When ``len(ranges)`` differs from ``(angle_max - angle_min) / angle_increment + 1``
    by more than one beam, the ranges are trusted and a warning is given; in a last document
    that is not closed by ``---`` the mismatch means the file was cut, and is an error.
    """
    p = Path(path)
    label = str(path)
    _check_file(p, label)
    with _open_binary(p, label) as raw:
        return _read_echo_text(_decode_text(_read_payload(raw, label), label), label)


def read_carmen(path: str | os.PathLike[str]) -> list[LaserScan]:
    """Read the ``FLASER`` and ``ROBOTLASER1`` lines of a CARMEN log (plain or gzip).

    Parameters
    ----------
    path : str or path-like
        The log. Gzip is detected by its magic bytes, not the file name.

    Returns
    -------
    list of LaserScan
        One per laser line, in file order, with ``reference_pose`` set.

    Raises
    ------
    ScanError
        If the file is empty, truncated (plain or gzip), has no laser line, or a laser
        line has the wrong number of fields or a non-numeric field (the message gives the
        line number); other line types (``ODOM``, ``NEFF``, ``PARAM``, comments) are not
        checked.

    Notes
    -----
    ``FLASER n r_1..r_n x y theta odom_x odom_y odom_theta ipc_ts host logger_ts``: a 180°
    fan from -90° counter-clockwise; odd n has both end beams (increment 180°/(n-1)), even
    n is CARMEN style (-90° + i·180°/n, the last beam at 90° - 180°/n).
    ``reference_pose = (x, y, theta)``; ``T_base_lidar`` comes from the
    ``PARAM robot_frontlaser_offset`` (and ``_side_offset``, ``_angular_offset``) lines when
    the log has any, else it is ``None``.

    ``ROBOTLASER1 type start fov res maxrange accuracy remission_mode n r_1..r_n k rem_1..rem_k
    laser_x laser_y laser_theta robot_x robot_y robot_theta tv rv fwd side turn_axis ipc_ts
    host logger_ts``: beam i at ``start + i·res`` (``fov`` is ignored: the logs write n·res);
    ``reference_pose`` = robot pose, ``T_base_lidar = invert(robot) ∘ laser``.

    ``range_min`` keeps every reading r > 0 (zeros are dropped). ``range_max`` comes from
    the *saturation rule*, applied to all beams of one line type in the file: let M be the
    largest finite reading. If M occurs on at least 2 beams and on at least as many beams
    as all readings in [0.9·M, M) together, M is the sensor's no-return value (81.91,
    81.83, 50.0, ...) and ``range_max`` is the float just below M, so `LaserScan.valid`
    drops those beams; otherwise ``range_max = M`` and every reading is kept. For
    ``ROBOTLASER1`` ``range_max`` is also capped at the line's declared ``maxrange`` when
    that is positive. The stamp is ``logger_ts`` (``ipc_ts`` when that is not a number).
    """
    p = Path(path)
    label = str(path)
    _check_file(p, label)
    with _open_binary(p, label) as raw:
        return _read_carmen_stream(raw, label)


def read_bag(path: str | os.PathLike[str], topic: str | None = None) -> list[LaserScan]:
    """Read the ``sensor_msgs/LaserScan`` messages of a ROS 1 or ROS 2 bag.

    Parameters
    ----------
    path : str or path-like
        A ROS 1 ``.bag`` file; a ROS 2 bag folder, its ``metadata.yaml``, or a ``.db3`` or
        ``.mcap`` file (its folder is read when it has a ``metadata.yaml``, else the file
        alone).
    topic : str, optional
        The topic to read (a missing leading ``/`` is tolerated). Without it the bag must
        have exactly one LaserScan topic.

    Returns
    -------
    list of LaserScan
        In bag order. ``stamp`` is ``header.stamp`` (the record time when that is zero).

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
    a warning is given when a transform on the chain is tilted by more than 0.05 rad
    (the projection then only approximates the mounting, and an upside-down lidar mirrors
    the beams). Without a path between the two frames ``T_base_lidar`` is ``None``.
    """
    p = Path(path)
    label = str(path)
    if not p.is_dir():
        _check_file(p, label)
    return _read_bag_at(p, topic, label)


def list_scan_topics(path: str | os.PathLike[str]) -> list[str]:
    """List the ``sensor_msgs/LaserScan`` topics of a scan file, for a topic picker.

    Parameters
    ----------
    path : str or path-like
        Any file `read_scans` accepts.

    Returns
    -------
    list of str
        Sorted topic names; empty for formats without topics (CARMEN, YAML echo).

    Raises
    ------
    ScanError
        If the file cannot be read or its format is unknown.
    """
    p = Path(path)
    label = str(path)
    if not p.is_dir():
        _check_file(p, label)
        kind = _sniff(_read_head(p, label), p.name, label)
        if kind not in _BAG_SUFFIX and kind != "bagdir":
            return []
    with _open_bag(_resolve_bag(p, label), label) as reader:
        return _scan_topics(_call(label, p, getattr, reader, "topics"))


def list_scan_topics_bytes(name: str, content: bytes) -> list[str]:
    """`list_scan_topics` for an uploaded file (see `read_scans_bytes`).

    Parameters
    ----------
    name : str
        The original file name.
    content : bytes
        The file's bytes.

    Returns
    -------
    list of str
        Sorted LaserScan topic names; empty for formats without topics.

    Raises
    ------
    ScanError
        If the file cannot be read or its format is unknown.
    """
    label = name or "upload"
    kind = _sniff_bytes(content, label)
    if kind not in _BAG_SUFFIX:
        return []
    with _bag_upload(label, content, kind) as bag, _open_bag(bag, label) as reader:
        return _scan_topics(_call(label, bag, getattr, reader, "topics"))


# --------------------------------------------------------------------------------------
# Files, size limits and format detection


def _check_file(path: Path, label: str) -> None:
    """Raise unless ``path`` is a readable, non-empty regular file within the size limit."""
    try:
        size = path.stat().st_size
    except FileNotFoundError as err:
        raise ScanError(f"{label}: no such file") from err
    except OSError as err:
        raise ScanError(f"{label}: cannot read ({err.strerror or err})") from err
    if not path.is_file():
        raise ScanError(f"{label}: not a regular file")
    _check_size(size, label)
    if size == 0:
        raise ScanError(f"{label}: empty file")


def _check_size(size: int, label: str, what: str = "file") -> None:
    """Refuse inputs over `MAX_FILE_BYTES`."""
    if size > MAX_FILE_BYTES:
        raise ScanError(
            f"{label}: {what} has {size} bytes, over the limit of {MAX_FILE_BYTES} bytes"
        )


def _check_beams(n: int, where: str) -> None:
    """Refuse scans over `MAX_BEAMS` beams."""
    if n > MAX_BEAMS:
        raise ScanError(f"{where}: {n} beams in one scan, over the limit of {MAX_BEAMS}")


def _open_binary(path: Path, label: str) -> BinaryIO:
    """Open ``path`` for binary reading, as a `ScanError` on failure."""
    try:
        return path.open("rb")
    except OSError as err:
        raise ScanError(f"{label}: cannot open ({err.strerror or err})") from err


def _read_head(path: Path, label: str) -> bytes:
    """The first `_SNIFF_BYTES` bytes of a file."""
    with _open_binary(path, label) as raw:
        try:
            return raw.read(_SNIFF_BYTES)
        except OSError as err:
            raise ScanError(f"{label}: cannot read ({err.strerror or err})") from err


def _sniff_bytes(content: bytes, label: str) -> str:
    """Check an upload's size and detect its format."""
    _check_size(len(content), label)
    if not content:
        raise ScanError(f"{label}: empty file")
    return _sniff(content[:_SNIFF_BYTES], Path(label).name, label)


def _sniff(head: bytes, name: str, label: str) -> str:
    """Detect the format from the first bytes, then from the name.

    Returns one of ``"bag1"``, ``"db3"``, ``"mcap"``, ``"bagdir"`` (a ROS 2
    ``metadata.yaml``), ``"carmen"`` or ``"echo"``.
    """
    if not head:
        raise ScanError(f"{label}: empty file")
    suffix = Path(name).suffix.lower()
    if head.startswith(_BAG1_MAGIC):
        return "bag1"
    if head.startswith(_SQLITE_MAGIC):
        return "db3"
    if head.startswith(_MCAP_MAGIC):
        return "mcap"
    text = head
    gz = head.startswith(_GZIP_MAGIC)
    if gz:
        try:
            text = zlib.decompressobj(wbits=31).decompress(head, _SNIFF_BYTES)
        except zlib.error as err:
            raise ScanError(f"{label}: corrupt gzip data ({err})") from err
        if not text:
            raise ScanError(f"{label}: gzip holds no data (empty or truncated)")
        if text.startswith((_BAG1_MAGIC, _SQLITE_MAGIC, _MCAP_MAGIC)):
            raise ScanError(f"{label}: gzip-compressed bag; decompress it first")
        suffix = Path(Path(name).stem).suffix.lower() or ".gz"
    if b"\x00" not in text:
        if name == "metadata.yaml" or b"rosbag2_bagfile_information" in text:
            return "bagdir"
        if text.lstrip().startswith(b"# CARMEN") or _CARMEN_LINE.search(text):
            return "carmen"
        if _ECHO_KEY.search(text):
            return "echo"
    by_suffix = {
        ".bag": "bag1",
        ".db3": "db3",
        ".mcap": "mcap",
        ".log": "carmen",
        ".clf": "carmen",
        ".gz": "carmen",
        ".yaml": "echo",
        ".yml": "echo",
    }
    kind = by_suffix.get(suffix)
    if kind is not None and not (gz and kind in _BAG_SUFFIX):
        return kind
    raise ScanError(
        f"{label}: unknown scan format (expected a ROS 1 .bag, a ROS 2 bag folder, .db3 "
        "or .mcap, a CARMEN log, or a `ros2 topic echo` YAML dump)"
    )


def _maybe_gunzip(raw: BinaryIO) -> tuple[BinaryIO, bool]:
    """The stream, wrapped in a gzip reader when it starts with the gzip magic; may raise OSError."""
    gz = raw.read(2) == _GZIP_MAGIC
    raw.seek(0)
    return (gzip.GzipFile(fileobj=raw, mode="rb") if gz else raw), gz


def _read_payload(raw: BinaryIO, label: str) -> bytes:
    """All bytes of a stream, gunzipped when it starts with the gzip magic."""
    gz = False
    try:
        stream, gz = _maybe_gunzip(raw)
        data = stream.read(MAX_FILE_BYTES + 1)
    except (EOFError, OSError, zlib.error) as err:
        what = "truncated or corrupt gzip data" if gz else "read error"
        raise ScanError(f"{label}: {what} ({err})") from err
    _check_size(len(data), label, "decompressed data")
    if not data.strip():
        raise ScanError(f"{label}: empty file")
    return data


def _decode_text(data: bytes, label: str) -> str:
    """Decode UTF-8 text, as a `ScanError` when it is not."""
    if b"\x00" in data:
        raise ScanError(f"{label}: binary data, not a YAML text dump")
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as err:
        raise ScanError(f"{label}: not UTF-8 text (byte {err.start})") from err


def _require_valid(scans: list[LaserScan], label: str) -> list[LaserScan]:
    """Raise when no scan has a valid beam; warn when only some have none."""
    empty = sum(1 for s in scans if not s.valid.any())
    if empty == len(scans):
        raise ScanError(
            f"{label}: no valid ranges in any of the {len(scans)} scans (all readings are "
            "inf/NaN or outside [range_min, range_max])"
        )
    if empty:
        warnings.warn(f"{label}: {empty} of {len(scans)} scans have no valid ranges", stacklevel=3)
    return scans


def _make_scan(
    ranges: np.ndarray,
    angle_min: float,
    angle_increment: float,
    range_min: float,
    range_max: float,
    where: str,
    **extra: Any,
) -> LaserScan:
    """Validate the scan fields that every format shares and build the `LaserScan`."""
    n = len(ranges)
    if n == 0:
        raise ScanError(f"{where}: no ranges")
    _check_beams(n, where)
    if not math.isfinite(angle_min):
        raise ScanError(f"{where}: angle_min is {angle_min}")
    if not math.isfinite(angle_increment) or angle_increment == 0.0:
        raise ScanError(
            f"{where}: angle_increment is {angle_increment}, need a finite non-zero value"
        )
    span = abs(angle_increment) * (n - 1)
    if span > 2.0 * math.pi * (1.0 + 1e-3):
        raise ScanError(
            f"{where}: {n} beams at angle_increment {angle_increment} span {span:.2f} rad, "
            "more than a full turn (angles in degrees?)"
        )
    if math.isnan(range_min) or math.isnan(range_max) or range_min == math.inf:
        raise ScanError(f"{where}: range_min {range_min} / range_max {range_max} are not usable")
    if range_max < range_min:
        raise ScanError(f"{where}: range_max {range_max} is below range_min {range_min}")
    return LaserScan(
        ranges=np.ascontiguousarray(ranges, dtype=np.float64),
        angle_min=float(angle_min),
        angle_increment=float(angle_increment),
        range_min=float(range_min),
        range_max=float(range_max),
        **extra,
    )


def _count_mismatch(n: int, angle_min: float, angle_max: float, angle_increment: float) -> bool:
    """Whether ``n`` beams disagree with ``angle_max`` by more than `_COUNT_TOLERANCE`."""
    expected = (angle_max - angle_min) / angle_increment + 1.0
    return not abs(n - expected) <= _COUNT_TOLERANCE


# --------------------------------------------------------------------------------------
# CARMEN


@dataclass
class _CarmenRecord:
    """One parsed laser line, before the file-wide range_max is known."""

    kind: bytes
    lineno: int
    ranges: np.ndarray
    angle_min: float
    angle_increment: float
    declared_max: float
    stamp: float
    reference_pose: Pose
    T_base_lidar: Pose | None


def _numbered_lines(raw: BinaryIO, label: str) -> Iterator[tuple[int, bytes]]:
    """Yield ``(line number, line)``, gunzipping when needed.

    A line is yielded only once the next one was read, so a gzip stream cut short is
    reported as truncated rather than as a malformed last line.
    """
    try:
        stream, gz = _maybe_gunzip(raw)
    except OSError as err:
        raise ScanError(f"{label}: cannot read ({err.strerror or err})") from err
    held: tuple[int, bytes] | None = None
    lineno = 0
    total = 0
    lines = iter(stream)
    while True:
        try:
            line = next(lines)
        except StopIteration:
            break
        except (EOFError, OSError, zlib.error) as err:
            what = "truncated or corrupt gzip data" if gz else "read error"
            raise ScanError(f"{label}: {what} after line {lineno} ({err})") from err
        total += len(line)
        if total > MAX_FILE_BYTES:
            _check_size(total, label, "decompressed data" if gz else "file")
        if held is not None:
            yield held
        lineno += 1
        held = (lineno, line)
    if held is not None:
        yield held


def _floats(tokens: Sequence[bytes], first: int, where: str, kind: str) -> np.ndarray:
    """Parse tokens as float64; ``first`` is the 1-based field number of ``tokens[0]``."""
    try:
        return np.array(tokens, dtype=np.float64)
    except ValueError:
        for i, tok in enumerate(tokens):
            try:
                float(tok)
            except ValueError:
                text = tok.decode("ascii", "replace")
                raise ScanError(
                    f"{where}: {kind} field {first + i} is not a number: {text!r}"
                ) from None
        return np.array([float(tok) for tok in tokens], dtype=np.float64)


def _count_field(token: bytes, field: int, where: str, kind: str) -> int:
    """Parse a count field (beam or remission count)."""
    try:
        value = int(token)
    except ValueError:
        text = token.decode("ascii", "replace")
        raise ScanError(f"{where}: {kind} field {field} is not a count: {text!r}") from None
    if value < 0:
        raise ScanError(f"{where}: {kind} field {field} is negative: {value}")
    return value


def _carmen_stamp(tokens: Sequence[bytes], where: str, kind: str) -> float:
    """``logger_ts`` (the last field), or ``ipc_ts`` (third from last) when not a number."""
    for tok in (tokens[-1], tokens[-3]):
        try:
            value = float(tok)
        except ValueError:
            continue
        if math.isfinite(value):
            return value
    raise ScanError(f"{where}: {kind} has no numeric timestamp (ipc_ts or logger_ts)")


def _carmen_pose(values: np.ndarray, where: str, what: str) -> Pose:
    """A finite ``(x, y, theta)`` with theta wrapped."""
    if not np.isfinite(values).all():
        raise ScanError(f"{where}: {what} is not finite: {values.tolist()}")
    return (float(values[0]), float(values[1]), wrap_angle(float(values[2])))


def _parse_flaser(tokens: list[bytes], lineno: int, where: str, hint: str) -> _CarmenRecord:
    """Parse ``FLASER n r_1..r_n x y theta odom_x odom_y odom_theta ipc_ts host logger_ts``."""
    if len(tokens) < 2:
        raise ScanError(f"{where}: FLASER line has no beam count{hint}")
    n = _count_field(tokens[1], 2, where, "FLASER")
    _check_beams(n, where)
    if n < 2:
        raise ScanError(f"{where}: FLASER with {n} beams; need at least 2")
    if len(tokens) != n + 11:
        raise ScanError(
            f"{where}: FLASER with {n} beams needs {n + 11} fields, found {len(tokens)}{hint}"
        )
    ranges = _floats(tokens[2 : 2 + n], 3, where, "FLASER")
    poses = _floats(tokens[2 + n : 8 + n], 3 + n, where, "FLASER")
    increment = math.pi / (n - 1) if n % 2 else math.pi / n
    return _CarmenRecord(
        kind=b"FLASER",
        lineno=lineno,
        ranges=ranges,
        angle_min=-math.pi / 2.0,
        angle_increment=increment,
        declared_max=math.inf,
        stamp=_carmen_stamp(tokens, where, "FLASER"),
        reference_pose=_carmen_pose(poses[:3], where, "FLASER pose"),
        T_base_lidar=None,
    )


def _parse_robotlaser1(tokens: list[bytes], lineno: int, where: str, hint: str) -> _CarmenRecord:
    """Parse a ``ROBOTLASER1`` line (field layout in `read_carmen`)."""
    if len(tokens) < 9:
        raise ScanError(f"{where}: ROBOTLASER1 line has {len(tokens)} fields, too few{hint}")
    header = _floats(tokens[1:8], 2, where, "ROBOTLASER1")
    n = _count_field(tokens[8], 9, where, "ROBOTLASER1")
    _check_beams(n, where)
    if len(tokens) < n + 10:
        raise ScanError(f"{where}: ROBOTLASER1 with {n} beams has only {len(tokens)} fields{hint}")
    k = _count_field(tokens[9 + n], 10 + n, where, "ROBOTLASER1")
    if len(tokens) != n + k + 24:
        raise ScanError(
            f"{where}: ROBOTLASER1 with {n} beams and {k} remissions needs {n + k + 24} "
            f"fields, found {len(tokens)}{hint}"
        )
    ranges = _floats(tokens[9 : 9 + n], 10, where, "ROBOTLASER1")
    _floats(tokens[10 + n : 10 + n + k], 11 + n, where, "ROBOTLASER1")
    tail = _floats(tokens[10 + n + k : 21 + n + k], 11 + n + k, where, "ROBOTLASER1")
    laser = _carmen_pose(tail[0:3], where, "ROBOTLASER1 laser pose")
    robot = _carmen_pose(tail[3:6], where, "ROBOTLASER1 robot pose")
    declared = float(header[4])
    return _CarmenRecord(
        kind=b"ROBOTLASER1",
        lineno=lineno,
        ranges=ranges,
        angle_min=float(header[1]),
        angle_increment=float(header[3]),
        declared_max=declared if declared > 0.0 and math.isfinite(declared) else math.inf,
        stamp=_carmen_stamp(tokens, where, "ROBOTLASER1"),
        reference_pose=robot,
        T_base_lidar=compose(invert(robot), laser),
    )


def _saturation_range_max(ranges: Iterable[np.ndarray]) -> float:
    """``range_max`` from the saturation rule of `read_carmen`."""
    r = np.concatenate(list(ranges))
    with np.errstate(invalid="ignore"):
        r = r[np.isfinite(r) & (r > 0.0)]
    if r.size == 0:
        return math.inf
    top = float(r.max())
    at_top = int(np.count_nonzero(r == top))
    below = int(np.count_nonzero((r >= 0.9 * top) & (r < top)))
    if at_top >= 2 and at_top >= below:
        return math.nextafter(top, 0.0)
    return top


def _read_carmen_stream(raw: BinaryIO, label: str) -> list[LaserScan]:
    """Parse a CARMEN log stream (see `read_carmen`)."""
    records: list[_CarmenRecord] = []
    offset: list[float | None] = [None, None, None]
    for lineno, line in _numbered_lines(raw, label):
        tokens = line.split()
        if not tokens or tokens[0].startswith(b"#"):
            continue
        where = f"{label}: line {lineno}"
        hint = "" if line.endswith(b"\n") else " (the file ends mid-line: truncated?)"
        if tokens[0] == b"FLASER":
            records.append(_parse_flaser(tokens, lineno, where, hint))
        elif tokens[0] == b"ROBOTLASER1":
            records.append(_parse_robotlaser1(tokens, lineno, where, hint))
        elif tokens[0] == b"PARAM" and len(tokens) >= 3 and tokens[1] in _FRONTLASER_PARAMS:
            value = _floats(tokens[2:3], 3, where, "PARAM")[0]
            if not math.isfinite(value):
                raise ScanError(f"{where}: PARAM {tokens[1].decode()} is {value}")
            offset[_FRONTLASER_PARAMS[tokens[1]]] = float(value)
    if not records:
        raise ScanError(f"{label}: no FLASER or ROBOTLASER1 lines (not a CARMEN laser log?)")
    T_flaser: Pose | None = None
    if any(v is not None for v in offset):
        x, y, th = (v or 0.0 for v in offset)
        T_flaser = (x, y, wrap_angle(th))
    saturation = {
        kind: _saturation_range_max(r.ranges for r in records if r.kind == kind)
        for kind in {r.kind for r in records}
    }
    scans = []
    for rec in records:
        where = f"{label}: line {rec.lineno}"
        scans.append(
            _make_scan(
                rec.ranges,
                rec.angle_min,
                rec.angle_increment,
                _CARMEN_RANGE_MIN,
                min(saturation[rec.kind], rec.declared_max),
                where,
                frame_id="laser",
                stamp=rec.stamp,
                source=f"{label}:{rec.lineno}",
                T_base_lidar=T_flaser if rec.kind == b"FLASER" else rec.T_base_lidar,
                reference_pose=rec.reference_pose,
            )
        )
    return scans


# --------------------------------------------------------------------------------------
# YAML echo dumps


def _yaml_float(value: object) -> float | None:
    """A YAML scalar as a float (ROS 1 ``inf``/``nan`` text included), else ``None``."""
    if isinstance(value, bool):
        return None
    if isinstance(value, (int, float)):
        try:
            return float(value)
        except OverflowError:  # an integer with hundreds of digits
            return None
    if isinstance(value, str):
        text = value.strip().lower()
        special = {".inf": math.inf, "+.inf": math.inf, "-.inf": -math.inf, ".nan": math.nan}
        if text in special:
            return special[text]
        try:
            return float(text)
        except ValueError:
            return None
    return None


def _yaml_number(doc: Mapping[str, Any], key: str, where: str) -> float:
    """A required numeric field of a LaserScan document."""
    if key not in doc:
        raise ScanError(f"{where}: no {key}")
    value = _yaml_float(doc[key])
    if value is None:
        raise ScanError(f"{where}: {key} is not a number: {doc[key]!r}")
    return value


def _yaml_ranges(value: object, where: str) -> np.ndarray:
    """The ``ranges`` list of a LaserScan document as float64."""
    if isinstance(value, str):
        raise ScanError(
            f"{where}: ranges is the text {value[:60]!r}, not a list (echo run with --no-arr?)"
        )
    if not isinstance(value, list):
        raise ScanError(f"{where}: ranges is a {type(value).__name__}, not a list")
    _check_beams(len(value), where)
    if value and value[-1] == "...":
        raise ScanError(
            f"{where}: ranges were cut after {len(value) - 1} values by `ros2 topic echo` "
            "(echo again with --full-length)"
        )
    if all(type(v) is float for v in value):
        return np.array(value, dtype=np.float64)
    out = np.empty(len(value), dtype=np.float64)
    for i, v in enumerate(value):
        f = _yaml_float(v)
        if f is None:
            raise ScanError(f"{where}: ranges[{i}] is not a number: {v!r}")
        out[i] = f
    return out


def _yaml_header(doc: Mapping[str, Any], where: str) -> tuple[float, str]:
    """``(stamp, frame_id)`` from a ROS 2 (sec/nanosec) or ROS 1 (secs/nsecs) header."""
    header = doc.get("header")
    if header is None:
        return 0.0, "laser"
    if not isinstance(header, dict):
        raise ScanError(f"{where}: header is not a mapping: {header!r}")
    frame_id = header.get("frame_id", "laser")
    frame = "laser" if frame_id is None else str(frame_id)
    stamp = header.get("stamp")
    if stamp is None:
        return 0.0, frame
    if not isinstance(stamp, dict):
        raise ScanError(f"{where}: header.stamp is not a mapping: {stamp!r}")
    sec_key, nsec_key = ("secs", "nsecs") if "secs" in stamp else ("sec", "nanosec")
    sec = _yaml_float(stamp.get(sec_key, 0))
    nsec = _yaml_float(stamp.get(nsec_key, 0))
    if sec is None or nsec is None or not math.isfinite(sec + nsec):
        raise ScanError(f"{where}: header.stamp is not a time: {stamp!r}")
    return sec + 1e-9 * nsec, frame


def _read_echo_text(text: str, label: str) -> list[LaserScan]:
    """Parse the documents of an echo dump (see `read_echo_yaml`)."""
    docs: list[tuple[int, int, object, bool]] = []  # (number, first line, value, closed)
    pos = 0
    line = 1
    chunks: list[tuple[int, int, bool]] = []
    for m in _DOC_SEPARATOR.finditer(text):
        chunks.append((pos, m.start(), True))
        pos = m.end()
    chunks.append((pos, len(text), False))
    last_end = 0
    for start, end, closed in chunks:
        line += text.count("\n", last_end, start)
        last_end = start
        chunk = text[start:end]
        if not chunk.strip():
            continue
        try:
            value = yaml.load(chunk, Loader=_YAML_LOADER)
        except yaml.YAMLError as err:
            mark = getattr(err, "problem_mark", None)
            at = line + mark.line if mark is not None else line
            at = min(at, text.count("\n") + (not text.endswith("\n")))  # libyaml: EOF + 1
            problem = getattr(err, "problem", None) or type(err).__name__
            cut = "" if closed else " (the file ends here: truncated?)"
            raise ScanError(f"{label}: line {at}: not valid YAML: {problem}{cut}") from err
        if value is not None:
            first = line + chunk[: len(chunk) - len(chunk.lstrip())].count("\n")
            docs.append((len(docs) + 1, first, value, closed))
    if not docs:
        raise ScanError(f"{label}: no YAML documents")
    number, first_line, value, closed = docs[-1]
    if (
        not closed
        and isinstance(value, dict)
        and "ranges" not in value
        and set(value) <= _LASERSCAN_KEYS
    ):
        raise ScanError(
            f"{label}: document {number} (line {first_line}) stops before its ranges "
            "(the file ends there: truncated?)"
        )
    shaped = [
        (number, first_line, value, closed)
        for number, first_line, value, closed in docs
        if isinstance(value, dict) and "ranges" in value
    ]
    if not shaped:
        raise ScanError(
            f"{label}: no sensor_msgs/LaserScan documents (need angle_min, angle_increment, "
            "range_min, range_max and ranges)"
        )
    scans = []
    mismatched = []
    for number, first_line, value, closed in shaped:
        where = f"{label}: document {number} (line {first_line})"
        ranges = _yaml_ranges(value["ranges"], where)
        angle_min = _yaml_number(value, "angle_min", where)
        increment = _yaml_number(value, "angle_increment", where)
        if "angle_max" in value:
            angle_max = _yaml_number(value, "angle_max", where)
            if not math.isfinite(angle_max):
                raise ScanError(f"{where}: angle_max is {angle_max}")
            usable = increment != 0.0 and math.isfinite(increment) and math.isfinite(angle_min)
            if usable and _count_mismatch(len(ranges), angle_min, angle_max, increment):
                if not closed:
                    raise ScanError(
                        f"{where}: {len(ranges)} ranges where angle_min/angle_max/"
                        f"angle_increment imply {(angle_max - angle_min) / increment + 1:.0f} "
                        "(the file ends in this document: truncated?)"
                    )
                mismatched.append(number)
        stamp, frame = _yaml_header(value, where)
        scans.append(
            _make_scan(
                ranges,
                angle_min,
                increment,
                _yaml_number(value, "range_min", where),
                _yaml_number(value, "range_max", where),
                where,
                frame_id=frame,
                stamp=stamp,
                source=f"{label}#{number}",
            )
        )
    if mismatched:
        warnings.warn(
            f"{label}: {len(mismatched)} documents (first: {mismatched[0]}) have a ranges "
            "length that does not match angle_min/angle_max/angle_increment; using "
            "len(ranges)",
            stacklevel=3,
        )
    return scans


# --------------------------------------------------------------------------------------
# Bags (rosbags)


@contextlib.contextmanager
def _bag_errors(label: str, bag: Path) -> Iterator[None]:
    """Turn any exception from ``rosbags`` (or the storage beneath it) into `ScanError`.

    Used only around calls into the library: a bag is third-party binary data and the
    library's readers raise many types (their ``ReaderError``, ``apsw`` errors, ``struct``
    and decompression errors, ...) for damaged input.
    """
    try:
        yield
    except ScanError:
        raise
    except Exception as err:
        detail = str(err).replace(str(bag), label) or type(err).__name__
        hint = ""
        if "index" in detail.lower() and bag.suffix == ".bag":
            hint = " (a bag cut short needs `rosbag reindex`)"
        raise ScanError(f"{label}: cannot read bag: {detail}{hint}") from err


def _call(label: str, bag: Path, func: Callable[..., _T], *args: Any) -> _T:
    """Run one library call under `_bag_errors`."""
    with _bag_errors(label, bag):
        return func(*args)


def _guarded(items: Iterator[_T], label: str, bag: Path) -> Iterator[_T]:
    """Iterate a library generator, each step under `_bag_errors`."""
    while True:
        with _bag_errors(label, bag):
            try:
                item = next(items)
            except StopIteration:
                return
        yield item


@functools.cache
def _default_typestore() -> Typestore:
    """Message types for bags that carry no definitions (older ROS 2 ``.db3``)."""
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.LATEST)


@contextlib.contextmanager
def _open_bag(bag: Path, label: str) -> Iterator[AnyReader]:
    """An open ``AnyReader`` on ``bag``, closed on exit."""
    from rosbags.highlevel import AnyReader

    with _bag_errors(label, bag):
        reader = AnyReader([bag], default_typestore=_default_typestore())
        reader.open()
    try:
        yield reader
    finally:
        with contextlib.suppress(Exception):
            reader.close()


@contextlib.contextmanager
def _bag_upload(label: str, content: bytes, kind: str) -> Iterator[Path]:
    """Write uploaded bag bytes to a temporary file named with the right suffix."""
    stem = re.sub(r"[^A-Za-z0-9_.-]", "_", Path(label).stem) or "upload"
    with tempfile.TemporaryDirectory(prefix="globloc-bag-") as tmp:
        path = Path(tmp) / f"{stem}{_BAG_SUFFIX[kind]}"
        try:
            path.write_bytes(content)
        except OSError as err:
            raise ScanError(f"{label}: cannot write a temporary copy ({err})") from err
        yield path


def _resolve_bag(path: Path, label: str) -> Path:
    """The path to hand to ``AnyReader`` for a bag file, bag folder or ``metadata.yaml``."""
    if path.is_dir():
        if (path / "metadata.yaml").is_file():
            _check_size(sum(f.stat().st_size for f in path.iterdir() if f.is_file()), label, "bag")
            return path
        storage = sorted(f for f in path.iterdir() if f.suffix in (".db3", ".mcap"))
        if len(storage) == 1:
            _check_file(storage[0], str(storage[0]))
            return storage[0]
        raise ScanError(f"{label}: folder is not a ROS 2 bag (no metadata.yaml)")
    if path.name == "metadata.yaml":
        return _resolve_bag(path.parent, label)
    if path.suffix in (".db3", ".mcap") and (path.parent / "metadata.yaml").is_file():
        return _resolve_bag(path.parent, label)
    kind = _sniff(_read_head(path, label), path.name, label)
    if kind not in _BAG_SUFFIX:
        what = {"carmen": "a CARMEN log", "echo": "a YAML echo dump"}.get(kind, "bag metadata")
        raise ScanError(f"{label}: not a ROS bag (the content looks like {what})")
    if path.suffix != _BAG_SUFFIX[kind]:
        raise ScanError(
            f"{label}: looks like a {_BAG_SUFFIX[kind]} bag; rename it to end in "
            f"{_BAG_SUFFIX[kind]} (rosbags picks the reader by suffix)"
        )
    return path


def _scan_topics(topics: Mapping[str, Any]) -> list[str]:
    """Sorted names of the LaserScan topics."""
    return sorted(name for name, info in topics.items() if info.msgtype == _LASERSCAN_TYPE)


def _pick_topic(topics: Mapping[str, Any], topic: str | None, label: str) -> str:
    """The LaserScan topic to read, by name or as the only one."""
    scan_topics = _scan_topics(topics)
    listed = ", ".join(scan_topics) or "none"
    if topic is None:
        if len(scan_topics) == 1:
            return scan_topics[0]
        if not scan_topics:
            others = ", ".join(f"{n} [{i.msgtype}]" for n, i in sorted(topics.items()))
            raise ScanError(f"{label}: no {_LASERSCAN_TYPE} topic (topics: {others or 'none'})")
        raise ScanError(
            f"{label}: {len(scan_topics)} LaserScan topics ({listed}); name the one to read"
        )
    for name in (topic, "/" + topic.lstrip("/"), topic.lstrip("/")):
        if name in topics:
            if topics[name].msgtype != _LASERSCAN_TYPE:
                raise ScanError(
                    f"{label}: topic {name} is {topics[name].msgtype}, not {_LASERSCAN_TYPE}"
                )
            return name
    raise ScanError(f"{label}: no topic {topic} in the bag (LaserScan topics: {listed})")


def _field(obj: object, name: str, where: str) -> Any:
    """An attribute of a deserialized message, as a `ScanError` when it is missing."""
    try:
        return getattr(obj, name)
    except AttributeError:
        raise ScanError(f"{where}: message has no field {name}") from None


@dataclass(frozen=True)
class _StaticTf:
    """``/tf_static`` as a forest: each child frame's parent and planar pose in it."""

    parent: dict[str, tuple[str, Pose, float]]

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
    parent: dict[str, tuple[str, Pose, float]] = {}
    where = f"{label}: /tf_static"
    messages = _guarded(reader.messages(connections=info.connections), label, bag)
    for connection, _, raw in messages:
        msg = _call(label, bag, reader.deserialize, raw, connection.msgtype)
        for tf in _field(msg, "transforms", where):
            child = _frame(_field(tf, "child_frame_id", where))
            frame = _frame(_field(_field(tf, "header", where), "frame_id", where))
            transform = _field(tf, "transform", where)
            t = _field(transform, "translation", where)
            q = _field(transform, "rotation", where)
            qx, qy, qz, qw = (float(_field(q, c, where)) for c in "xyzw")
            norm = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
            if not math.isfinite(norm) or norm == 0.0:
                raise ScanError(f"{where}: transform {frame} -> {child} has a bad rotation")
            qx, qy, qz, qw = qx / norm, qy / norm, qz / norm, qw / norm
            tilt = math.acos(max(-1.0, min(1.0, 1.0 - 2.0 * (qx * qx + qy * qy))))
            pose = (float(_field(t, "x", where)), float(_field(t, "y", where)))
            if not all(math.isfinite(v) for v in pose):
                raise ScanError(f"{where}: transform {frame} -> {child} is not finite")
            parent[child] = (frame, (*pose, quaternion_to_yaw(qx, qy, qz, qw)), tilt)
    return _StaticTf(parent)


def _read_bag_at(path: Path, topic: str | None, label: str) -> list[LaserScan]:
    """Read the LaserScan messages of the bag at ``path`` (see `read_bag`)."""
    bag = _resolve_bag(path, label)
    with _open_bag(bag, label) as reader:
        topics = _call(label, bag, getattr, reader, "topics")
        name = _pick_topic(topics, topic, label)
        static_tf = _read_static_tf(reader, topics, label, bag)
        T_cache: dict[str, Pose | None] = {}
        scans: list[LaserScan] = []
        mismatched = 0
        messages = _guarded(reader.messages(connections=topics[name].connections), label, bag)
        for connection, t_ns, raw in messages:
            msg = _call(label, bag, reader.deserialize, raw, connection.msgtype)
            where = f"{label}: {name} message {len(scans) + 1}"
            header = _field(msg, "header", where)
            stamp_msg = _field(header, "stamp", where)
            stamp = int(_field(stamp_msg, "sec", where)) + 1e-9 * int(
                _field(stamp_msg, "nanosec", where)
            )
            frame = str(_field(header, "frame_id", where))
            ranges = np.asarray(_field(msg, "ranges", where), dtype=np.float64)
            _check_beams(ranges.size, where)
            angle_min = float(_field(msg, "angle_min", where))
            angle_max = float(_field(msg, "angle_max", where))
            increment = float(_field(msg, "angle_increment", where))
            if not math.isfinite(angle_max):
                raise ScanError(f"{where}: angle_max is {angle_max}")
            if math.isfinite(angle_min) and math.isfinite(increment) and increment != 0.0:
                mismatched += _count_mismatch(ranges.size, angle_min, angle_max, increment)
            if frame not in T_cache:
                T_cache[frame] = _lidar_mount(static_tf, frame, label)
            scans.append(
                _make_scan(
                    ranges,
                    angle_min,
                    increment,
                    float(_field(msg, "range_min", where)),
                    float(_field(msg, "range_max", where)),
                    where,
                    frame_id=frame,
                    stamp=stamp if stamp > 0.0 else 1e-9 * t_ns,
                    source=f"{label}:{name}#{len(scans) + 1}",
                    T_base_lidar=T_cache[frame],
                )
            )
    if not scans:
        raise ScanError(f"{label}: topic {name} has no messages")
    if mismatched:
        warnings.warn(
            f"{label}: {mismatched} {name} messages have a ranges length that does not match "
            "angle_min/angle_max/angle_increment; using len(ranges)",
            stacklevel=3,
        )
    return scans


def _lidar_mount(static_tf: _StaticTf | None, frame: str, label: str) -> Pose | None:
    """``T_base_lidar`` for ``frame`` from ``/tf_static``, warning about odd mountings."""
    if static_tf is None:
        return None
    found = static_tf.base_to(_frame(frame))
    if found is None:
        warnings.warn(
            f"{label}: /tf_static has no path from a base frame to {frame!r}; T_base_lidar unknown",
            stacklevel=4,
        )
        return None
    base, T_base_lidar, tilt = found
    if tilt > _TILT_WARN_RAD:
        flipped = " (upside down: beams are mirrored)" if tilt > math.pi / 2.0 else ""
        warnings.warn(
            f"{label}: a transform between {base!r} and {frame!r} is tilted by {tilt:.2f} rad"
            f"{flipped}; T_base_lidar keeps only x, y and yaw",
            stacklevel=4,
        )
    return T_base_lidar
