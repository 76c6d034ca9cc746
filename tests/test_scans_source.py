"""Tests for `localizer.scans.source` and `read_scans`: sources, sniffing, limits, results.

Every input is built in ``tmp_path``.
"""

from __future__ import annotations

import gzip
import re
import shutil
import subprocess
import sys
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np
import pytest
from rosbags.typesys.store import Typestore

from localizer import limits
from localizer.errors import ScanError
from localizer.scans import (
    Format,
    LaserScan,
    ScanRead,
    Upload,
    list_scan_topics,
    read_carmen,
    read_echo_yaml,
    read_scans,
    source,
)
from localizer.scans.source import sniff
from tests.test_scans_bag import LINKS, write_bag
from tests.test_scans_carmen import HEADER, flaser
from tests.test_scans_echo import FIVE, echo_doc, has_warning, no_python_warnings, write


def test_dispatch_text_formats(tmp_path: Path) -> None:
    assert read_scans(write(tmp_path, "a.log", flaser([1, 2, 3], (0, 0, 0))))[0].reference_pose
    assert read_scans(write(tmp_path, "noext", echo_doc(FIVE)))[0].stamp > 0
    assert list_scan_topics(tmp_path / "a.log") == []


def test_upload_text_formats() -> None:
    carmen = gzip.compress((HEADER + flaser([1, 2, 3], (0, 0, 0))).encode())
    (scan,) = read_scans(Upload("intel.log.gz", carmen))
    assert scan.source == "intel.log.gz:4"
    (scan,) = read_scans(Upload("scan.yaml", echo_doc(FIVE).encode()))
    assert scan.source == "scan.yaml#1"
    assert list_scan_topics(Upload("scan.yaml", echo_doc(FIVE).encode())) == []


def test_empty_file(tmp_path: Path) -> None:
    for name in ("empty.log", "empty.yaml", "empty.bag", "empty"):
        with pytest.raises(ScanError, match="empty file"):
            read_scans(write(tmp_path, name, b""))
    with pytest.raises(ScanError, match="empty file"):
        read_scans(Upload("x.log", b""))


def test_garbage(tmp_path: Path) -> None:
    rng = np.random.default_rng(7)
    garbage = rng.integers(0, 256, 4096, dtype=np.uint8).tobytes()
    with pytest.raises(ScanError, match="unknown scan format"):
        read_scans(write(tmp_path, "garbage.bin", garbage))
    with pytest.raises(ScanError, match="unknown scan format"):
        read_scans(Upload("garbage.bin", garbage))
    with pytest.raises(ScanError, match="no FLASER or ROBOTLASER1 lines"):
        read_carmen(write(tmp_path, "garbage.log", garbage))
    with pytest.raises(ScanError, match="binary data"):
        read_echo_yaml(write(tmp_path, "garbage.yaml", garbage))
    with pytest.raises(ScanError, match="unknown scan format"):
        read_scans(write(tmp_path, "notes.txt", "hello\nworld\n"))


def test_missing_path(tmp_path: Path) -> None:
    with pytest.raises(ScanError, match="no such file"):
        read_scans(tmp_path / "nope.bag")


def test_huge_file_refused(tmp_path: Path) -> None:
    path = write(tmp_path, "big.log", flaser([1, 2, 3], (0, 0, 0)) * 10)
    with limits.override(file_bytes=100, text_bytes=100), pytest.raises(ScanError, match="over the limit of 100 bytes"):
        read_scans(path)
    gz = write(tmp_path, "big.gz", gzip.compress(path.read_bytes()))
    assert gz.stat().st_size < 100
    with limits.override(file_bytes=100, text_bytes=100), pytest.raises(
        ScanError, match=r"decompressed data has .* over the limit"
    ):
        read_scans(gz)


@pytest.fixture
def four_beams() -> Iterator[None]:
    with limits.override(beams=4):
        yield


