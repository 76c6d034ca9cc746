"""Tests for `localizer.scans.echo`: the ``ros2 topic echo`` YAML reader and writer.

Every input is built in ``tmp_path``. The helpers here (`echo_doc`, `write`,
`no_python_warnings`, `has_warning`) are shared by the other ``test_scans_*`` modules.
"""

from __future__ import annotations

import contextlib
import gzip
import io
import math
import re
import warnings
from collections.abc import Iterator
from pathlib import Path
from unittest import mock

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from localizer import limits
from localizer.errors import ScanError, format_error
from localizer.scans import LaserScan, ScanRead, read_echo_yaml, read_scans, source, to_echo_yaml
from localizer.scans.documents import chunks


@contextlib.contextmanager
def no_python_warnings() -> Iterator[None]:
    """Fail when the block emits any Python warning (readers return warnings as values)."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        yield
    assert [str(w.message) for w in caught] == []


def has_warning(result: ScanRead, pattern: str) -> bool:
    """Whether one of the returned warnings matches ``pattern`` (as ``pytest.warns(match=)``)."""
    return any(re.search(pattern, w) for w in result.warnings)


def echo_doc(
    ranges: list[str],
    *,
    ros1: bool = False,
    flow: bool = False,
    sec: int = 1700000000,
    nsec: int = 250000000,
    frame: str = "laser",
    angle_min: str = "-1.0",
    angle_max: str | None = "1.0",
    increment: str = "0.5",
    range_min: str = "0.1",
    range_max: str = "10.0",
    intensities: bool = True,
    end: str = "---\n",
) -> str:
    """One echo document as ``ros2 topic echo`` (or ``rostopic echo``) prints it."""
    if ros1:
        head = (
            f"header: \n  seq: 7\n  stamp: \n    secs: {sec}\n    nsecs: {nsec}\n"
            f'  frame_id: "{frame}"\n'
        )
    else:
        head = f"header:\n  stamp:\n    sec: {sec}\n    nanosec: {nsec}\n  frame_id: {frame}\n"
    body = f"angle_min: {angle_min}\n"
    if angle_max is not None:
        body += f"angle_max: {angle_max}\n"
    body += (
        f"angle_increment: {increment}\ntime_increment: 0.0\nscan_time: 0.1\n"
        f"range_min: {range_min}\nrange_max: {range_max}\n"
    )
    if flow or ros1:
        body += f"ranges: [{', '.join(ranges)}]\n"
    else:
        body += "ranges:\n" + "".join(f"- {r}\n" for r in ranges)
    if intensities:
        body += "intensities: []\n"
    return head + body + end


FIVE = ["1.0", ".inf", "2.5", ".nan", "-.inf"]


def write(tmp_path: Path, name: str, text: str | bytes) -> Path:
    path = tmp_path / name
    path.write_bytes(text.encode() if isinstance(text, str) else text)
    return path


def test_echo_ros2_block_lists_several_documents(tmp_path: Path) -> None:
    text = echo_doc(FIVE) + echo_doc(["0.05", "3.0", "12.0", "4.0", "5.0"], sec=1700000001, nsec=5)
    scans = read_echo_yaml(write(tmp_path, "scan.yaml", text))
    assert len(scans) == 2
    first, second = scans
    np.testing.assert_array_equal(first.ranges[[0, 2]], [1.0, 2.5])
    assert first.ranges[1] == math.inf and math.isnan(first.ranges[3])
    assert first.ranges[4] == -math.inf
    np.testing.assert_allclose(first.angles, [-1.0, -0.5, 0.0, 0.5, 1.0])
    assert (first.range_min, first.range_max) == (0.1, 10.0)
    assert first.stamp == pytest.approx(1700000000.25)
    assert first.frame_id == "laser"
    assert first.T_base_lidar is None and first.reference_pose is None
    np.testing.assert_array_equal(first.valid, [True, False, True, False, False])
    # 0.05 < range_min and 12.0 > range_max are filtered
    np.testing.assert_array_equal(second.valid, [False, True, False, True, True])
    assert second.stamp == pytest.approx(1700000001.0, abs=1e-6)


def test_echo_ros2_flow_list_once_and_no_intensities(tmp_path: Path) -> None:
    text = echo_doc(FIVE, flow=True, intensities=False)
    (scan,) = read_echo_yaml(write(tmp_path, "once.txt", text))
    assert scan.ranges[0] == 1.0 and scan.ranges[1] == math.inf


def test_echo_without_final_separator_is_one_document(tmp_path: Path) -> None:
    (scan,) = read_echo_yaml(write(tmp_path, "one.yaml", echo_doc(FIVE, end="")))
    assert len(scan.ranges) == 5


def test_echo_ros1_rostopic(tmp_path: Path) -> None:
    ranges = ["1.0", "inf", "2.5", "nan", "-inf"]
    text = echo_doc(ranges, ros1=True, sec=12, nsec=500000000, frame="/base_laser")
    text += echo_doc(ranges, ros1=True, sec=13, nsec=0)
    scans = read_echo_yaml(write(tmp_path, "ros1.yaml", text))
    assert [s.stamp for s in scans] == [12.5, 13.0]
    assert scans[0].frame_id == "/base_laser"
    assert scans[0].ranges[1] == math.inf and math.isnan(scans[0].ranges[3])
    assert scans[0].ranges[4] == -math.inf


def test_echo_skips_other_documents(tmp_path: Path) -> None:
    text = "data: hello\n---\n" + echo_doc(FIVE) + "pose:\n  x: 1.0\n---\n"
    scans = read_echo_yaml(write(tmp_path, "mixed.yaml", text))
    assert len(scans) == 1
    assert scans[0].source.endswith("#2")


def test_echo_no_laserscan_documents(tmp_path: Path) -> None:
    path = write(tmp_path, "odom.yaml", "pose:\n  x: 1.0\n---\npose:\n  x: 2.0\n---\n")
    with pytest.raises(ScanError, match="no sensor_msgs/LaserScan documents"):
        read_echo_yaml(path)


def test_echo_ros2_truncated_arrays(tmp_path: Path) -> None:
    path = write(tmp_path, "short.yaml", echo_doc(["1.0", "2.0", "'...'"]))
    with pytest.raises(ScanError, match="--full-length"):
        read_echo_yaml(path)


def test_echo_cut_mid_block_list(tmp_path: Path) -> None:
    text = echo_doc(FIVE) + echo_doc(FIVE)
    cut = text[: text.rindex("- 2.5")]
    with pytest.raises(ScanError, match=r"document 2 \(line 2\d\).*truncated"):
        read_echo_yaml(write(tmp_path, "cut.yaml", cut))


def test_echo_cut_mid_flow_list(tmp_path: Path) -> None:
    text = echo_doc(FIVE, flow=True)
    cut = text[: text.index("2.5")]
    with pytest.raises(ScanError, match=r"line 13: not valid YAML.*truncated"):
        read_echo_yaml(write(tmp_path, "cut.yaml", cut))


def test_echo_cut_before_ranges(tmp_path: Path) -> None:
    text = echo_doc(FIVE) + echo_doc(FIVE)
    cut = text[: text.rindex("range_min")]
    with pytest.raises(ScanError, match="stops before its ranges"):
        read_echo_yaml(write(tmp_path, "cut.yaml", cut))


def test_echo_length_mismatch_warns_and_trusts_ranges(tmp_path: Path) -> None:
    path = write(tmp_path, "odd.yaml", echo_doc(FIVE, angle_max="3.0"))
    with no_python_warnings():
        result = read_echo_yaml(path)
    assert has_warning(result, "using len\\(ranges\\)")
    (scan,) = result
    assert len(scan.ranges) == 5


def test_echo_without_mismatch_has_no_warnings(tmp_path: Path) -> None:
    with no_python_warnings():
        result = read_echo_yaml(write(tmp_path, "ok.yaml", echo_doc(FIVE) * 2))
    assert result.warnings == ()


@pytest.mark.parametrize(
    ("fields", "message"),
    [
        ({"increment": "0.0"}, "angle_increment is 0.0"),
        ({"increment": ".nan"}, "angle_increment is nan"),
        ({"angle_min": ".inf"}, "angle_min is inf"),
        ({"angle_max": ".nan"}, "angle_max is nan"),
        ({"increment": "28.6"}, "more than a full turn"),
        ({"range_max": "0.01"}, "range_max 0.01 is below range_min 0.1"),
        ({"range_min": "abc"}, "range_min is not a number"),
    ],
)
def test_echo_bad_fields(tmp_path: Path, fields: dict[str, str], message: str) -> None:
    path = write(tmp_path, "bad.yaml", echo_doc(FIVE, **({"angle_max": None} | fields)))
    with pytest.raises(ScanError, match=message):
        read_echo_yaml(path)


def test_echo_bad_range_value(tmp_path: Path) -> None:
    path = write(tmp_path, "bad.yaml", echo_doc(["1.0", "oops", "2.0", "3.0", "4.0"]))
    with pytest.raises(ScanError, match=r"document 1 \(line 1\): ranges\[1\] is not a number"):
        read_echo_yaml(path)


def test_echo_missing_field(tmp_path: Path) -> None:
    path = write(tmp_path, "bad.yaml", "ranges: [1.0, 2.0]\nangle_min: 0.0\n---\n")
    with pytest.raises(ScanError, match="no angle_increment"):
        read_echo_yaml(path)


def test_echo_no_arr(tmp_path: Path) -> None:
    text = echo_doc(FIVE).replace("ranges:\n", "ranges: '<sequence type: float, length: 5>'\n")
    text = "\n".join(line for line in text.splitlines() if not line.startswith("- ")) + "\n"
    with pytest.raises(ScanError, match="--no-arr"):
        read_echo_yaml(write(tmp_path, "noarr.yaml", text))


def test_echo_gzip(tmp_path: Path) -> None:
    path = write(tmp_path, "scan.yaml.gz", gzip.compress(echo_doc(FIVE).encode()))
    assert len(read_scans(path)) == 1



# --------------------------------------------------------------------------------------
# The writer


def test_to_echo_yaml_text() -> None:
    scan = LaserScan(
        ranges=np.array([1.0, math.inf, math.nan, 1e-9]),
        angle_min=-0.5,
        angle_increment=0.25,
        range_min=0.1,
        range_max=math.inf,
        frame_id="base_laser",
        stamp=12.5,
    )
    assert to_echo_yaml(scan) == (
        "header:\n  stamp:\n    sec: 12\n    nanosec: 500000000\n  frame_id: base_laser\n"
        "angle_min: -0.5\nangle_max: 0.25\nangle_increment: 0.25\n"
        "time_increment: 0.0\nscan_time: 0.0\nrange_min: 0.1\nrange_max: .inf\n"
        "ranges:\n- 1.0\n- .inf\n- .nan\n- 1.0e-09\nintensities: []\n---\n"
    )


def test_to_echo_yaml_reads_back(tmp_path: Path) -> None:
    rng = np.random.default_rng(11)
    ranges = rng.uniform(0.0, 30.0, 61)
    ranges[[3, 17]] = math.inf
    ranges[40] = math.nan
    scan = LaserScan(ranges, -1.5, 0.05, 0.02, 25.0, frame_id="laser", stamp=1700000000.25)
    (back,) = read_echo_yaml(write(tmp_path, "scan.yaml", to_echo_yaml(scan)))
    np.testing.assert_array_equal(back.ranges, scan.ranges)
    assert (back.angle_min, back.angle_increment) == (scan.angle_min, scan.angle_increment)
    assert (back.range_min, back.range_max) == (scan.range_min, scan.range_max)
    assert back.frame_id == "laser" and back.stamp == scan.stamp


# --- hostile input: limits first, one line ----------------------------------------------


def _regex_chunks(text: str) -> list[tuple[int, str, bool]]:
    """The split the reader used to make over the whole text (the reference for `chunks`)."""
    sep = re.compile(r"^(?:---|\.\.\.)[ \t]*\r?$", re.MULTILINE)
    out, line, last = [], 1, 0
    bounds, pos = [], 0
    for m in sep.finditer(text):
        bounds.append((pos, m.start(), True))
        pos = m.end()
    bounds.append((pos, len(text), False))
    for start, end, closed in bounds:
        line += text.count("\n", last, start)
        last = start
        out.append((line, text[start:end], closed))
    return out


@settings(max_examples=300, deadline=None, derandomize=True, database=None)
@given(parts=st.lists(st.sampled_from(["---", "...", "\n", "\r\n", " ", "\t", "a: 1", "- x", "#", "----", "..x",
                                       "\ufeff", "é"]), max_size=40),
       block=st.sampled_from([1, 2, 3, 7, 64, 1 << 20]))
def test_streamed_split_is_the_regex_split(parts: list[str], block: int) -> None:
    text = "".join(parts)
    data = text.encode()
    if not data.strip():
        return  # an empty file: refused before any split
    body = data[3:] if data.startswith(b"\xef\xbb\xbf") else data
    with mock.patch.object(source, "TEXT_BLOCK", block):
        got = list(chunks(io.BytesIO(data), "t"))
    assert got == _regex_chunks(body.decode())


@pytest.mark.parametrize("block", [5, 64, 1 << 20])
def test_reading_in_small_blocks_gives_the_same_scans(tmp_path: Path, block: int) -> None:
    text = echo_doc(FIVE) + "# a comment\n---\n" + echo_doc(FIVE, flow=True, angle_max="3.0") + echo_doc(FIVE)
    path = write(tmp_path, "many.yaml.gz", gzip.compress(text.encode()))
    whole = read_echo_yaml(path)
    with mock.patch.object(source, "TEXT_BLOCK", block):
        part = read_echo_yaml(path)
    assert [s.source for s in part] == [s.source for s in whole] and part.warnings == whole.warnings
    assert all(a.ranges.tobytes() == b.ranges.tobytes() for a, b in zip(part, whole, strict=True))


@pytest.mark.parametrize(
    ("text", "limit", "message"),
    [
        (echo_doc(FIVE) * 4, {"scans": 2}, r"more than 2 YAML documents, over the limit of 2 \(--max-scans\)"),
        (echo_doc(FIVE), {"record_bytes": 100}, r"document at line 1 has more than 100 bytes.*--max-record-bytes"),
        (echo_doc(FIVE) * 3, {"text_bytes": 300}, r"file has more than 300 bytes of text.*--max-text-bytes"),
        (echo_doc(["1.0"] * 3000, flow=True), {"yaml_nodes": 100, "beams": 10},
         r"line 13: ranges holds more than 1020 values, over the limit of 10 \(--max-beams\)"),
        ("a: [" + "1, " * 4000 + "]\n", {"yaml_nodes": 100, "beams": 10}, r"more than 1020 values in one YAML doc"),
        (echo_doc(FIVE) * 3, {"total_beams": 12}, r"more than 12 beams in the scans of one file"),
    ],
)
def test_echo_limits(tmp_path: Path, text: str, limit: dict[str, int], message: str) -> None:
    path = write(tmp_path, "big.yaml", text)
    with limits.override(**limit), pytest.raises(ScanError, match=message):
        read_scans(path)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("", "empty file"),
        (" \n\t\n", "empty file"),
        (echo_doc(FIVE, angle_min="1e300"), r"angle_min is 1e\+300 rad, beyond ±2π"),
        (echo_doc(FIVE, sec=10**300), r"stamp must be a finite time within ±1e\+11 s, got 1e\+300"),
        (echo_doc(FIVE, sec=10**15), "stamp must be a finite time"),
        (echo_doc(["1e300", ".inf", "1e300"], increment="1e-300", angle_max=None, range_max="1e308"),
         "no valid ranges in any of the 1 scans"),
        (echo_doc([".nan"] * 5), "no valid ranges in any of the 1 scans"),
        ("a: &x [1]\nb: *x\n", r"line 2: not a plain YAML dump: YAML aliases \(\*x\) are not allowed"),
        (echo_doc(FIVE, frame="\x1b[31m"), "control characters are not allowed|not valid YAML"),
        (echo_doc(FIVE).replace("- 1.0", "- 1" + "0" * 5000), "ranges\\[0\\] is not a number|not valid YAML"),
        ("ranges: [1, 2]\nangle_min: 0\nangle_increment: 0.1\nrange_min: 0\nrange_max: 5\n"
         "<<: {a: 1}\n", "merge keys"),
    ],
)
def test_echo_hostile_values(tmp_path: Path, text: str, message: str) -> None:
    path = write(tmp_path, "bad.yaml", text)
    with pytest.raises(ScanError, match=message) as info:
        read_scans(path)
    assert "\n" not in format_error(info.value)


def test_binary_utf8_and_bom(tmp_path: Path) -> None:
    with pytest.raises(ScanError, match="binary data"):
        read_echo_yaml(write(tmp_path, "nul.yaml", echo_doc(FIVE) + "\x00"))
    with pytest.raises(ScanError, match=r"not UTF-8 text \(byte 3\)"):
        read_echo_yaml(write(tmp_path, "latin.yaml", b"a: \xe9\n" + echo_doc(FIVE).encode()))
    bom = read_echo_yaml(write(tmp_path, "bom.yaml", b"\xef\xbb\xbf" + echo_doc(FIVE).encode()))
    assert len(bom) == 1
