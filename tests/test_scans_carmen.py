"""Tests for `localizer.scans.carmen`: CARMEN ``FLASER``/``ROBOTLASER1`` logs.

Every input is built in ``tmp_path``, except the ``realdata`` logs of ``../shared/data``.
"""

from __future__ import annotations

import gzip
import math
from pathlib import Path
from unittest import mock

import numpy as np
import pytest

from localizer import limits
from localizer.errors import ScanError, format_error
from localizer.geometry import compose, invert
from localizer.scans import Format, read_carmen, read_scans, source
from tests.test_scans_echo import no_python_warnings, write

DATA = Path(__file__).parent.parent.parent / "shared" / "data"
DEG = math.pi / 180.0


def flaser(ranges: list[float], pose: tuple[float, float, float], ts: str = "12.5") -> str:
    r = " ".join(f"{v:.2f}" for v in ranges)
    p = " ".join(repr(float(v)) for v in pose)
    return f"FLASER {len(ranges)} {r} {p} {p} 1000.0 host {ts}\n"


def robotlaser1(
    ranges: list[float],
    laser: tuple[float, float, float],
    robot: tuple[float, float, float],
    remissions: tuple[float, ...] = (),
    maxrange: float = 80.0,
    res: float = 0.5,
) -> str:
    r = " ".join(f"{v:.2f}" for v in ranges)
    rem = " ".join(f"{v:g}" for v in remissions)
    lp = " ".join(repr(float(v)) for v in laser)
    rp = " ".join(repr(float(v)) for v in robot)
    return (
        f"ROBOTLASER1 0 -1.570796 3.150447 {res} {maxrange} 0.01 0 {len(ranges)} {r} "
        f"{len(remissions)} {rem} {lp} {rp} 0.1 0.0 0.5 0.3 0.0 1000.0 b21 42.5\n"
    ).replace("  ", " ")


HEADER = (
    "# CARMEN Logfile\n# message formats defined: PARAM SYNC ODOM FLASER\n"
    "PARAM robot_rearlaser_offset 0.0 nohost 0\n"
)


def test_flaser_odd_beams_angles_pose_stamp(tmp_path: Path) -> None:
    text = HEADER + "ODOM 0 0 0 0 0 0 0.1 pippo 0.1\n" + flaser([1, 2, 3, 4, 5], (1.0, 2.0, 0.5))
    text += "NEFF 90.1 0 pippo 0\n" + flaser([1, 2, 3, 4, 5], (1.5, 2.0, 7.0), ts="bad")
    scans = read_carmen(write(tmp_path, "odd.log", text))
    assert len(scans) == 2
    np.testing.assert_allclose(scans[0].angles, np.array([-90, -45, 0, 45, 90]) * DEG)
    np.testing.assert_array_equal(scans[0].ranges, [1, 2, 3, 4, 5])
    assert scans[0].reference_pose == (1.0, 2.0, 0.5)
    assert scans[1].reference_pose == pytest.approx((1.5, 2.0, 7.0 - 2 * math.pi))
    assert scans[0].stamp == 12.5
    assert scans[1].stamp == 1000.0  # logger_ts unparsable -> ipc_ts
    assert scans[0].T_base_lidar is None  # no robot_frontlaser_offset PARAM
    assert scans[0].source.endswith("odd.log:5")


def test_flaser_even_beams_carmen_style(tmp_path: Path) -> None:
    (scan,) = read_carmen(write(tmp_path, "even.log", flaser([1, 2, 3, 4], (0, 0, 0))))
    np.testing.assert_allclose(scan.angles, np.array([-90, -45, 0, 45]) * DEG)


def test_flaser_frontlaser_offset(tmp_path: Path) -> None:
    text = "PARAM robot_frontlaser_offset -0.04 1.0 merci 1.0\n" + flaser([1, 2, 3], (0, 0, 0))
    (scan,) = read_carmen(write(tmp_path, "off.log", text))
    assert scan.T_base_lidar == (-0.04, 0.0, 0.0)


