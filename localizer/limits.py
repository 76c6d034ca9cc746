r"""Every limit on what globloc reads and on how much work one search may do, in one place.

A limit is checked *before* the work it bounds: an image's header before it is decoded,
a beam count while the YAML is parsed, a line's length while the log is read. Going over
one is a `LocalizerError` that names the limit and the flag that raises it.

==================  ===========  =======================  ===============================================
limit               default      flag                     bounds
==================  ===========  =======================  ===============================================
``file_bytes``      2 GiB        ``--max-file-bytes``     a scan file or ROS 2 bag folder on disk, an upload
``text_bytes``      128 MiB      ``--max-text-bytes``     the text of a CARMEN log or echo dump, after gunzip
``record_bytes``    16 MiB       ``--max-record-bytes``   one CARMEN line; one YAML document (echo document,
                                                          map YAML, bag ``metadata.yaml``)
``yaml_nodes``      100 000      ``--max-yaml-nodes``     values in one YAML document (an echo document may
                                                          always hold 2 x ``beams`` + 1000)
``image_bytes``     128 MiB      ``--max-image-bytes``    a map image file; its decoded pixels (pixels x
                                                          channels x bytes per sample, from the header)
``cells``           40 000 000   ``--max-cells``          pixels of a map image; cells of its padded
                                                          distance field
``beams``           100 000      ``--max-beams``          beams in one scan
``scans``           100 000      ``--max-scans``          scans in one file (echo documents, CARMEN laser
                                                          lines, bag messages)
``total_beams``     20 000 000   ``--max-total-beams``    beams in all the scans of one file
``chunk_bytes``     64 MiB       ``--max-chunk-bytes``    one chunk of a ROS 1 bag or MCAP file, inflated
                                                          (the size its header claims, and what it really
                                                          inflates to: decompression stops there)
``top_k``           100          ``--max-top-k``          hypotheses one search returns (``--top-k``)
``search_poses``    20 000 000   ``--max-search-poses``   coarse poses of ``--method grid``: positions x
                                                          headings
``headings``        3 600        ``--max-headings``       coarse headings of ``--method grid`` over 360°
                                                          (``--yaw-step`` >= 0.1°)
``cloud_points``    2 000 000    ``--max-cloud-points``   points of one 3-D cloud (a PCD file, a
                                                          ``PointCloud2``); cells of a live ``/map``
                                                          use ``cells``
==================  ===========  =======================  ===============================================

The limits in force are process-wide: `active` returns them, `configure` sets them (the
CLI does, from its flags), `override` changes some for a ``with`` block (tests).

Numbers in the input are also checked against physical bounds, which no flag changes
(`localizer._validate` holds one check per rule):

======================  =====================  =============================================
quantity                bound                  checked in
======================  =====================  =============================================
map resolution          1e-4 .. 100 m          map YAML
coordinate              \|x\|, \|y\| <= 1e7 m  map origin, ``--region``, logged poses, tf
yaw                     \|yaw\| <= 2π          map origin, lidar pose, logged poses
lidar mount             \|x\|, \|y\| <= 100 m  ``--lidar-pose``, ``/tf_static``, ROBOTLASER1
range reading           <= 1000 m              a longer reading is not a valid beam
scan angle_min          \|a\| <= 2π            every scan reader
time stamp              \|t\| <= 1e11 s        every scan reader
σ_r, σ_map              0 .. 10 m              `localizer.model.ModelConfig`
σ_θ                     0 .. 1 rad             `localizer.model.ModelConfig`
truncation, inlier σ    0 .. 100 σ             `localizer.model.ModelConfig`
coarse grid step        0 .. 1000 m            ``--xy-step`` (`GridConfig`)
refinement seeds        1 .. 10 000            ``refine_count`` (`GridConfig`)
greedy dives            0 .. 100 000           ``bnb_dives`` (`BnbConfig`)
frame id                <= 1024 characters     every scan reader
======================  =====================  =============================================

Examples
--------
>>> active().beams
100000
>>> with override(beams=4):
...     active().beams
4
>>> flag("top_k")
'--max-top-k'
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import threading
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

from .errors import ConfigError

KIB = 1024
MIB = 1024 * KIB
GIB = 1024 * MIB


@dataclass(frozen=True)
class Limits:
    """The limits in force (see the module docstring for what each bounds).

    Every field is a positive integer; the flag of field ``name`` is `flag` ``(name)``.
    """

    file_bytes: int = 2 * GIB
    text_bytes: int = 128 * MIB
    record_bytes: int = 16 * MIB
    yaml_nodes: int = 100_000
    image_bytes: int = 128 * MIB
    cells: int = 40_000_000
    beams: int = 100_000
    scans: int = 100_000
    total_beams: int = 20_000_000
    chunk_bytes: int = 64 * MIB
    top_k: int = 100
    search_poses: int = 20_000_000
    headings: int = 3600
    cloud_points: int = 2_000_000

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ConfigError(f"limit {f.name} ({flag(f.name)}) must be an integer >= 1, got {value!r}")

    def echo_nodes(self) -> int:
        """Values allowed in one echo document: ``yaml_nodes``, and at least 2 x ``beams`` + 1000."""
        return max(self.yaml_nodes, 2 * self.beams + 1000)


DEFAULTS = Limits()
"""The limits of a fresh process."""

NAMES: tuple[str, ...] = tuple(f.name for f in dataclasses.fields(Limits))

# --- physical bounds (not settable) ------------------------------------------------------

RESOLUTION_M = (1e-4, 100.0)
"""Smallest and largest map resolution [m per cell]."""

COORDINATE_M = 1e7
"""Largest \\|x\\| or \\|y\\| of a map-frame coordinate [m] (an origin, a region, a logged pose)."""

YAW_RAD = 2.0 * math.pi
"""Largest \\|yaw\\| of an origin, lidar mount or logged pose [rad] (one turn either way)."""

LIDAR_OFFSET_M = 100.0
"""Largest \\|x\\| or \\|y\\| of the lidar in the robot base frame [m]."""

RANGE_M = 1000.0
"""Longest range reading that can be a valid beam [m]."""

ANGLE_MIN_RAD = 2.0 * math.pi
"""Largest \\|angle_min\\| of a scan [rad]."""

TIME_S = 1e11
"""Largest \\|stamp\\| of a scan [s] (about year 5100)."""

SIGMA_R_M = 10.0
"""Largest σ_r [m]."""

SIGMA_THETA_RAD = 1.0
"""Largest σ_θ [rad]."""

SIGMA_MAP_M = 10.0
"""Largest σ_map [m]."""

STEP_M = 1000.0
"""Largest coarse grid step [m]."""

# --- the limits in force -----------------------------------------------------------------

_lock = threading.Lock()
_active = DEFAULTS


def active() -> Limits:
    """The limits in force in this process."""
    return _active


def configure(limits: Limits | None = None, **changes: Any) -> Limits:
    """Set the limits in force: ``limits`` (default: the defaults) with ``changes`` applied.

    Returns the previous limits. Raises `ConfigError` on an unknown name or a bad value.
    """
    global _active
    new = _with(limits or DEFAULTS, changes)
    with _lock:
        previous, _active = _active, new
    return previous


@contextlib.contextmanager
def override(**changes: Any) -> Iterator[Limits]:
    """Change some limits for a ``with`` block (process-wide; meant for tests and scripts)."""
    previous = configure(active(), **changes)
    try:
        yield active()
    finally:
        configure(previous)


def flag(name: str) -> str:
    """The CLI flag that sets limit ``name``: ``top_k`` → ``--max-top-k``."""
    return "--max-" + name.replace("_", "-")


def over(name: str, unit: str = "") -> str:
    """``"over the limit of N [unit] (--max-...)"`` for limit ``name``: the tail of every such message."""
    value = f"{getattr(active(), name)} {unit}" if unit else str(getattr(active(), name))
    return f"over the limit of {value} ({flag(name)})"


def _with(base: Limits, changes: dict[str, Any]) -> Limits:
    unknown = sorted(set(changes) - set(NAMES))
    if unknown:
        raise ConfigError(f"unknown limit {unknown[0]} (known: {', '.join(NAMES)})")
    return dataclasses.replace(base, **changes)
