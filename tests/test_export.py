"""Tests of localizer.export: /initialpose YAML, the ros2 command, AMCL params, writing."""

from __future__ import annotations

import math
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from rosbags.interfaces import Nodetype
from rosbags.typesys import Stores, get_typestore

from localizer import export
from localizer.errors import ExportError, LocalizerError, OutputError
from localizer.export import (
    amcl_initial_pose_yaml,
    candidate_pose_yaml,
    covariance_6x6,
    pose_with_covariance_yaml,
    ros2_pub_command,
    write_pose_yaml,
)
from localizer.fileio import TEMP_SUFFIX, atomic_write, check_target
from localizer.geometry import quaternion_to_yaw, wrap_angle
from localizer.hypotheses import Candidate

MSG = "geometry_msgs/msg/PoseWithCovarianceStamped"
COV = np.array(
    [
        [0.25, 0.02, 0.01],
        [0.02, 0.16, -0.005],
        [0.01, -0.005, 0.0685],
    ]
)
# Where each (i, j) of the 3x3 must land in the 36 entries.
PLACED = {
    (0, 0): 0, (0, 1): 1, (0, 2): 5,
    (1, 0): 6, (1, 1): 7, (1, 2): 11,
    (2, 0): 30, (2, 1): 31, (2, 2): 35,
}  # fmt: skip


def _angle_diff(a: float, b: float) -> float:
    return abs(math.remainder(a - b, 2.0 * math.pi))


# --- the message -------------------------------------------------------------------------


def test_every_field_parses_back() -> None:
    text = pose_with_covariance_yaml((1.25, -3.5, 0.8), COV, frame_id="map", stamp=(17, 42))
    doc = yaml.safe_load(text)
    assert set(doc) == {"header", "pose"}
    assert doc["header"] == {"stamp": {"sec": 17, "nanosec": 42}, "frame_id": "map"}
    assert set(doc["pose"]) == {"pose", "covariance"}
    pose = doc["pose"]["pose"]
    assert pose["position"] == {"x": 1.25, "y": -3.5, "z": 0.0}
    q = pose["orientation"]
    assert set(q) == {"x", "y", "z", "w"}
    assert q["x"] == 0.0 and q["y"] == 0.0
    assert q["z"] == math.sin(0.4) and q["w"] == math.cos(0.4)
    cov = doc["pose"]["covariance"]
    assert len(cov) == 36
    assert all(type(v) is float for v in cov)
    for (i, j), k in PLACED.items():
        assert cov[k] == COV[i, j]
    for k in set(range(36)) - set(PLACED.values()):
        expected = export.UNUSED_VARIANCE if k in (14, 21, 28) else 0.0
        assert cov[k] == expected
    assert np.array_equal(np.reshape(cov, (6, 6)), np.reshape(cov, (6, 6)).T)


def test_defaults_are_map_frame_and_zero_stamp() -> None:
    doc = yaml.safe_load(pose_with_covariance_yaml((0.0, 0.0, 0.0), np.eye(3)))
    assert doc["header"] == {"stamp": {"sec": 0, "nanosec": 0}, "frame_id": "map"}
    assert doc["pose"]["pose"]["orientation"] == {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}


@pytest.mark.parametrize(
    "value", [1e-9, 1e20, -2.5e-300, 123456789.0, 0.1 + 0.2, 5e-324, -0.0, 1.0 / 3.0]
)
def test_floats_round_trip_and_stay_floats_in_yaml_1_1(value: float) -> None:
    # PyYAML (used by `ros2 topic pub`) reads "1e-09" as a string: the writer must not.
    text = pose_with_covariance_yaml((value, 2.0, 0.0), np.eye(3) * 0.5)
    doc = yaml.safe_load(text)
    x = doc["pose"]["pose"]["position"]["x"]
    assert type(x) is float
    assert x == value and math.copysign(1.0, x) == math.copysign(1.0, value)
    assert export.yaml_float(value) == export.yaml_float(x)


def test_frame_id_that_looks_like_a_yaml_keyword_stays_a_string() -> None:
    for frame in ("true", "null", "1", "odom", "robot1/map", "map.v2-b"):
        doc = yaml.safe_load(pose_with_covariance_yaml((0.0, 0.0, 0.0), np.eye(3), frame))
        assert doc["header"]["frame_id"] == frame