@pytest.mark.usefixtures("four_beams")
def test_huge_scan_refused(tmp_path: Path) -> None:
    with pytest.raises(ScanError, match="5 beams in one scan, over the limit of 4"):
        read_scans(write(tmp_path, "wide.log", flaser([1, 2, 3, 4, 5], (0, 0, 0))))
    with pytest.raises(ScanError, match="5 beams in one scan"):
        read_scans(write(tmp_path, "wide.yaml", echo_doc(FIVE)))


def test_nan_filled(tmp_path: Path) -> None:
    path = write(tmp_path, "nan.yaml", echo_doc([".nan"] * 5) * 2)
    assert len(read_echo_yaml(path)) == 2  # a reader returns them ...
    with pytest.raises(ScanError, match="no valid ranges in any of the 2 scans"):
        read_scans(path)  # ... the dispatcher refuses them



def test_some_scans_without_valid_ranges_warn(tmp_path: Path) -> None:
    path = write(tmp_path, "part.yaml", echo_doc(FIVE) + echo_doc([".nan"] * 5))
    with no_python_warnings():
        result = read_scans(path)
    assert has_warning(result, "1 of 2 scans have no valid ranges")
    assert len(result) == 2



def test_some_scans_without_valid_ranges_warn_after_the_reader(tmp_path: Path) -> None:
    text = echo_doc(FIVE, angle_max="3.0") + echo_doc([".nan"] * 5)
    path = write(tmp_path, "part.yaml", text)
    with no_python_warnings():
        result = read_scans(path)
    assert len(result.warnings) == 2
    assert re.search("using len", result.warnings[0])
    assert result.warnings[1] == f"{path}: 1 of 2 scans have no valid ranges"
    assert read_echo_yaml(path).warnings == result.warnings[:1]  # readers do not check


def test_folder_is_not_a_text_file(tmp_path: Path) -> None:
    with pytest.raises(ScanError, match="not a regular file"):
        read_echo_yaml(tmp_path)
    with pytest.raises(ScanError, match="not a regular file"):
        read_carmen(tmp_path)


# --------------------------------------------------------------------------------------
# ScanRead


def test_scan_read_is_a_sequence(tmp_path: Path) -> None:
    path = write(tmp_path, "three.log", "".join(flaser([1, 2, i], (i, 0, 0)) for i in (3, 4, 5)))
    result = read_scans(path)
    assert isinstance(result, ScanRead) and isinstance(result, Sequence)
    assert result.format is Format.CARMEN and result.source == str(path)
    assert result.warnings == ()
    assert len(result) == 3 and isinstance(result.scans, tuple)
    assert result[0] is result.scans[0] and result[-1] is result.scans[2]
    assert isinstance(result[0], LaserScan)
    assert result[0::2] == [result.scans[0], result.scans[2]]
    assert type(result[1:]) is list and type(list(result)) is list
    assert [s.reference_pose for s in result] == [(3.0, 0.0, 0.0), (4.0, 0.0, 0.0), (5.0, 0.0, 0.0)]
    first, *rest = result
    assert first is result.scans[0] and len(rest) == 2
    assert list(reversed(result)) == list(result.scans[::-1])
    with pytest.raises(IndexError):
        result[3]


# --------------------------------------------------------------------------------------
# Format sniffing

BAG1_HEAD = b"#ROSBAG V2.0\nrest"
SQLITE_HEAD = b"SQLite format 3\x00rest"
MCAP_HEAD = b"\x89MCAP0\r\nrest"


