"""The checks that configs run on their fields: one helper per rule, naming the field.

Each raises `ConfigError` with the field's name and the bad value, on one line.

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

from .errors import ConfigError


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