@pytest.mark.parametrize("store", [Stores.ROS2_HUMBLE, Stores.ROS2_JAZZY])
def test_matches_the_real_message_definition(store: Stores) -> None:
    typestore = get_typestore(store)
    text = pose_with_covariance_yaml((4.5, -1.0, -2.9), COV, stamp=(1_700_000_000, 999_999_999))
    doc = yaml.safe_load(text)
    msg = _build(typestore, MSG, doc)
    raw = typestore.serialize_cdr(msg, MSG)
    back = typestore.deserialize_cdr(raw, MSG)
    assert back.header.stamp.sec == 1_700_000_000
    assert back.header.stamp.nanosec == 999_999_999
    assert back.header.frame_id == "map"
    assert back.pose.pose.position.x == 4.5
    assert back.pose.pose.position.y == -1.0
    assert (
        _angle_diff(
            quaternion_to_yaw(
                back.pose.pose.orientation.x,
                back.pose.pose.orientation.y,
                back.pose.pose.orientation.z,
                back.pose.pose.orientation.w,
            ),
            -2.9,
        )
        < 1e-12
    )
    assert back.pose.covariance.shape == (36,)
    assert np.array_equal(back.pose.covariance, doc["pose"]["covariance"])


def _build(typestore: Any, typename: str, value: Any) -> Any:
    """Build a rosbags message from a parsed dict; every field must be present, none extra."""
    _, fields = typestore.fielddefs[typename]
    assert isinstance(value, dict), typename
    assert set(value) == {name for name, _ in fields}, typename
    kwargs: dict[str, Any] = {}
    for name, (nodetype, detail) in fields:
        item = value[name]
        if nodetype == Nodetype.NAME:
            kwargs[name] = _build(typestore, detail, item)
        elif nodetype == Nodetype.BASE:
            kwargs[name] = _base(detail[0], item, f"{typename}.{name}")
        elif nodetype == Nodetype.ARRAY:
            (sub_type, sub_detail), length = detail
            assert sub_type == Nodetype.BASE and sub_detail[0] == "float64"
            assert isinstance(item, list) and len(item) == length, f"{typename}.{name}"
            assert all(type(v) is float for v in item)
            kwargs[name] = np.array(item, dtype=np.float64)
        else:
            raise AssertionError(f"unexpected field kind {nodetype} in {typename}.{name}")
    return typestore.types[typename](**kwargs)


def _base(type_name: str, item: Any, where: str) -> Any:
    if type_name == "float64":
        assert type(item) is float, where
    elif type_name == "int32":
        assert type(item) is int and -(2**31) <= item < 2**31, where
    elif type_name == "uint32":
        assert type(item) is int and 0 <= item < 2**32, where
    elif type_name == "string":
        assert isinstance(item, str), where
    else:
        raise AssertionError(f"unexpected base type {type_name} at {where}")
    return item


@pytest.mark.parametrize(
    "yaw",
    [
        math.pi,
        -math.pi,
        math.nextafter(math.pi, 0.0),
        -math.nextafter(math.pi, 0.0),
        math.pi - 1e-9,
        -math.pi + 1e-9,
        3.14,
        -3.14,
        3.0 * math.pi,
        0.0,
        1e-12,
    ],
)
def test_quaternion_yaw_round_trip_near_pi(yaw: float) -> None:
    doc = yaml.safe_load(pose_with_covariance_yaml((0.0, 0.0, yaw), np.eye(3)))
    q = doc["pose"]["pose"]["orientation"]
    assert abs(q["x"] ** 2 + q["y"] ** 2 + q["z"] ** 2 + q["w"] ** 2 - 1.0) < 1e-12
    assert q["w"] >= 0.0  # yaw is wrapped to (-pi, pi] first: one canonical quaternion
    back = quaternion_to_yaw(q["x"], q["y"], q["z"], q["w"])
    assert _angle_diff(back, yaw) < 1e-12


def test_covariance_6x6_layout() -> None:
    cov = np.reshape(covariance_6x6(COV), (6, 6))
    assert np.array_equal(cov[np.ix_([0, 1, 5], [0, 1, 5])], COV)
    mask = np.ones((6, 6), dtype=bool)
    mask[np.ix_([0, 1, 5], [0, 1, 5])] = False
    assert np.all(cov[mask] == np.diag([0.0, 0.0, *[export.UNUSED_VARIANCE] * 3, 0.0])[mask])


def test_nearly_symmetric_covariance_is_symmetrised() -> None:
    cov = COV.copy()
    cov[0, 1] += 1e-15
    out = np.reshape(covariance_6x6(cov), (6, 6))
    assert out[0, 1] == out[1, 0]


