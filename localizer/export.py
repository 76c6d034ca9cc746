r"""Export a chosen pose for ROS 2: an ``/initialpose`` message and nav2 AMCL parameters.

Everything here is pure text generation; nothing imports ROS. The outputs are:

* `pose_with_covariance_yaml`: the YAML body of a
  ``geometry_msgs/msg/PoseWithCovarianceStamped``, as ``ros2 topic pub`` reads it::

      ros2 topic pub --once /initialpose \
          geometry_msgs/msg/PoseWithCovarianceStamped "$(cat pose.yaml)"

* `ros2_pub_command`: that command on one line, the message in YAML flow style.
* `amcl_initial_pose_yaml`: the ``set_initial_pose`` / ``initial_pose`` snippet for
  ``nav2_params.yaml``, so AMCL starts at the pose without a message.
* `candidate_pose_yaml`: `pose_with_covariance_yaml` of a search candidate, refusing one
  without a valid covariance (the CLI's ``--out`` and the GUI's Export both use it).
* `write_pose_yaml`: saves any of these texts atomically.
* `round_pose` and `round_covariance`: a pose and a covariance cut to what a search
  supports (1 mm, 0.0001 rad, 3 significant digits), so that what a person reads or pastes
  carries no float noise (``4.743270000000001``); `candidate_pose_yaml` writes them so.

Poses are ``T_map_base = (x, y, yaw)`` in the map frame (metres, radians), i.e. the pose
of the robot base in the map: to parent ``map`` from local ``base``.
"""

from __future__ import annotations

import math
import operator
import os
import re
import shlex
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import yaml

from .errors import ExportError
from .fileio import atomic_write
from .geometry import Pose, wrap_angle, yaw_to_quaternion

if TYPE_CHECKING:
    from .candidate import Candidate

#: Indices of x, y and yaw in the row-major 6x6 covariance ``(x, y, z, roll, pitch, yaw)``.
COVARIANCE_INDEX = (0, 1, 5)

#: Variance written for z, roll and pitch: 0.0, as RViz's "2D Pose Estimate" tool sends it.
#: AMCL (ROS 1 and nav2) reads only entries 0, 1, 6, 7 and 35 of the 36 and ignores the rest.
UNUSED_VARIANCE = 0.0

#: Decimals of a written position [m] (1 mm), of a yaw [rad] (0.0001 rad, under 0.01°), and of
#: a quaternion component (1e-6: a yaw within 0.0001°, a norm within 1e-5 of 1).
POSITION_DECIMALS, YAW_DECIMALS, QUATERNION_DECIMALS = 3, 4, 6
#: Significant digits of a written covariance entry (more only when fewer would break it).
COVARIANCE_DIGITS = 3

_FRAME_ID = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_./-]*")
_INT32_MAX = 2**31 - 1
_NSEC_PER_SEC = 1_000_000_000


def yaml_float(value: float) -> str:
    """Shortest text that reads back as the same float, and as a float in YAML 1.1.

    ``repr`` round-trips, but PyYAML (which ``ros2 topic pub`` uses) reads ``1e-09`` as a
    string and ``1`` as an int, so the mantissa always gets a decimal point.
    """
    text = repr(float(value))
    mantissa, sep, exponent = text.partition("e")
    if "." not in mantissa:
        mantissa += ".0"
    if sep and exponent[0] not in "+-":
        exponent = "+" + exponent
    return mantissa + sep + exponent


def _check_pose(pose: Sequence[float]) -> tuple[float, float, float]:
    """Return ``pose`` as three finite floats with yaw wrapped to (-pi, pi]."""
    try:
        values = [float(v) for v in pose]
    except (TypeError, ValueError) as err:
        raise ExportError(f"pose must be three numbers (x, y, yaw), got {pose!r}") from err
    if len(values) != 3:
        raise ExportError(f"pose must be three numbers (x, y, yaw), got {len(values)}: {pose!r}")
    if not all(math.isfinite(v) for v in values):
        raise ExportError(f"pose must be finite, got {tuple(values)!r}")
    return values[0], values[1], wrap_angle(values[2])


