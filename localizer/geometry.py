"""Planar rigid transforms: poses are ``(x, y, yaw)`` with yaw wrapped to (-pi, pi].

``compose(T_a_b, T_b_c)`` gives ``T_a_c``: the pose of frame c in frame a, i.e. the
transform to parent a from local c.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

Pose = tuple[float, float, float]


def wrap_angle(theta: float) -> float:
    """Wrap an angle to (-pi, pi]."""
    wrapped = math.remainder(theta, 2.0 * math.pi)
    return math.pi if wrapped == -math.pi else wrapped


def wrap_angles(theta: np.ndarray | float) -> np.ndarray:
    """Wrap angles (any shape) to (-pi, pi]."""
    wrapped = np.pi - np.remainder(np.pi - np.asarray(theta, dtype=np.float64), 2.0 * np.pi)
    # the remainder of a tiny negative number rounds to 2π, which would give -π
    out: np.ndarray = np.where(wrapped <= -np.pi, wrapped + 2.0 * np.pi, wrapped)
    return out


def compose(T_a_b: Pose, T_b_c: Pose) -> Pose:
    """Return ``T_a_c = T_a_b * T_b_c``."""
    x, y, th = T_a_b
    c, s = math.cos(th), math.sin(th)
    return (
        x + c * T_b_c[0] - s * T_b_c[1],
        y + s * T_b_c[0] + c * T_b_c[1],
        wrap_angle(th + T_b_c[2]),
    )


def invert(T_a_b: Pose) -> Pose:
    """Return ``T_b_a``."""
    x, y, th = T_a_b
    c, s = math.cos(th), math.sin(th)
    return (-c * x - s * y, s * x - c * y, wrap_angle(-th))


def transform_points(T_a_b: Pose, points_b: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """Map ``(N, 2)`` points from frame b to frame a."""
    x, y, th = T_a_b
    c, s = math.cos(th), math.sin(th)
    R = np.array([[c, -s], [s, c]])
    out: npt.NDArray[np.float64] = points_b @ R.T + np.array([x, y])
    return out


def yaw_to_quaternion(yaw: float) -> tuple[float, float, float, float]:
    """Return ``(x, y, z, w)`` of a rotation by ``yaw`` about +z."""
    return (0.0, 0.0, math.sin(yaw / 2.0), math.cos(yaw / 2.0))


def quaternion_to_yaw(x: float, y: float, z: float, w: float) -> float:
    """Yaw of a quaternion (roll and pitch are ignored, as a planar robot does)."""
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