# --- bad input ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("pose", "match"),
    [
        ((math.nan, 0.0, 0.0), "pose must be finite"),
        ((0.0, math.inf, 0.0), "pose must be finite"),
        ((0.0, 0.0, -math.inf), "pose must be finite"),
        ((0.0, 0.0), "three numbers"),
        ((0.0, 0.0, 0.0, 0.0), "three numbers"),
        (("a", 0.0, 0.0), "three numbers"),
        (None, "three numbers"),
    ],
)
def test_bad_pose(pose: Any, match: str) -> None:
    with pytest.raises(ExportError, match=match):
        pose_with_covariance_yaml(pose, np.eye(3))
    with pytest.raises(ExportError, match=match):
        amcl_initial_pose_yaml(pose)


@pytest.mark.parametrize(
    ("cov", "match"),
    [
        (np.diag([1.0, 1.0, -1.0]), "positive definite"),
        (np.zeros((3, 3)), "positive definite"),
        (np.diag([1.0, 1.0, 0.0]), "positive definite"),
        (np.array([[1.0, 2.0, 0.0], [2.0, 1.0, 0.0], [0.0, 0.0, 1.0]]), "positive definite"),
        (np.array([[1.0, 0.5, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]), "symmetric"),
        (np.diag([1.0, math.nan, 1.0]), "finite"),
        (np.diag([1.0, math.inf, 1.0]), "finite"),
        (np.eye(2), r"3x3.*\(2, 2\)"),
        (np.eye(6), r"3x3.*\(6, 6\)"),
        (np.ones(9), r"3x3.*\(9,\)"),
        ([[1.0, 0.0], [0.0, 1.0, 0.0]], "3x3"),
        ("abc", "3x3"),
    ],
)
def test_bad_covariance(cov: Any, match: str) -> None:
    with pytest.raises(ExportError, match=match):
        pose_with_covariance_yaml((0.0, 0.0, 0.0), cov)


@pytest.mark.parametrize("frame_id", ["", " map", "map frame", "/map", 'ma"p', "map\n", None])
def test_bad_frame_id(frame_id: Any) -> None:
    with pytest.raises(ExportError, match="frame_id"):
        pose_with_covariance_yaml((0.0, 0.0, 0.0), np.eye(3), frame_id=frame_id)


@pytest.mark.parametrize(
    ("stamp", "match"),
    [
        ((0, 1_000_000_000), "nanosec"),
        ((0, -1), "nanosec"),
        ((-1, 0), "sec"),
        ((2**31, 0), "sec"),
        ((1.5, 0), r"\(sec, nanosec\) integers"),
        ((True, 0), r"\(sec, nanosec\) integers"),
        ((1,), r"\(sec, nanosec\) integers"),
        (5, r"\(sec, nanosec\) integers"),
    ],
)
def test_bad_stamp(stamp: Any, match: str) -> None:
    with pytest.raises(ExportError, match=match):
        pose_with_covariance_yaml((0.0, 0.0, 0.0), np.eye(3), stamp=stamp)


def test_numpy_integer_stamp_is_accepted() -> None:
    doc = yaml.safe_load(
        pose_with_covariance_yaml((0.0, 0.0, 0.0), np.eye(3), stamp=(np.int64(3), np.uint32(4)))
    )
    assert doc["header"]["stamp"] == {"sec": 3, "nanosec": 4}


def test_export_error_is_a_localizer_error() -> None:
    assert issubclass(ExportError, LocalizerError)


# --- a search candidate ------------------------------------------------------------------


def _candidate(covariance: Any, ok: bool, note: str = "") -> Candidate:
    return Candidate(pose=(1.25, -3.5, 0.8), cost=12.0, probability=0.9, inlier_fraction=0.95,
                     covariance=covariance, covariance_ok=ok, covariance_note=note)


def test_candidate_pose_yaml_is_the_message_of_its_pose_and_covariance() -> None:
    cand = _candidate(COV, True)
    assert candidate_pose_yaml(cand) == pose_with_covariance_yaml(cand.pose, COV, "map", None, rounded=True)
    text = candidate_pose_yaml(cand, "candidate #2", frame_id="world", stamp=(17, 42))
    assert text == pose_with_covariance_yaml(cand.pose, COV, frame_id="world", stamp=(17, 42), rounded=True)
    doc = yaml.safe_load(text)
    assert doc["header"]["frame_id"] == "world"
    assert doc["pose"]["covariance"][35] == COV[2, 2]


def test_a_candidate_exports_without_float_noise() -> None:
    """What a search gives (``4.743270000000001``) is written to 1 mm, 0.0001 rad, 3 digits."""
    cov = np.array([[2.0000000000000004e-05, 3.3333333333e-07, 1.0000000001e-07],
                    [3.3333333333e-07, 1.6000000000000003e-05, -5.55555555e-08],
                    [1.0000000001e-07, -5.55555555e-08, 3.0461741978670857e-06]])
    cand = Candidate(pose=(4.743270000000001, -0.39028399999999997, 2.9012345678), cost=1.0, probability=1.0,
                     inlier_fraction=0.9, covariance=cov, covariance_ok=True)
    text = candidate_pose_yaml(cand)
    for line in (text, ros2_pub_command(text)):
        for number in re.findall(r"-?\d+\.\d+(?:e[-+]\d+)?", line):
            mantissa = number.split("e")[0].lstrip("-")
            assert len(mantissa.replace(".", "").lstrip("0")) <= 7, number  # no 15-digit noise
    doc = yaml.safe_load(text)
    pos, q = doc["pose"]["pose"]["position"], doc["pose"]["pose"]["orientation"]
    assert (pos["x"], pos["y"]) == (4.743, -0.39)
    assert _angle_diff(quaternion_to_yaw(q["x"], q["y"], q["z"], q["w"]), 2.9012) < 1e-5
    assert doc["pose"]["covariance"][0] == 2e-05 and doc["pose"]["covariance"][35] == 3.05e-06
    np.linalg.cholesky(np.reshape(doc["pose"]["covariance"], (6, 6))[np.ix_([0, 1, 5], [0, 1, 5])])


def test_rounding_keeps_a_strongly_correlated_covariance_positive_definite() -> None:
    a = 1.0 / 3.0
    cov = np.array([[a, a * 0.99999, 0.0], [a * 0.99999, a, 0.0], [0.0, 0.0, 1e-4]])
    np.linalg.cholesky(export.round_covariance(cov))


@pytest.mark.parametrize(
    "covariance, ok, note, match",
    [
        (None, False, "J is flat along x", r"^candidate #2 has no covariance \(J is flat along x\)$"),
        (None, False, "", r"^candidate #2 has no covariance \(Hessian not positive definite\)$"),
        (COV, False, "", r"candidate #2 has no covariance"),  # flagged, whatever it holds
        (None, True, "", r"candidate #2 has no covariance"),
    ],
)
def test_candidate_without_a_valid_covariance_is_refused(covariance: Any, ok: bool, note: str, match: str) -> None:
    with pytest.raises(ExportError, match=match):
        candidate_pose_yaml(_candidate(covariance, ok, note), "candidate #2")
    with pytest.raises(ExportError, match="^the candidate has no covariance"):
        candidate_pose_yaml(_candidate(covariance, ok, note))


# --- AMCL parameters ---------------------------------------------------------------------


def test_amcl_initial_pose_yaml() -> None:
    doc = yaml.safe_load(amcl_initial_pose_yaml((3.0, -7.0, 4.0)))
    assert doc == {
        "amcl": {
            "ros__parameters": {
                "set_initial_pose": True,
                "initial_pose": {"x": 3.0, "y": -7.0, "z": 0.0, "yaw": wrap_angle(4.0)},
            }
        }
    }
    params = doc["amcl"]["ros__parameters"]["initial_pose"]
    assert all(type(v) is float for v in params.values())  # nav2 declares doubles


def test_amcl_yaw_is_wrapped_to_pi() -> None:
    doc = yaml.safe_load(amcl_initial_pose_yaml((0.0, 0.0, -math.pi)))
    assert doc["amcl"]["ros__parameters"]["initial_pose"]["yaw"] == math.pi


# --- the shell command -------------------------------------------------------------------


def test_ros2_pub_command_is_one_line_and_parses_back() -> None:
    text = pose_with_covariance_yaml((1e-9, -2.0, 3.1), COV, frame_id="robot_1/map")
    command = ros2_pub_command(text)
    assert "\n" not in command
    args = shlex.split(command)
    assert args[:6] == [
        "ros2",
        "topic",
        "pub",
        "--once",
        "/initialpose",
        "geometry_msgs/msg/PoseWithCovarianceStamped",
    ]
    assert len(args) == 7
    assert args[6].startswith("{") and args[6].endswith("}")
    assert yaml.safe_load(args[6]) == yaml.safe_load(text)


@pytest.mark.parametrize("frame_id", ["map", "true"])  # "true" is dumped as 'true'
def test_ros2_pub_command_survives_a_real_shell(tmp_path: Path, frame_id: str) -> None:
    # A fake `ros2` on PATH records the argv that a POSIX shell hands it.
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    out = tmp_path / "argv.yaml"
    fake = bin_dir / "ros2"
    fake.write_text(
        f"#!{sys.executable}\nimport sys, yaml\n"
        f"open({str(out)!r}, 'w').write(yaml.safe_dump(sys.argv[1:]))\n"
    )
    fake.chmod(0o755)
    text = pose_with_covariance_yaml((0.5, 0.25, -math.pi), COV, frame_id, stamp=(1, 2))
    env = {**os.environ, "PATH": f"{bin_dir}{os.pathsep}{os.environ.get('PATH', '')}"}
    subprocess.run(["sh", "-c", ros2_pub_command(text)], check=True, env=env, timeout=20)
    argv = yaml.safe_load(out.read_text())
    assert argv[-2] == MSG
    assert yaml.safe_load(argv[-1]) == yaml.safe_load(text)
    assert yaml.safe_load(argv[-1])["header"]["frame_id"] == frame_id


@pytest.mark.parametrize("text", ["", "- a\n- b\n", "header: {}\n", "a: [1, 2\n", "42\n"])
def test_ros2_pub_command_rejects_non_messages(text: str) -> None:
    with pytest.raises(ExportError, match="pose message"):
        ros2_pub_command(text)


# --- writing -----------------------------------------------------------------------------


def test_write_pose_yaml(tmp_path: Path) -> None:
    text = pose_with_covariance_yaml((1.0, 2.0, 3.0), COV)
    target = tmp_path / "sub" / "pose.yaml"
    assert write_pose_yaml(target, text) == target
    assert target.read_text(encoding="utf-8") == text
    assert sorted(p.name for p in target.parent.iterdir()) == ["pose.yaml"]


def test_write_pose_yaml_adds_final_newline(tmp_path: Path) -> None:
    target = write_pose_yaml(tmp_path / "p.yaml", "a: 1")
    assert target.read_bytes() == b"a: 1\n"


@pytest.mark.parametrize("fail_in", ["replace", "fsync"])
def test_failed_write_keeps_the_old_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, fail_in: str
) -> None:
    target = tmp_path / "pose.yaml"
    old = pose_with_covariance_yaml((1.0, 1.0, 1.0), np.eye(3))
    target.write_text(old, encoding="utf-8")

    def boom(*args: object) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, fail_in, boom)
    new = pose_with_covariance_yaml((9.0, 9.0, 2.0), COV) * 1000
    with pytest.raises(ExportError, match=r"pose\.yaml: cannot write pose file"):
        write_pose_yaml(target, new)
    monkeypatch.undo()
    assert target.read_text(encoding="utf-8") == old
    assert sorted(p.name for p in tmp_path.iterdir()) == ["pose.yaml"]  # no temp file left