def test_flaser_saturation_rule(tmp_path: Path) -> None:
    sat = 81.91
    lines = flaser([0.0, 1.0, sat, 80.0, 2.0], (0, 0, 0)) + flaser(
        [sat, 3.0, sat, 1.5, 2.0], (0, 0, 0)
    )
    scans = read_carmen(write(tmp_path, "sat.log", lines))
    assert scans[0].range_max == math.nextafter(sat, 0.0)
    assert 0.0 < scans[0].range_min < 1e-300
    # zero and 81.91 dropped, the real 80.0 reading kept
    np.testing.assert_array_equal(scans[0].valid, [False, True, False, True, True])
    np.testing.assert_array_equal(scans[1].valid, [False, True, False, True, True])


def test_flaser_no_saturation_keeps_everything(tmp_path: Path) -> None:
    # the maximum occurs twice, but fewer times than the readings just below it
    lines = flaser([9.5, 10.0, 9.8, 9.7, 10.0], (0, 0, 0)) + flaser(
        [9.1, 9.2, 2.0, 1.0, 3.0], (0, 0, 0)
    )
    scans = read_carmen(write(tmp_path, "nosat.log", lines))
    assert scans[0].range_max == 10.0
    assert scans[0].valid.all()


def test_robotlaser1(tmp_path: Path) -> None:
    robot = (2.0, 1.0, math.pi / 2)
    laser = (2.0, 1.25, math.pi / 2 + 0.1)
    text = robotlaser1([1.0, 81.91, 2.0, 81.91], laser, robot, remissions=(0.5, 0.6, 0.7, 0.8))
    text += robotlaser1([81.91, 81.91, 2.0, 3.0], laser, robot)
    scans = read_carmen(write(tmp_path, "rl.log", text))
    scan = scans[0]
    np.testing.assert_allclose(scan.angles, -1.570796 + 0.5 * np.arange(4))
    assert scan.reference_pose == pytest.approx(robot)
    assert scan.T_base_lidar == pytest.approx((0.25, 0.0, 0.1))
    assert scan.T_base_lidar == pytest.approx(compose(invert(robot), laser))
    assert scan.range_max == 80.0  # declared maxrange caps the 81.91 saturation
    np.testing.assert_array_equal(scan.valid, [True, False, True, False])
    assert scan.stamp == 42.5


def test_carmen_gzip_by_magic_not_name(tmp_path: Path) -> None:
    content = gzip.compress((HEADER + flaser([1, 2, 3], (0, 0, 0))).encode())
    assert len(read_carmen(write(tmp_path, "log.txt", content))) == 1
    assert len(read_scans(write(tmp_path, "plain.gz", HEADER + flaser([1, 2, 3], (0, 0, 0))))) == 1


@pytest.mark.parametrize(
    ("line", "message"),
    [
        ("FLASER 3 1.0 2.0 0 0 0 0 0 0 1.0 host 1.0\n", r"line 2: FLASER with 3 beams needs 14"),
        ("FLASER 3 1.0 x 3.0 0 0 0 0 0 0 1.0 h 1.0\n", r"line 2: FLASER field 4 is not a number"),
        ("FLASER three 1.0\n", r"line 2: FLASER field 2 is not a count"),
        ("FLASER 1 1.0 0 0 0 0 0 0 1.0 host 1.0\n", r"line 2: FLASER with 1 beams"),
        ("FLASER 3 1 2 3 0 nan 0 0 0 0 1.0 host 1.0\n", r"line 2: FLASER pose is not finite"),
        ("FLASER 3 1 2 3 0 0 0 0 0 0 a host b\n", r"line 2: FLASER has no numeric timestamp"),
        ("ROBOTLASER1 0 -1.5 3.1 0.5 80 0.01 0 2 1.0 2.0 0 0 0\n", r"line 2: ROBOTLASER1 .*26"),
        ("PARAM robot_frontlaser_offset abc nohost 0\n", r"line 2: PARAM field 3"),
    ],
)
def test_carmen_malformed_line(tmp_path: Path, line: str, message: str) -> None:
    path = write(tmp_path, "bad.log", flaser([1, 2, 3], (0, 0, 0)) + line)
    with pytest.raises(ScanError, match=message):
        read_carmen(path)


