"""The flags that several ``globloc`` commands share: the model and search flags, the limits,
and angles with an optional unit (`angle_in`); each flag's help says its unit and default.
"""

from __future__ import annotations

import argparse
import math
import re
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

from . import limits
from ._validate import check_lidar_pose
from .choices import CALIBRATIONS, LOSSES, METHODS
from .errors import ConfigError, one_line, shown

if TYPE_CHECKING:
    from .settings import Settings


def _count(text: str) -> int:
    """A limit's value: a positive integer (``_`` allowed, as in ``20_000_000``)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


#: What each limit bounds, for its flag's help (the table of `localizer.limits` says more).
_LIMIT_HELP = {
    "file_bytes": "bytes of a scan file or bag folder on disk",
    "text_bytes": "bytes of a CARMEN log or echo dump's text, after gunzip",
    "record_bytes": "bytes of one CARMEN line or YAML document",
    "yaml_nodes": "values in one YAML document",
    "image_bytes": "bytes of a map image file",
    "cells": "cells of a map image or its padded distance field",
    "beams": "beams in one scan",
    "scans": "scans in one file",
    "total_beams": "beams in all the scans of one file",
    "chunk_bytes": "bytes of one bag chunk, inflated",
    "top_k": "hypotheses one search returns",
    "search_poses": "coarse poses of --method grid",
    "headings": "coarse headings of --method grid over 360°",
    "cloud_points": "points of one 3-D cloud",
}


def add_limit_args(p: argparse.ArgumentParser) -> None:
    """The ``--max-*`` flags, one per limit of `localizer.limits` (``serve`` adds them too)."""
    g = p.add_argument_group("limits (see localizer/limits.py)")
    for name in limits.NAMES:
        what = _LIMIT_HELP.get(name, name.replace("_", " "))
        g.add_argument(limits.flag(name), dest=f"limit_{name}", type=_count, default=None, metavar="N",
                       help=f"most {what} ({getattr(limits.DEFAULTS, name)})")


_ANGLE = re.compile(r"(?P<value>.*?)\s*(?P<unit>deg|°|rad)?", re.IGNORECASE)


def angle_in(default_unit: str) -> Callable[[str], float]:
    """An argparse type: an angle in ``default_unit`` (``"deg"`` or ``"rad"``), or with its own unit.

    ``90``, ``90deg``, ``90°`` and ``1.5708rad`` are all accepted; the value comes back in
    the flag's own unit, so that a script written before the suffixes reads as before.

    >>> angle_in("deg")("1.5707963267948966rad"), angle_in("rad")("180deg") == math.pi
    (90.0, True)
    """

    def parse(text: str) -> float:
        match = _ANGLE.fullmatch(text.strip())
        try:
            value = float(match["value"]) if match else float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not an angle: {one_line(text, 40)!r} (a number, "
                                             f"optionally with deg or rad; {default_unit} without)") from None
        unit = (match["unit"] or default_unit).lower() if match else default_unit
        unit = "deg" if unit == "°" else unit
        if unit == default_unit:
            return value
        return math.degrees(value) if default_unit == "deg" else math.radians(value)

    parse.__name__ = f"angle ({default_unit})"
    return parse


def _lidar_pose(values: Sequence[str]) -> tuple[float, float, float]:
    """``--lidar-pose X Y YAW``: metres, metres, and an angle in rad unless it says deg."""
    try:
        x, y = float(values[0]), float(values[1])
    except ValueError:
        raise ConfigError(f"--lidar-pose X and Y must be numbers [m], got {shown(list(values[:2]))}") from None
    try:
        yaw = angle_in("rad")(values[2])
    except argparse.ArgumentTypeError as err:
        raise ConfigError(f"--lidar-pose YAW: {err}") from None
    return check_lidar_pose("--lidar-pose", (x, y, yaw))


def apply_limit_args(args: argparse.Namespace) -> None:
    """Put the ``--max-*`` flags of ``args`` in force (`localizer.limits.configure`)."""
    changes = {name: getattr(args, f"limit_{name}", None) for name in limits.NAMES}
    limits.configure(**{k: v for k, v in changes.items() if v is not None})


def _add_model_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("observation model")
    g.add_argument("--sigma-r", type=float, default=None, metavar="M", help="range noise [m] (0.03)")
    g.add_argument("--sigma-theta", type=angle_in("rad"), default=None, metavar="ANGLE",
                   help="beam angle noise [rad; or say 0.3deg] (0.005)")
    g.add_argument("--sigma-map", type=float, default=None, metavar="M", help="map uncertainty [m] (0.05)")
    g.add_argument("--loss", choices=tuple(LOSSES), default=None,
                   help="how a point's distance to the nearest wall is scored: truncated (a quadratic capped "
                        "for outliers, default), gaussian (no cap) or mixture (gaussian plus a uniform outlier term)")
    s = p.add_argument_group("search")
    s.add_argument("--method", choices=METHODS, default=None,
                   help="search method: bnb (exact branch and bound, default) or grid (coarse grid + refinement)")
    s.add_argument("--region", type=float, nargs=4, metavar=("XMIN", "YMIN", "XMAX", "YMAX"),
                   help="search only poses inside this box of the map frame [m] (default: the whole map)")
    s.add_argument("--top-k", type=int, default=None, metavar="K", help="hypotheses to return (5)")
    s.add_argument("--levels", type=int, default=None, metavar="N",
                   help="refinement levels, --method grid only (5)")
    s.add_argument("--xy-step", type=float, default=None, metavar="M",
                   help="coarse grid step [m], --method grid only (0.25)")
    s.add_argument("--yaw-step", type=angle_in("deg"), default=None, metavar="ANGLE",
                   help="coarse heading step [deg; or say 0.07rad], --method grid only (4)")
    v = p.add_argument_group("ranking and verdicts")
    v.add_argument("--rank-pool", type=int, default=None, metavar="N",
                   help="distinct poses the ray model re-ranks (16); 0: J alone ranks")
    v.add_argument("--calibration", choices=CALIBRATIONS, default=None,
                   help="covariance: cells (kappa H^-1, default), neff, or none (H^-1)")
    v.add_argument("--no-stack-check", action="store_true",
                   help="stack several scans without checking that the robot stood still")
    v.add_argument("--stationary", action="store_true",
                   help="stack the scans as taken standing still even when their odometry shows a drive")


def _settings(args: argparse.Namespace) -> Settings:
    """The `Settings` of the model and search flags (unset flags keep the defaults)."""
    from .settings import Settings

    options = {
        "sigma_r": args.sigma_r,
        "sigma_theta": args.sigma_theta,
        "sigma_map": args.sigma_map,
        "loss": args.loss,
        "method": args.method,
        "region": tuple(args.region) if args.region else None,
        "top_k": args.top_k,
        "levels": args.levels,
        "xy_step": args.xy_step,
        "yaw_step": math.radians(args.yaw_step) if args.yaw_step is not None else None,
        "rank_pool": args.rank_pool,
        "calibration": args.calibration,
        "stack_enabled": False if args.no_stack_check else None,
        "drive_stationary": True if args.stationary else None,
    }
    return Settings.from_options(**{k: v for k, v in options.items() if v is not None})