def test_write_pose_yaml_rejects_bytes(tmp_path: Path) -> None:
    with pytest.raises(ExportError, match="must be text"):
        write_pose_yaml(tmp_path / "p.yaml", b"a: 1\n")  # type: ignore[arg-type]


# --- --out writes only regular files (localizer.fileio) ----------------------------------


def _pose_text() -> str:
    return pose_with_covariance_yaml((1.0, 2.0, 3.0), COV)


def test_refuses_special_files(tmp_path: Path) -> None:
    import socket

    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    sock_path = tmp_path / "sock"
    sock = socket.socket(socket.AF_UNIX)
    sock.bind(str(sock_path))
    try:
        for path, kind in ((fifo, "a FIFO"), (sock_path, "a socket"), (tmp_path, "a folder")):
            with pytest.raises(OutputError, match=f"not a regular file but {kind}"):
                write_pose_yaml(path, _pose_text())
    finally:
        sock.close()
    assert fifo.exists() and not fifo.is_file()  # untouched
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fifo", "sock"]  # and no temp file


@pytest.mark.parametrize("device", ["/dev/null", "/dev/zero", "/dev/stdout", "/proc/self/status"])
def test_refuses_devices_without_writing(device: str) -> None:
    with pytest.raises(OutputError, match="not a regular file"):
        check_target(device)  # the check alone: a test must never risk replacing /dev/null


