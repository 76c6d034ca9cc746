"""``ros2 topic echo`` / ``rostopic echo`` YAML dumps of ``sensor_msgs/LaserScan``: read and write.

`read_echo_yaml` reads a dump (one or many documents separated by ``---``, plain or gzip);
`to_echo_yaml` writes one scan the way ``ros2 topic echo /scan`` prints it, which is how
a user saves a scan for ``globloc localize --scan``.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from typing import Any

import numpy as np
import yaml

from ..errors import ScanError
from ..export import yaml_float
from .common import ScanRead, _count_mismatch, _make_scan
from .laserscan import LaserScan
from .source import Format, Input, ScanSource, _check_beams, _decode_text, _read_payload, open_input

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


def read_echo_yaml(source: ScanSource) -> ScanRead:
    """Read a ``ros2 topic echo`` or ``rostopic echo`` dump of ``sensor_msgs/LaserScan``.

    Parameters
    ----------
    source : str, path-like or Upload
        Text with one or many YAML documents separated by ``---`` lines (gzip accepted).

    Returns
    -------
    ScanRead
        One scan per LaserScan document, in file order; format `Format.ECHO`.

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
    by more than one beam, the ranges are trusted and a warning is returned; in a last
    document that is not closed by ``---`` the mismatch means the file was cut, and is an
    error.
    """
    return _read_echo(open_input(source))


def _read_echo(inp: Input, topic: str | None = None) -> ScanRead:
    """The echo reader of the `read_scans` registry (``topic`` is ignored)."""
    with inp.open_binary() as raw:
        text = _decode_text(_read_payload(raw, inp.label), inp.label)
    warnings: list[str] = []
    scans = _read_echo_text(text, inp.label, warnings)
    return ScanRead(tuple(scans), tuple(warnings), Format.ECHO, inp.label)


def to_echo_yaml(scan: LaserScan) -> str:
    """Format a scan as one ``ros2 topic echo /scan`` document (how a user would save it).

    Parameters
    ----------
    scan : LaserScan
        The scan; ``angle_max`` is written as ``angle_min + angle_increment * (n - 1)``.

    Returns
    -------
    str
        One YAML document ending in ``---``. Floats are written as their shortest text
        that reads back exactly, so `read_echo_yaml` gives back the same ranges, angles
        and limits.
    """

    def num(v: float) -> str:
        if np.isnan(v):
            return ".nan"
        if np.isinf(v):
            return ".inf" if v > 0 else "-.inf"
        return yaml_float(v)

    sec = int(np.floor(scan.stamp))
    nanosec = int(round((scan.stamp - sec) * 1e9))
    angle_max = scan.angle_min + scan.angle_increment * (len(scan.ranges) - 1)
    ranges = "\n".join(f"- {num(r)}" for r in scan.ranges)
    return (
        f"header:\n  stamp:\n    sec: {sec}\n    nanosec: {nanosec}\n"
        f"  frame_id: {scan.frame_id}\n"
        f"angle_min: {num(scan.angle_min)}\nangle_max: {num(angle_max)}\n"
        f"angle_increment: {num(scan.angle_increment)}\n"
        f"time_increment: 0.0\nscan_time: 0.0\n"
        f"range_min: {num(scan.range_min)}\nrange_max: {num(scan.range_max)}\n"
        f"ranges:\n{ranges}\nintensities: []\n---\n"
    )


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


def _read_echo_text(text: str, label: str, warnings: list[str]) -> list[LaserScan]:
    """Parse the documents of an echo dump (see `read_echo_yaml`), appending to ``warnings``."""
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
        warnings.append(
            f"{label}: {len(mismatched)} documents (first: {mismatched[0]}) have a ranges "
            "length that does not match angle_min/angle_max/angle_increment; using "
            "len(ranges)"
        )
    return scans
