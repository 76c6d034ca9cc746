"""``ros2 topic echo`` / ``rostopic echo`` YAML dumps of ``sensor_msgs/LaserScan``: read and write.

`read_echo_yaml` reads a dump (one or many documents separated by ``---``, plain or gzip);
`to_echo_yaml` writes one scan the way ``ros2 topic echo /scan`` prints it, which is how
a user saves a scan for ``globloc localize --scan``.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator, Mapping
from typing import Any

import numpy as np
import yaml

from .. import limits
from .._yaml import Refused, TooManyNodes, load_document
from ..errors import ScanError, shown
from ..export import yaml_float
from .common import ScanRead, _count_mismatch, _make_scan
from .documents import chunks
from .laserscan import LaserScan
from .source import Format, Input, ScanBudget, ScanSource, _check_beams, open_input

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
    error. The YAML may not use aliases, merge keys or tags on collections (a dump never
    does), and each document is parsed from the stream as it arrives, within the
    ``record_bytes`` and ``yaml_nodes`` limits. When ``len(ranges)`` differs from
    ``(angle_max - angle_min) / angle_increment + 1`` by more than one beam, the ranges
    are trusted and a warning is returned; in a last document that is not closed by
    ``---`` the mismatch means the file was cut, and is an error.
    """
    return _read_echo(open_input(source))


def _read_echo(inp: Input, topic: str | None = None) -> ScanRead:
    """The echo reader of the `read_scans` registry (``topic`` is ignored)."""
    warnings: list[str] = []
    with inp.open_binary() as raw:
        for _ in chunks(raw, inp.label):  # count the documents first: the scans limit fires before
            pass  # any is parsed (parsing 100 000 tiny ones would take seconds)
        raw.seek(0)
        scans = _read_echo_chunks(chunks(raw, inp.label), inp.label, warnings)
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
        raise ScanError(f"{where}: {key} is not a number: {shown(doc[key])}")
    return value


def _yaml_ranges(value: object, where: str) -> np.ndarray:
    """The ``ranges`` list of a LaserScan document as float64."""
    if isinstance(value, np.ndarray):  # compacted while reading (`_compact`)
        _check_beams(len(value), where)
        return value
    if isinstance(value, str):
        raise ScanError(
            f"{where}: ranges is the text {shown(value)}, not a list (echo run with --no-arr?)"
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
            raise ScanError(f"{where}: ranges[{i}] is not a number: {shown(v)}")
        out[i] = f
    return out


def _yaml_header(doc: Mapping[str, Any], where: str) -> tuple[float, str]:
    """``(stamp, frame_id)`` from a ROS 2 (sec/nanosec) or ROS 1 (secs/nsecs) header."""
    header = doc.get("header")
    if header is None:
        return 0.0, "laser"
    if not isinstance(header, dict):
        raise ScanError(f"{where}: header is not a mapping: {shown(header)}")
    frame_id = header.get("frame_id", "laser")
    frame = "laser" if frame_id is None else str(frame_id)
    stamp = header.get("stamp")
    if stamp is None:
        return 0.0, frame
    if not isinstance(stamp, dict):
        raise ScanError(f"{where}: header.stamp is not a mapping: {shown(stamp)}")
    sec_key, nsec_key = ("secs", "nsecs") if "secs" in stamp else ("sec", "nanosec")
    sec = _yaml_float(stamp.get(sec_key, 0))
    nsec = _yaml_float(stamp.get(nsec_key, 0))
    if sec is None or nsec is None or not math.isfinite(sec + nsec):
        raise ScanError(f"{where}: header.stamp is not a time: {shown(stamp)}")
    return sec + 1e-9 * nsec, frame


def _total_lines(line: int, text: str) -> int:
    """Lines of the whole dump, given its last text and the line that text starts on."""
    return line - 1 + text.count("\n") + (not text.endswith("\n"))


def _load_chunk(
    chunk: str, line: int, closed: bool, rest: Iterator[tuple[int, str, bool]], label: str
) -> object:
    """The YAML value of one chunk (see `read_echo_yaml` for the messages); ``rest`` are the chunks after it."""
    try:
        return load_document(chunk, limits.active().echo_nodes())
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        at = line + mark.line if mark is not None else line
        if at > line + chunk.count("\n"):  # libyaml: EOF + 1; never past the dump's last line
            total = _total_lines(line, chunk)
            if closed:
                try:
                    for last_line, last, _ in rest:
                        total = _total_lines(last_line, last)
                except ScanError:
                    total = at
            at = min(at, total)
        problem = getattr(err, "problem", None) or type(err).__name__
        cut = "" if closed else " (the file ends here: truncated?)"
        raise ScanError(f"{label}: line {at}: not valid YAML: {shown(problem, 120)[1:-1]}{cut}") from err
    except Refused as err:
        raise ScanError(f"{label}: line {line + err.line - 1}: not a plain YAML dump: {err.reason}") from err
    except TooManyNodes as err:
        at = line + err.line - 1
        if err.path and err.path[0] in ("ranges", "intensities"):
            raise ScanError(f"{label}: line {at}: {err.path[0]} holds more than {err.max_nodes} values, "
                            f"{limits.over('beams')}") from err
        raise ScanError(f"{label}: line {at}: more than {err.max_nodes} values in one YAML document, "
                        f"{limits.over('yaml_nodes')}") from err


def _compact(value: object) -> object:
    """Keep a LaserScan document small while the others are read: float ranges as an array."""
    if isinstance(value, dict):
        ranges = value.get("ranges")
        if isinstance(ranges, list) and len(ranges) <= limits.active().beams and all(type(v) is float for v in ranges):
            value["ranges"] = np.array(ranges, dtype=np.float64)
        if "intensities" in value:
            value["intensities"] = None  # never read
    return value


def _read_echo_chunks(chunks: Iterable[tuple[int, str, bool]], label: str, warnings: list[str]) -> list[LaserScan]:
    """Parse the documents of an echo dump (see `read_echo_yaml`), appending to ``warnings``."""
    docs: list[tuple[int, int, object, bool]] = []  # (number, first line, value, closed)
    rest = iter(chunks)
    for line, chunk, closed in rest:
        if not chunk.strip():
            continue
        value = _compact(_load_chunk(chunk, line, closed, rest, label))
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
    budget = ScanBudget(label)
    for number, first_line, value, closed in shaped:
        where = f"{label}: document {number} (line {first_line})"
        ranges = _yaml_ranges(value["ranges"], where)
        budget.add(len(ranges), where)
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
