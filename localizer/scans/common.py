"""What every format reader shares: the `ScanRead` result and the checks of a `LaserScan`.

Each reader builds its scans with `_make_scan` (the field checks all formats need),
collects doubtful-but-usable findings as one-line warnings, and returns a `ScanRead`;
`read_scans` then applies `_require_valid`.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any, overload

import numpy as np

from .. import limits
from .._validate import check_lidar_pose, check_pose, check_stamp
from ..errors import ScanError
from .laserscan import LaserScan
from .source import Format, _check_beams

_MAX_FRAME_ID = 1024
"""Longest frame id accepted (a tf frame name is a short identifier)."""

_COUNT_TOLERANCE = 1.5
"""Beams by which ``len(ranges)`` may differ from ``(angle_max - angle_min) / inc + 1``."""


@dataclass(frozen=True)
class ScanRead(Sequence[LaserScan]):
    """The scans read from one source, with the warnings about them.

    It is a sequence of its scans: ``len``, indexing, slicing (a slice gives a
    ``list[LaserScan]``), iteration and unpacking work as on a list.

    Attributes
    ----------
    scans : tuple of LaserScan
        In file order.
    warnings : tuple of str
        One line each, about doubtful but usable input: a ``len(ranges)`` that does not
        match ``angle_max``, a tilted lidar or an unconnected frame in ``/tf_static``, some
        scans without a valid beam. Empty when all is well.
    format : Format
        The format the scans were read as (`Format.BAG_DIR` when a bag folder was read,
        also when it was named by its ``metadata.yaml`` or one of its storage files).
    source : str
        How the source is named in messages: the path as given, or the upload's name.
    """

    scans: tuple[LaserScan, ...]
    warnings: tuple[str, ...]
    format: Format
    source: str

    def __len__(self) -> int:
        return len(self.scans)

    @overload
    def __getitem__(self, index: int) -> LaserScan: ...

    @overload
    def __getitem__(self, index: slice) -> list[LaserScan]: ...

    def __getitem__(self, index: int | slice) -> LaserScan | list[LaserScan]:
        if isinstance(index, slice):
            return list(self.scans[index])
        return self.scans[index]

    def __iter__(self) -> Iterator[LaserScan]:
        return iter(self.scans)


def _require_valid(read: ScanRead) -> ScanRead:
    """Raise when no scan has a valid beam; add a warning when only some have none."""
    scans = read.scans
    empty = sum(1 for s in scans if not s.valid.any())
    if empty == len(scans):
        raise ScanError(
            f"{read.source}: no valid ranges in any of the {len(scans)} scans (all readings are "
            "inf/NaN or outside [range_min, range_max])"
        )
    if empty:
        warning = f"{read.source}: {empty} of {len(scans)} scans have no valid ranges"
        return dataclasses.replace(read, warnings=(*read.warnings, warning))
    return read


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
    if abs(angle_min) > limits.ANGLE_MIN_RAD * (1.0 + 1e-9):
        raise ScanError(f"{where}: angle_min is {angle_min!r} rad, beyond ±2π (degrees?)")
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
    frame_id = extra.get("frame_id")
    if isinstance(frame_id, str) and len(frame_id) > _MAX_FRAME_ID:
        raise ScanError(f"{where}: frame_id of {len(frame_id)} characters, more than {_MAX_FRAME_ID}")
    stamp = extra.get("stamp")
    if stamp is not None:
        check_stamp("stamp", stamp, where=f"{where}: ", error=ScanError)
    for key, check in (("T_base_lidar", check_lidar_pose), ("reference_pose", check_pose), ("odom_pose", check_pose)):
        if extra.get(key) is not None:
            check(key, extra[key], where=f"{where}: ", error=ScanError)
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