def test_robotlaser1_zero_increment(tmp_path: Path) -> None:
    path = write(tmp_path, "rl.log", robotlaser1([1.0, 2.0], (0, 0, 0), (0, 0, 0), res=0.0))
    with pytest.raises(ScanError, match=r"line 1: angle_increment is 0.0"):
        read_carmen(path)


def test_carmen_truncated_plain(tmp_path: Path) -> None:
    text = flaser([1, 2, 3], (0, 0, 0)) * 3
    with pytest.raises(ScanError, match=r"line 3: .*truncated"):
        read_carmen(write(tmp_path, "cut.log", text[:-12]))


def test_carmen_truncated_gzip(tmp_path: Path) -> None:
    content = gzip.compress((flaser([1, 2, 3], (0, 0, 0)) * 200).encode())
    path = write(tmp_path, "cut.log.gz", content[: len(content) // 2])
    with pytest.raises(ScanError, match="truncated or corrupt gzip"):
        read_carmen(path)
    with pytest.raises(ScanError, match="truncated or corrupt gzip"):
        read_scans(path)


def test_carmen_without_laser_lines(tmp_path: Path) -> None:
    path = write(tmp_path, "odom.log", HEADER + "ODOM 0 0 0 0 0 0 0.1 pippo 0.1\n")
    with pytest.raises(ScanError, match="no FLASER or ROBOTLASER1 lines"):
        read_scans(path)


def test_carmen_result_has_format_and_no_warnings(tmp_path: Path) -> None:
    path = write(tmp_path, "two.log", flaser([1, 2, 3], (0, 0, 0)) * 2)
    with no_python_warnings():
        result = read_carmen(path)
    assert result.format is Format.CARMEN and result.source == str(path)
    assert result.warnings == ()


# --------------------------------------------------------------------------------------
# Real data (../shared/data)

REAL = [
    ("logs/radish_gmapping_corrected/intel-corrected.log.gz", 910, 180, 81.83, 0.0),
    ("logs/radish_gmapping_corrected/aces-corrected.log.gz", 440, 180, 50.0, 0.0),
    ("logs/radish_gmapping_corrected/csail-corrected.log.gz", 406, 361, 81.91, 0.0),
    ("logs/radish_gmapping_corrected/freiburg-079-corrected.log.gz", 4791, 360, 81.91, -0.04),
    ("logs/csail_robotlaser1_robotmapping_course/csail.log", 686, 361, 80.0, 0.0),
]


@pytest.mark.realdata
@pytest.mark.parametrize(("name", "count", "beams", "saturation", "offset"), REAL)
def test_real_logs(name: str, count: int, beams: int, saturation: float, offset: float) -> None:
    if not DATA.is_dir():
        pytest.skip(f"{DATA} not present")
    scans = read_scans(DATA / name)
    assert len(scans) == count
    assert {len(s.ranges) for s in scans} == {beams}
    assert all(s.reference_pose is not None for s in scans)
    assert scans[0].T_base_lidar == (offset, 0.0, 0.0)
    valid = np.concatenate([s.valid for s in scans])
    kept = np.concatenate([s.ranges[s.valid] for s in scans])
    assert kept.max() < saturation
    assert 0.95 < valid.mean() < 0.995  # only the no-return readings are dropped
    assert scans[0].angle_min == pytest.approx(-math.pi / 2, abs=1e-6)
    span = scans[0].angles[-1] - scans[0].angles[0]
    assert span == pytest.approx(math.pi if beams % 2 else math.pi - math.pi / beams, abs=1e-3)


# --- hostile input: limits first, one line ----------------------------------------------


@pytest.mark.parametrize("block", [3, 50, 1 << 20])
def test_reading_in_small_blocks_gives_the_same_scans(tmp_path: Path, block: int) -> None:
    text = HEADER + "PARAM robot_frontlaser_offset 0.1 nohost 0\n# FLASER in a comment\n"
    text += "  FLASER 3 1 2 3 0 0 0 0 0 0 1.0 h 1.0\n" + flaser([1, 2, 3, 4, 5], (1.0, 2.0, 0.5)) * 3
    text += robotlaser1([1.0, 2.0, 3.0], (0.2, 0, 0), (0, 0, 0)) + "FLASER 3 1 2 3 0 0 0 0 0 0 1.0 h 1.0"
    path = write(tmp_path, "run.log.gz", gzip.compress(text.encode()))
    whole = read_carmen(path)
    with mock.patch.object(source, "TEXT_BLOCK", block):
        part = read_carmen(path)
    assert [s.source for s in part] == [s.source for s in whole] == [f"{path}:{n}" for n in (6, 7, 8, 9, 10, 11)]
    assert all(a.ranges.tobytes() == b.ranges.tobytes() and a.T_base_lidar == b.T_base_lidar
               for a, b in zip(part, whole, strict=True))


@pytest.mark.parametrize(
    ("text", "limit", "message"),
    [
        (flaser([1, 2, 3], (0, 0, 0)) * 5, {"scans": 3}, r"more than 3 scans in one file.*\(--max-scans\)"),
        (flaser([1, 2, 3], (0, 0, 0)) * 5, {"total_beams": 10}, r"more than 10 beams.*\(--max-total-beams\)"),
        ("# " + "x" * 500 + "\n" + flaser([1, 2, 3], (0, 0, 0)), {"record_bytes": 100},
         r"line 1 has more than 100 bytes.*\(--max-record-bytes\)"),
        ("# comment\n" * 100 + flaser([1, 2, 3], (0, 0, 0)), {"text_bytes": 500}, r"\(--max-text-bytes\)"),
        ("PARAM robot_frontlaser_offset 0.1 h 0\n" * 5 + flaser([1, 2, 3], (0, 0, 0)), {"scans": 3},
         r"more than 3 PARAM robot_frontlaser lines"),
        ("FLASER 99999999 1 2\n", {}, r"line 1: 99999999 beams in one scan, over the limit of 100000"),
    ],
)
def test_carmen_limits(tmp_path: Path, text: str, limit: dict[str, int], message: str) -> None:
    path = write(tmp_path, "big.log", text)
    with limits.override(**limit), pytest.raises(ScanError, match=message):
        read_scans(path)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("", "empty file"),
        (flaser([1, 2, 3], (1e300, 0, 0)), r"line 1: reference_pose x and y must lie in \[-1e\+07, 1e\+07\] m"),
        (flaser([1, 2, 3], (0, 0, 0), ts="1e300"), "stamp must be a finite time"),
        (flaser([1e300, 1e300, 1e300], (0, 0, 0)), "no valid ranges in any of the 1 scans"),
        (flaser([math.nan] * 3, (0, 0, 0)), "no valid ranges in any of the 1 scans"),
        (robotlaser1([1.0, 2.0], (500.0, 0, 0), (0, 0, 0)), r"ROBOTLASER1 laser pose on the robot x and y"),
        ("PARAM robot_frontlaser_offset 1e300 h 0\n" + flaser([1, 2, 3], (0, 0, 0)),
         "PARAM robot_frontlaser offsets x and y must lie in"),
        ("FLASER 3 1 2 \x1b[2J 0 0 0 0 0 0 1.0 h 1.0\n", r"field 5 is not a number: '\\x1b\[2J'"),
    ],
)
def test_carmen_hostile_values(tmp_path: Path, text: str, message: str) -> None:
    path = write(tmp_path, "bad.log", text)
    with pytest.raises(ScanError, match=message) as info:
        read_scans(path)
    assert "\n" not in format_error(info.value)


def test_a_gzip_bomb_is_refused_early(tmp_path: Path) -> None:
    """3 GiB of comments in a 4 MB gzip: refused at the text limit, without reading it all."""
    from tests.test_hostile_files import gzip_repeat

    path = write(tmp_path, "bomb.log.gz", gzip_repeat(b"# comment, no laser here\n" * 40_000, 3 << 30))
    with limits.override(text_bytes=32 << 20), pytest.raises(ScanError, match="decompressed data has more than"):
        read_scans(path)
