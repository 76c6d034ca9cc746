"""The checks that configs and loaders run on numbers: one helper per rule, naming the field.

Each raises `ConfigError` (or the ``error`` class a loader passes, with its ``where``
prefix) with the field's name and the bad value, on one line. The physical bounds they
check against are documented in `localizer.limits`.

Examples
--------
>>> check_positive("xy_step", 0.25)
>>> check_positive("xy_step", 0.0)
Traceback (most recent call last):
...
localizer.errors.ConfigError: xy_step must be > 0, got 0.0
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NoReturn

from . import limits
from .errors import ConfigError, LocalizerError, shown


def check_positive(name: str, value: float) -> None:
    """``value`` is finite and > 0."""
    if not (math.isfinite(value) and value > 0):
        raise ConfigError(f"{name} must be > 0, got {value}")


def check_non_negative(name: str, value: float) -> None:
    """``value`` is finite and >= 0."""
    if not (math.isfinite(value) and value >= 0):
        raise ConfigError(f"{name} must be a finite value >= 0, got {value}")


def check_int_range(name: str, value: int, low: int, high: int | None = None) -> None:
    """``low <= value`` (and ``<= high`` when given)."""
    if high is None:
        if value < low:
            raise ConfigError(f"{name} must be >= {low}, got {value}")
    elif not low <= value <= high:
        raise ConfigError(f"{name} must lie in {low}..{high}, got {value}")


def check_range(name: str, value: float, low: float, high: float, low_open: bool = False) -> None:
    """``low <= value <= high`` (``low < value`` with ``low_open``)."""
    above = value > low if low_open else value >= low
    if not (above and value <= high):
        bracket = "(" if low_open else "["
        raise ConfigError(f"{name} must lie in {bracket}{low:g}, {high:g}], got {value}")


def check_choice(name: str, value: str, choices: tuple[str, ...] | list[str]) -> None:
    """``value`` is one of ``choices``."""
    if value not in choices:
        raise ConfigError(f"{name} must be one of {', '.join(choices)}, got {value!r}")


# --- physical bounds (the values are documented in `localizer.limits`) -------------------


_YAW_MAX = limits.YAW_RAD * (1.0 + 1e-12)


def _fail(error: type[LocalizerError], where: str, text: str) -> NoReturn:
    raise error(f"{where}{text}")


def check_resolution(
    name: str, value: float, *, where: str = "", error: type[LocalizerError] = ConfigError
) -> None:
    """A map resolution: finite, > 0 and within `limits.RESOLUTION_M` [m]."""
    if not math.isfinite(value):
        _fail(error, where, f"{name} must be finite, got {value!r}")
    if value <= 0:
        _fail(error, where, f"{name} must be > 0, got {value!r}")
    low, high = limits.RESOLUTION_M
    if not low <= value <= high:
        _fail(error, where, f"{name} must lie in [{low:g}, {high:g}] m per cell, got {value!r}")


def check_coordinate(
    name: str, value: float, *, where: str = "", error: type[LocalizerError] = ConfigError
) -> None:
    """A map-frame coordinate: finite and within ± `limits.COORDINATE_M` [m]."""
    if not math.isfinite(value):
        _fail(error, where, f"{name} must be finite, got {value!r}")
    if abs(value) > limits.COORDINATE_M:
        bound = limits.COORDINATE_M
        _fail(error, where, f"{name} must lie in [{-bound:g}, {bound:g}] m, got {value!r}")


def check_yaw(name: str, value: float, *, where: str = "", error: type[LocalizerError] = ConfigError) -> None:
    """An angle in radians: finite and within ± `limits.YAW_RAD` (one turn either way)."""
    if not math.isfinite(value):
        _fail(error, where, f"{name} must be finite, got {value!r}")
    if abs(value) > _YAW_MAX:
        hint = " (radians, not degrees?)" if abs(value) <= 360.0 else ""
        _fail(error, where, f"{name} must lie in [-2π, 2π] rad, got {value!r}{hint}")


def check_pose(
    name: str,
    pose: Sequence[float],
    *,
    offset_m: float = limits.COORDINATE_M,
    where: str = "",
    error: type[LocalizerError] = ConfigError,
) -> tuple[float, float, float]:
    """A pose ``(x, y, yaw)``: three finite numbers, ``|x|, |y| <= offset_m``, `check_yaw`.

    Returns the pose as three floats.
    """
    try:
        if len(pose) != 3:
            raise TypeError
        x, y, yaw = float(pose[0]), float(pose[1]), float(pose[2])
    except (TypeError, ValueError, OverflowError):
        _fail(error, where, f"{name} must be three numbers x y yaw, got {shown(pose)}")
    if abs(x) <= offset_m and abs(y) <= offset_m and abs(yaw) <= _YAW_MAX:  # the common case, quickly
        return x, y, yaw
    values = (x, y, yaw)
    if not all(math.isfinite(v) for v in values):
        _fail(error, where, f"{name} must be three finite numbers x y yaw, got {shown(values)}")
    if abs(x) > offset_m or abs(y) > offset_m:
        _fail(error, where, f"{name} x and y must lie in [{-offset_m:g}, {offset_m:g}] m, got {shown(values)}")
    check_yaw(f"{name} yaw", yaw, where=where, error=error)
    return x, y, yaw


def check_lidar_pose(
    name: str, pose: Sequence[float], *, where: str = "", error: type[LocalizerError] = ConfigError
) -> tuple[float, float, float]:
    """A lidar mount ``T_base_lidar``: `check_pose` within `limits.LIDAR_OFFSET_M` of the base."""
    return check_pose(name, pose, offset_m=limits.LIDAR_OFFSET_M, where=where, error=error)


def check_region(name: str, region: Sequence[float]) -> None:
    """``(xmin, ymin, xmax, ymax)``: finite, ordered, each within ± `limits.COORDINATE_M`."""
    if len(region) != 4:
        raise ConfigError(f"{name} must be XMIN YMIN XMAX YMAX, got {shown(region)}")
    xmin, ymin, xmax, ymax = region
    if not all(math.isfinite(v) for v in region) or xmin >= xmax or ymin >= ymax:
        raise ConfigError(
            f"{name} must be XMIN YMIN XMAX YMAX with XMIN < XMAX and YMIN < YMAX, got {shown(region)}"
        )
    for v in region:
        check_coordinate(f"{name} bound", v)


def check_sigma(name: str, value: float, high: float, unit: str) -> None:
    """A noise σ: finite, >= 0 and <= ``high`` (`limits.SIGMA_R_M` and the like)."""
    if not (math.isfinite(value) and value >= 0):
        raise ConfigError(f"{name} must be a finite value >= 0, got {value}")
    if value > high:
        raise ConfigError(f"{name} must lie in [0, {high:g}] {unit}, got {value!r}")


def check_stamp(name: str, value: float, *, where: str = "", error: type[LocalizerError] = ConfigError) -> None:
    """A time stamp [s]: finite and within ± `limits.TIME_S`."""
    if not math.isfinite(value) or abs(value) > limits.TIME_S:
        _fail(error, where, f"{name} must be a finite time within ±{limits.TIME_S:g} s, got {value!r}")