@pytest.mark.parametrize(
    ("head", "name", "expected"),
    [
        # magic bytes win over the name
        (BAG1_HEAD, "x.yaml", Format.BAG1),
        (SQLITE_HEAD, "x.log", Format.DB3),
        (MCAP_HEAD, "x.bag", Format.MCAP),
        # text content
        (b"# CARMEN Logfile\n", "x.yaml", Format.CARMEN),
        (b"\n  # CARMEN Logfile\n", "x.txt", Format.CARMEN),
        (b"ODOM 0 0 0 0 0 0 0.1 pippo 0.1\n", "x.txt", Format.CARMEN),
        (flaser([1, 2, 3], (0, 0, 0)).encode(), "noext", Format.CARMEN),
        (b"ROBOTLASER1 0 1 2\n", "x.yaml", Format.CARMEN),
        (b"header:\n  stamp: {}\n", "x.log", Format.ECHO),
        (b"ranges: [1.0]\n", "x.txt", Format.ECHO),
        (echo_doc(FIVE).encode(), "noext", Format.ECHO),
        (b"rosbag2_bagfile_information:\n  version: 5\n", "info.yaml", Format.BAG_DIR),
        (b"anything\n", "metadata.yaml", Format.BAG_DIR),
        # gzip: the decompressed content, then the suffix before .gz
        (gzip.compress(echo_doc(FIVE).encode()), "scan.gz", Format.ECHO),
        (gzip.compress(flaser([1, 2, 3], (0, 0, 0)).encode()), "x.yaml.gz", Format.CARMEN),
        (gzip.compress(b"hello\n"), "x.gz", Format.CARMEN),
        (gzip.compress(b"hello\n"), "x.yml.gz", Format.ECHO),
        (gzip.compress(b"hello\n"), "x.clf.gz", Format.CARMEN),
        # the suffix, when the content does not tell
        (b"hello\n", "x.bag", Format.BAG1),
        (b"hello\n", "x.db3", Format.DB3),
        (b"hello\n", "x.mcap", Format.MCAP),
        (b"hello\n", "x.log", Format.CARMEN),
        (b"hello\n", "x.LOG", Format.CARMEN),
        (b"hello\n", "x.clf", Format.CARMEN),
        (b"hello\n", "x.gz", Format.CARMEN),
        (b"hello\n", "x.yaml", Format.ECHO),
        (b"hello\n", "x.yml", Format.ECHO),
        (b"\x00ranges: [1.0]\n", "x.yaml", Format.ECHO),  # binary: no content match
        (b"\x00FLASER 1\n", "x.bag", Format.BAG1),
    ],
)
def test_sniff(head: bytes, name: str, expected: Format) -> None:
    assert sniff(head, name, "label") is expected


@pytest.mark.parametrize(
    ("head", "name", "message"),
    [
        (b"", "x.log", "^label: empty file$"),
        (b"hello\n", "x.txt", "^label: unknown scan format"),
        (b"\x00ranges: [1.0]\n", "x.txt", "unknown scan format"),
        (gzip.compress(b"hello\n"), "x.bag.gz", "unknown scan format"),
        (gzip.compress(b"hello\n"), "x.txt.gz", "unknown scan format"),
        (gzip.compress(BAG1_HEAD), "x.bag.gz", "gzip-compressed bag; decompress it first"),
        (gzip.compress(SQLITE_HEAD), "x.gz", "gzip-compressed bag"),
        (gzip.compress(MCAP_HEAD), "x.gz", "gzip-compressed bag"),
        (b"\x1f\x8b garbage", "x.gz", "^label: corrupt gzip data"),
        (gzip.compress(b""), "x.gz", "gzip holds no data"),
    ],
)
def test_sniff_refuses(head: bytes, name: str, message: str) -> None:
    with pytest.raises(ScanError, match=message):
        sniff(head, name, "label")


def test_format_bag_suffix() -> None:
    assert {f: f.bag_suffix for f in Format} == {
        Format.ECHO: None,
        Format.CARMEN: None,
        Format.BAG1: ".bag",
        Format.DB3: ".db3",
        Format.MCAP: ".mcap",
        Format.BAG_DIR: None,
        Format.PCD: None,
    }


# --------------------------------------------------------------------------------------
# Paths and uploads