def test_symlink_is_written_through(tmp_path: Path) -> None:
    target = tmp_path / "real" / "pose.yaml"
    target.parent.mkdir()
    target.write_text("old\n")
    link = tmp_path / "link.yaml"
    link.symlink_to(target)
    assert write_pose_yaml(link, _pose_text()) == link
    assert link.is_symlink() and target.read_text() == _pose_text()
    dangling = tmp_path / "new.yaml"
    dangling.symlink_to(tmp_path / "real" / "fresh.yaml")
    write_pose_yaml(dangling, _pose_text())
    assert (tmp_path / "real" / "fresh.yaml").read_text() == _pose_text()


def test_symlink_to_a_device_a_missing_folder_or_itself_is_refused(tmp_path: Path) -> None:
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    to_fifo = tmp_path / "to_fifo"
    to_fifo.symlink_to(fifo)
    with pytest.raises(OutputError, match=r"a FIFO \(the symlink points to"):
        write_pose_yaml(to_fifo, _pose_text())
    to_dev = tmp_path / "to_null"
    to_dev.symlink_to("/dev/null")
    with pytest.raises(OutputError, match="character device"):
        check_target(to_dev)
    nowhere = tmp_path / "nowhere"
    nowhere.symlink_to(tmp_path / "missing" / "p.yaml")
    with pytest.raises(OutputError, match="points into a missing folder"):
        write_pose_yaml(nowhere, _pose_text())
    loop = tmp_path / "loop"
    loop.symlink_to(loop)
    with pytest.raises(OutputError, match="symlink loop"):
        write_pose_yaml(loop, _pose_text())


