"""CARMEN logs: the ``FLASER`` and ``ROBOTLASER1`` lines, plain or gzip.

`read_carmen` parses the laser lines of a log into scans with their logged
``reference_pose`` (and ``T_base_lidar`` when the log tells it), and sets ``range_max``
from the file-wide saturation rule.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from typing import BinaryIO

import numpy as np

from .. import limits
from .._validate import check_lidar_pose
from ..errors import ScanError
from ..geometry import Pose, compose, invert, wrap_angle
from .common import ScanRead, _make_scan
from .laserscan import LaserScan
from .source import Format, Input, ScanBudget, ScanSource, _check_beams, open_input, text_blocks

_CARMEN_RANGE_MIN = math.nextafter(0.0, 1.0)
"""Smallest positive float: with ``valid`` testing ``r >= range_min`` it keeps every r > 0."""

_ODOM_SOURCE = {b"FLASER": "the FLASER lines' odometry fields", b"ROBOTLASER1": "the ROBOTLASER1 lines' robot pose"}
"""Where a CARMEN scan's odometry comes from. The laser line's own odometry is taken at the
scan's instant; ``ODOM`` lines are not read: in the shared logs their stamps go backwards
(intel: 14 541 lines, 11 217 distinct stamps) and, interpolated to the scans, they disagree
with the logged motion over 2-5 m by 0.19 m and 4.3° (median)."""

_FRONTLASER_PARAMS = {
    b"robot_frontlaser_offset": 0,
    b"robot_frontlaser_side_offset": 1,
    b"robot_frontlaser_angular_offset": 2,
}
_WS = rb"[ \t\r\x0b\x0c]"  # bytes.split() whitespace, less the line break
_KEYWORDS = (b"LASER", b"frontlaser_")  # in every line `_READ_LINE` picks
_READ_LINE = re.compile(
    rb"\n" + _WS + rb"*(?:FLASER|ROBOTLASER1|PARAM" + _WS
    + rb"+robot_frontlaser_(?:offset|side_offset|angular_offset))(?=[ \t\n\r\x0b\x0c])"
)
"""A line the reader parses, after the newline before it: first token FLASER or
ROBOTLASER1, or a PARAM line of the front laser's mounting. Every other line is skipped
without being split, so that a log of comments or odometry costs only the scan of its bytes."""


def read_carmen(source: ScanSource) -> ScanRead:
    """Read the ``FLASER`` and ``ROBOTLASER1`` lines of a CARMEN log (plain or gzip).

    Parameters
    ----------
    source : str, path-like or Upload
        The log. Gzip is detected by its magic bytes, not the file name.

    Returns
    -------
    ScanRead
        One scan per laser line, in file order, with ``reference_pose`` and ``odom_pose``
        set; format
        `Format.CARMEN`, no warnings.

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
    ``reference_pose = (x, y, theta)``, ``odom_pose = (odom_x, odom_y, odom_theta)``;
    ``T_base_lidar`` comes from the
    ``PARAM robot_frontlaser_offset`` (and ``_side_offset``, ``_angular_offset``) lines when
    the log has any, else it is ``None``.

    ``ROBOTLASER1 type start fov res maxrange accuracy remission_mode n r_1..r_n k rem_1..rem_k
    laser_x laser_y laser_theta robot_x robot_y robot_theta tv rv fwd side turn_axis ipc_ts
    host logger_ts``: beam i at ``start + i·res`` (``fov`` is ignored: the logs write n·res);
    ``reference_pose`` = ``odom_pose`` = robot pose, ``T_base_lidar = invert(robot) ∘ laser``.

    Only the laser lines and the ``PARAM robot_frontlaser_*`` lines are split and parsed;
    the text is scanned in blocks, so a log of comments costs only the scan of its bytes,
    and a line over the ``record_bytes`` limit is refused as it grows.

    ``range_min`` keeps every reading r > 0 (zeros are dropped). ``range_max`` comes from
    the *saturation rule*, applied to all beams of one line type in the file: let M be the
    largest finite reading. If M occurs on at least 2 beams and on at least as many beams
    as all readings in [0.9·M, M) together, M is the sensor's no-return value (81.91,
    81.83, 50.0, ...) and ``range_max`` is the float just below M, so `LaserScan.valid`
    drops those beams; otherwise ``range_max = M`` and every reading is kept. For
    ``ROBOTLASER1`` ``range_max`` is also capped at the line's declared ``maxrange`` when
    that is positive. The stamp is ``logger_ts`` (``ipc_ts`` when that is not a number).
    """
    return _read_carmen(open_input(source))


def _read_carmen(inp: Input, topic: str | None = None) -> ScanRead:
    """The CARMEN reader of the `read_scans` registry (``topic`` is ignored)."""
    with inp.open_binary() as raw:
        scans = _read_carmen_stream(raw, inp.label)
    return ScanRead(tuple(scans), (), Format.CARMEN, inp.label)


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
    odom_pose: Pose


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
    """A finite ``(x, y, theta)`` with theta wrapped (`_make_scan` checks the bounds)."""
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
        odom_pose=_carmen_pose(poses[3:], where, "FLASER odometry"),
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
        T_base_lidar=check_lidar_pose(
            "ROBOTLASER1 laser pose on the robot", compose(invert(robot), laser), where=f"{where}: ", error=ScanError
        ),
        odom_pose=robot,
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
    budget = ScanBudget(label)
    params = 0
    for lineno, line in _read_lines(raw, label):
        tokens = line.split()
        where = f"{label}: line {lineno}"
        hint = "" if line.endswith(b"\n") else " (the file ends mid-line: truncated?)"
        if tokens[0] == b"FLASER":
            records.append(_parse_flaser(tokens, lineno, where, hint))
            budget.add(len(records[-1].ranges), where)
        elif tokens[0] == b"ROBOTLASER1":
            records.append(_parse_robotlaser1(tokens, lineno, where, hint))
            budget.add(len(records[-1].ranges), where)
        elif len(tokens) >= 3 and tokens[1] in _FRONTLASER_PARAMS:
            params += 1
            if params > limits.active().scans:
                raise ScanError(f"{label}: more than {params - 1} PARAM robot_frontlaser lines, {limits.over('scans')}")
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
        check_lidar_pose("PARAM robot_frontlaser offsets", T_flaser, where=f"{label}: ", error=ScanError)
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
                odom_pose=rec.odom_pose,
                odom_source=_ODOM_SOURCE[rec.kind],
            )
        )
    return scans


def _read_lines(raw: BinaryIO, label: str) -> Iterator[tuple[int, bytes]]:
    """Yield ``(line number, line)`` of the lines `_READ_LINE` picks, in file order.

    The text is read in blocks (`text_blocks`: gunzip, the ``text_bytes`` limit); only
    blocks that hold a keyword are searched, line numbers come from counting newlines.
    A line longer than the ``record_bytes`` limit is refused as it grows. The last line
    keeps its missing newline (a cut file), and is yielded only once the stream ended
    cleanly, so a truncated gzip stream is reported as such.
    """
    limit = limits.active().record_bytes
    tail = b""
    lineno = 0  # lines before ``tail``
    for block in text_blocks(raw, label):
        data = tail + block
        cut = data.rfind(b"\n") + 1
        if cut:
            whole = data[:cut]
            if len(whole) > limit:  # a line within the block may be over the limit too
                ends = np.flatnonzero(np.frombuffer(whole, dtype=np.uint8) == 0x0A)
                lengths = np.diff(ends, prepend=-1)
                longest = int(np.argmax(lengths))
                if lengths[longest] > limit:
                    raise ScanError(f"{label}: line {lineno + longest + 1} has more than {limit} bytes, "
                                    f"{limits.over('record_bytes', 'bytes')}")
            if any(k in whole for k in _KEYWORDS):
                yield from _picked(whole, lineno, limit, label)
            lineno += whole.count(b"\n")
            tail = data[cut:]
        else:
            tail = data
        if len(tail) > limit:
            raise ScanError(
                f"{label}: line {lineno + 1} has more than {limit} bytes, {limits.over('record_bytes', 'bytes')}"
            )
    if tail and any(k in tail for k in _KEYWORDS):
        for number, line in _picked(tail + b"\n", lineno, limit, label):
            yield number, line[:-1]


def _picked(whole: bytes, lineno: int, limit: int, label: str) -> Iterator[tuple[int, bytes]]:
    """The `_READ_LINE` lines of ``whole`` (complete lines; ``lineno`` lines come before it)."""
    text = b"\n" + whole
    counted = 0
    for m in _READ_LINE.finditer(text):
        start = m.start()  # in ``whole``: where the line begins
        lineno += whole.count(b"\n", counted, start)
        counted = start
        end = whole.index(b"\n", start) + 1
        if end - start > limit:
            raise ScanError(
                f"{label}: line {lineno + 1} has more than {limit} bytes, {limits.over('record_bytes', 'bytes')}"
            )
        yield lineno + 1, whole[start:end]