def _inputs(tmp_path: Path, ts1: Typestore, ts2: Typestore) -> dict[str, Path]:
    """One file per format (text plain and gzip; bags with /tf_static and a warning)."""
    echo = echo_doc(FIVE) + echo_doc(FIVE, angle_max="3.0") + echo_doc([".nan"] * 5)
    carmen = HEADER + flaser([1, 2, 3], (1.0, 2.0, 0.5)) + flaser([0, 0, 0], (0, 0, 0))
    carmen += "PARAM robot_frontlaser_offset -0.04 1.0 merci 1.0\n"
    files = {
        "echo": write(tmp_path, "scan.yaml", echo),
        "echo.gz": write(tmp_path, "scan.yaml.gz", gzip.compress(echo.encode())),
        "carmen": write(tmp_path, "run.log", carmen),
        "carmen.gz": write(tmp_path, "run.log.gz", gzip.compress(carmen.encode())),
    }
    for kind in ("bag1", "db3", "mcap"):
        name = "run.bag" if kind == "bag1" else f"run_{kind}"
        path = write_bag(tmp_path / name, kind, ts1, ts2, tf=LINKS, ranges=[1.0] * 9)
        if kind != "bag1":
            (storage,) = [f for f in path.iterdir() if f.suffix == f".{kind}"]
            path = Path(shutil.copy(storage, tmp_path / f"lone.{kind}"))
        files[kind] = path
    return files


FORMATS = {
    "echo": Format.ECHO,
    "echo.gz": Format.ECHO,
    "carmen": Format.CARMEN,
    "carmen.gz": Format.CARMEN,
    "bag1": Format.BAG1,
    "db3": Format.DB3,
    "mcap": Format.MCAP,
}


@pytest.mark.parametrize("key", list(FORMATS))
def test_path_and_upload_give_equal_scans(
    tmp_path: Path, key: str, ts1: Typestore, ts2: Typestore
) -> None:
    path = _inputs(tmp_path, ts1, ts2)[key]
    with no_python_warnings():
        on_disk = read_scans(path)
        uploaded = read_scans(Upload(path.name, path.read_bytes()))
    assert on_disk.format is uploaded.format is FORMATS[key]
    assert (on_disk.source, uploaded.source) == (str(path), path.name)
    assert on_disk.warnings  # every input above has something to warn about
    assert [w.replace(str(path), path.name) for w in on_disk.warnings] == list(uploaded.warnings)
    assert len(on_disk) == len(uploaded) >= 2
    for a, b in zip(on_disk, uploaded, strict=True):
        assert a.ranges.tobytes() == b.ranges.tobytes() and a.ranges.dtype == b.ranges.dtype
        fields = ("angle_min", "angle_increment", "range_min", "range_max", "frame_id", "stamp")
        assert [getattr(a, f) for f in fields] == [getattr(b, f) for f in fields]
        assert (a.T_base_lidar, a.reference_pose) == (b.T_base_lidar, b.reference_pose)
        assert a.source.removeprefix(str(path)) == b.source.removeprefix(path.name)
    assert list_scan_topics(path) == list_scan_topics(Upload(path.name, path.read_bytes()))


@pytest.mark.parametrize("key", [*FORMATS, "folder", "storage in folder", "metadata.yaml"])
def test_format_is_sniffed_once_per_read(
    tmp_path: Path, key: str, ts1: Typestore, ts2: Typestore, monkeypatch: pytest.MonkeyPatch
) -> None:
    if key in FORMATS:
        path = _inputs(tmp_path, ts1, ts2)[key]
    else:
        folder = write_bag(tmp_path / "bag", "db3", ts1, ts2)
        storage = next(f for f in folder.iterdir() if f.suffix == ".db3")
        path = {"folder": folder, "storage in folder": storage}.get(key, folder / "metadata.yaml")
    calls: list[str] = []

    def counting(head: bytes, name: str, label: str) -> Format:
        calls.append(label)
        return sniff(head, name, label)

    monkeypatch.setattr(source, "sniff", counting)
    sources: list[Path | Upload] = [path]
    if path.is_file() and key != "metadata.yaml":
        sources.append(Upload(path.name, path.read_bytes()))
    for src in sources:
        for read in (read_scans, list_scan_topics):
            calls.clear()
            read(src)
            assert len(calls) == (0 if key == "folder" else 1), (read, src)


def test_importing_the_package_does_not_import_rosbags() -> None:
    code = (
        "import sys, localizer.scans, localizer.readers; "
        "print(sorted(m for m in sys.modules if m.split('.')[0] == 'rosbags'))"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "[]"