def round_pose(pose: Sequence[float]) -> tuple[float, float, float]:
    """``(x, y, yaw)`` rounded to 1 mm and 0.0001 rad, yaw wrapped; checked like every pose.

    A search pins a pose down to millimetres at best, so further digits are noise to the
    reader (and ``-0.0`` becomes ``0.0``).

    >>> round_pose((4.743270000000001, -0.39028399999999997, -0.03856868))
    (4.743, -0.39, -0.0386)
    """
    x, y, yaw = _check_pose(pose)
    return (round(x, POSITION_DECIMALS) + 0.0, round(y, POSITION_DECIMALS) + 0.0, round(yaw, YAW_DECIMALS) + 0.0)


def _significant(value: float, digits: int) -> float:
    return float(f"{value:.{digits}g}") + 0.0


def round_covariance(covariance: Any) -> np.ndarray:
    """A 3x3 covariance with each entry cut to `COVARIANCE_DIGITS` significant digits.

    More digits are kept only where fewer would leave the matrix not positive definite
    (a strongly correlated one); the result is exactly symmetric.

    >>> round_covariance([[2.5000000000000004e-05, 1e-06, 0.0], [1e-06, 1.6e-05, 0.0], [0.0, 0.0, 3.0000000001e-06]])[0]
    array([2.5e-05, 1.0e-06, 0.0e+00])
    """
    cov = _check_covariance(covariance)
    for digits in range(COVARIANCE_DIGITS, 18):
        out = np.vectorize(lambda v, d=digits: _significant(float(v), d))(cov)
        out = 0.5 * (out + out.T)
        try:
            np.linalg.cholesky(out)
        except np.linalg.LinAlgError:
            continue
        result: np.ndarray = out
        return result
    return cov