def test_missing_folder_is_created_and_said(tmp_path: Path) -> None:
    out = tmp_path / "a" / "b" / "pose.yaml"
    assert check_target(out).missing_folder == tmp_path / "a" / "b"
    with pytest.raises(OutputError, match="does not exist"):
        atomic_write(out, b"x", create_parents=False)
    atomic_write(out, b"x")
    assert out.read_bytes() == b"x" and check_target(out).missing_folder is None


def test_stale_temporaries_are_removed(tmp_path: Path) -> None:
    done = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    dead = int(done.stdout)
    target = tmp_path / "pose.yaml"
    stale = tmp_path / f".pose.yaml.{dead}.abc123{TEMP_SUFFIX}"
    old = tmp_path / f".pose.yaml.{os.getppid()}.def456{TEMP_SUFFIX}"
    live = tmp_path / f".pose.yaml.{os.getpid()}.ghi789{TEMP_SUFFIX}"
    other = tmp_path / f".other.yaml.{dead}.jkl000{TEMP_SUFFIX}"
    for path in (stale, old, live, other):
        path.write_text("half")
    os.utime(old, (0, 0))
    write_pose_yaml(target, _pose_text())
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["pose.yaml", live.name, other.name])


def test_a_killed_write_leaves_the_old_file_and_its_temporary_is_cleaned(tmp_path: Path) -> None:
    target = tmp_path / "pose.yaml"
    target.write_text("old\n")
    code = (
        "import os, sys, time\n"
        "from localizer import fileio\n"
        "os.fsync = lambda fd: (print('writing', flush=True), time.sleep(60))\n"
        f"fileio.atomic_write({str(target)!r}, b'new' * 1000)\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True,
                            cwd=Path(__file__).resolve().parent.parent)
    assert proc.stdout is not None and proc.stdout.readline() == "writing\n"
    proc.kill()
    proc.wait()
    proc.stdout.close()
    left = [p.name for p in tmp_path.iterdir() if p.name.endswith(TEMP_SUFFIX)]
    assert len(left) == 1 and target.read_text() == "old\n"
    write_pose_yaml(target, _pose_text())
    assert sorted(p.name for p in tmp_path.iterdir()) == ["pose.yaml"]
    assert target.read_text() == _pose_text()


def test_a_full_disk_keeps_the_old_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    target = tmp_path / "pose.yaml"
    target.write_text("old\n")
    real_fdopen = os.fdopen

    class Full:
        def __init__(self, fd: int) -> None:
            self.file = real_fdopen(fd, "wb")

        def __enter__(self) -> Full:
            return self

        def __exit__(self, *exc: object) -> None:
            self.file.close()

        def write(self, data: bytes) -> int:
            self.file.write(data[: len(data) // 2])
            raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "fdopen", lambda fd, mode: Full(fd))
    with pytest.raises(ExportError, match=r"pose\.yaml: cannot write pose file \(No space left on device\)"):
        write_pose_yaml(target, _pose_text())
    monkeypatch.undo()
    assert target.read_text() == "old\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["pose.yaml"]