def _check_covariance(covariance: Any) -> np.ndarray:
    """Return ``covariance`` as an exactly symmetric, positive definite 3x3 float array."""
    try:
        cov = np.array(covariance, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise ExportError(f"covariance must be a 3x3 array of numbers, got {covariance!r}") from err
    if cov.shape != (3, 3):
        raise ExportError(f"covariance must be 3x3 over (x, y, yaw), got shape {cov.shape}")
    if not np.isfinite(cov).all():
        raise ExportError(f"covariance must be finite, got {cov.tolist()}")
    scale = float(np.abs(cov).max())
    if not np.allclose(cov, cov.T, rtol=1e-9, atol=1e-12 * scale):
        raise ExportError(f"covariance must be symmetric, got {cov.tolist()}")
    cov = 0.5 * (cov + cov.T)
    try:
        np.linalg.cholesky(cov)
    except np.linalg.LinAlgError as err:
        eig = np.linalg.eigvalsh(cov).tolist()
        raise ExportError(f"covariance must be positive definite, got eigenvalues {eig}") from err
    out: np.ndarray = cov
    return out


def _check_frame_id(frame_id: str) -> str:
    if not isinstance(frame_id, str) or _FRAME_ID.fullmatch(frame_id) is None:
        raise ExportError(
            "frame_id must be a non-empty tf2 frame name (letters, digits, '_', '.', '-', '/', "
            f"not starting with '/'), got {frame_id!r}"
        )
    return frame_id


def _check_stamp(stamp: tuple[int, int] | None) -> tuple[int, int]:
    if stamp is None:
        return (0, 0)
    try:
        if len(stamp) != 2 or any(isinstance(v, (bool, np.bool_)) for v in stamp):
            raise TypeError
        sec, nanosec = (operator.index(v) for v in stamp)
    except TypeError as err:
        raise ExportError(f"stamp must be (sec, nanosec) integers, got {stamp!r}") from err
    if not 0 <= sec <= _INT32_MAX:
        raise ExportError(f"stamp sec must be in 0..{_INT32_MAX}, got {sec}")
    if not 0 <= nanosec < _NSEC_PER_SEC:
        raise ExportError(f"stamp nanosec must be in 0..{_NSEC_PER_SEC - 1}, got {nanosec}")
    return (sec, nanosec)


def covariance_6x6(covariance: Any) -> list[float]:
    """Embed a 3x3 covariance over ``(x, y, yaw)`` in the 36 row-major ROS entries.

    Parameters
    ----------
    covariance : (3, 3) array_like
        Symmetric positive definite, in m² and rad².

    Returns
    -------
    list of float
        36 values: ``C[i, j]`` at ``6 * k[i] + k[j]`` with ``k = (0, 1, 5)``, i.e. indices
        0, 1, 5 / 6, 7, 11 / 30, 31, 35; z, roll and pitch get `UNUSED_VARIANCE` on the
        diagonal and 0 elsewhere.

    Raises
    ------
    ExportError
        If the matrix is not 3x3, finite, symmetric and positive definite.
    """
    cov = _check_covariance(covariance)
    out = np.zeros((6, 6))
    for axis in (2, 3, 4):
        out[axis, axis] = UNUSED_VARIANCE
    idx = np.array(COVARIANCE_INDEX)
    out[np.ix_(idx, idx)] = cov
    return [float(v) for v in out.ravel()]


def pose_with_covariance_yaml(
    pose: Pose,
    covariance: Any,
    frame_id: str = "map",
    stamp: tuple[int, int] | None = None,
    rounded: bool = False,
) -> str:
    """YAML body of a ``geometry_msgs/msg/PoseWithCovarianceStamped`` for ``/initialpose``.

    Parameters
    ----------
    pose : (x, y, yaw)
        ``T_map_base``: the robot base in ``frame_id``, metres and radians. Yaw is wrapped
        to (-pi, pi] and written as the quaternion ``(0, 0, sin(yaw/2), cos(yaw/2))``.
    covariance : (3, 3) array_like
        Covariance over ``(x, y, yaw)``; see `covariance_6x6` for where it goes.
    frame_id : str, optional
        ``header.frame_id``; nav2 AMCL rejects any other than its ``global_frame_id``
        (``map`` by default).
    stamp : (sec, nanosec), optional
        ``header.stamp``. The default ``(0, 0)`` makes AMCL use the latest transform.
    rounded : bool, optional
        Write the pose (`round_pose`), its quaternion (`QUATERNION_DECIMALS`) and the
        covariance (`round_covariance`) rounded to what a search supports, as every
        export of a candidate does; by default every float is written exactly.

    Returns
    -------
    str
        Block-style YAML; floats are written with ``repr`` precision and always as floats.

    Raises
    ------
    ExportError
        On a non-finite pose, a bad covariance, an empty or malformed ``frame_id``, or a
        stamp outside int32 seconds / 0..999999999 nanoseconds.

    Notes
    -----
    AMCL keeps only the x-y block and the yaw variance (entries 0, 1, 6, 7, 35); the x-yaw
    and y-yaw correlations are written but dropped by it.
    """
    x, y, yaw = round_pose(pose) if rounded else _check_pose(pose)
    cov = covariance_6x6(round_covariance(covariance) if rounded else covariance)
    frame = _check_frame_id(frame_id)
    sec, nanosec = _check_stamp(stamp)
    qx, qy, qz, qw = yaw_to_quaternion(yaw)
    if rounded:
        qx, qy, qz, qw = (round(float(q), QUATERNION_DECIMALS) + 0.0 for q in (qx, qy, qz, qw))
    f = yaml_float
    rows = [", ".join(f(v) for v in cov[i : i + 6]) for i in range(0, 36, 6)]
    covariance_text = "[\n    " + ",\n    ".join(rows) + "]"
    return (
        "header:\n"
        "  stamp:\n"
        f"    sec: {sec}\n"
        f"    nanosec: {nanosec}\n"
        f'  frame_id: "{frame}"\n'
        "pose:\n"
        "  pose:\n"
        "    position:\n"
        f"      x: {f(x)}\n"
        f"      y: {f(y)}\n"
        f"      z: {f(0.0)}\n"
        "    orientation:\n"
        f"      x: {f(qx)}\n"
        f"      y: {f(qy)}\n"
        f"      z: {f(qz)}\n"
        f"      w: {f(qw)}\n"
        f"  covariance: {covariance_text}\n"
    )


def candidate_pose_yaml(
    candidate: Candidate, label: str = "the candidate", frame_id: str = "map", stamp: tuple[int, int] | None = None
) -> str:
    """`pose_with_covariance_yaml` of a search candidate, rounded; what every export of a pose writes.

    Raises
    ------
    ExportError
        When the candidate has no valid covariance (its Hessian was not positive
        definite: a pose not pinned down in some direction), named by ``label``.
    """
    if candidate.covariance is None or not candidate.covariance_ok:
        reason = candidate.covariance_note or "Hessian not positive definite"
        raise ExportError(f"{label} has no covariance ({reason})")
    return pose_with_covariance_yaml(candidate.pose, candidate.covariance, frame_id, stamp, rounded=True)


def amcl_initial_pose_yaml(pose: Pose) -> str:
    """nav2 AMCL parameters that start the filter at ``pose``, for ``nav2_params.yaml``.

    Parameters
    ----------
    pose : (x, y, yaw)
        ``T_map_base`` in AMCL's global frame, metres and radians (yaw wrapped).

    Returns
    -------
    str
        ``amcl: ros__parameters: {set_initial_pose: true, initial_pose: {x, y, z, yaw}}``
        in block style. Every value is written as a float, since nav2 declares them as
        doubles and rejects an integer parameter. Rename the top key if AMCL runs under
        another node name; merge it into the existing ``amcl`` section otherwise.

    Raises
    ------
    ExportError
        On a pose that is not three finite numbers.
    """
    x, y, yaw = _check_pose(pose)
    f = yaml_float
    return (
        "amcl:\n"
        "  ros__parameters:\n"
        "    set_initial_pose: true\n"
        "    initial_pose:\n"
        f"      x: {f(x)}\n"
        f"      y: {f(y)}\n"
        f"      z: {f(0.0)}\n"
        f"      yaw: {f(yaw)}\n"
    )


def ros2_pub_command(yaml_text: str) -> str:
    """One-line shell command that publishes a pose message once on ``/initialpose``.

    Parameters
    ----------
    yaml_text : str
        A message as `pose_with_covariance_yaml` writes it (any YAML mapping with
        ``header`` and ``pose`` is accepted).

    Returns
    -------
    str
        ``ros2 topic pub --once /initialpose geometry_msgs/msg/PoseWithCovarianceStamped
        '<message in YAML flow style>'``, quoted with `shlex` for POSIX shells.

    Raises
    ------
    ExportError
        If ``yaml_text`` is not a YAML mapping with ``header`` and ``pose``.
    """
    try:
        doc = yaml.safe_load(yaml_text)
    except yaml.YAMLError as err:
        raise ExportError(f"pose message is not valid YAML ({err})") from err
    if not isinstance(doc, dict) or not {"header", "pose"} <= doc.keys():
        raise ExportError(
            "pose message must be a YAML mapping with 'header' and 'pose', "
            f"got {type(doc).__name__}"
        )
    flow = yaml.safe_dump(
        doc, default_flow_style=True, sort_keys=False, width=math.inf, allow_unicode=False
    ).strip()
    return shlex.join(
        [
            "ros2",
            "topic",
            "pub",
            "--once",
            "/initialpose",
            "geometry_msgs/msg/PoseWithCovarianceStamped",
            flow,
        ]
    )


def write_pose_yaml(path: str | os.PathLike[str], yaml_text: str) -> Path:
    """Write ``yaml_text`` (UTF-8, ending in a newline) to ``path`` atomically.

    Readers see the old file or the new one, never a mix. Only a regular file is
    written: a device or other special file is refused, a symlink is written through
    to its target, a missing folder is created (see `localizer.fileio`).

    Raises
    ------
    OutputError
        If ``path`` is not to be written (a device, FIFO, socket, folder, symlink loop).
    ExportError
        If the file cannot be written; the previous content, if any, is left as it was.
    """
    if not isinstance(yaml_text, str):
        raise ExportError(f"{path}: pose YAML must be text, got {type(yaml_text).__name__}")
    if not yaml_text.endswith("\n"):
        yaml_text += "\n"
    try:
        return atomic_write(path, yaml_text.encode("utf-8"))
    except OSError as err:
        raise ExportError(f"{path}: cannot write pose file ({err.strerror or err})") from err
