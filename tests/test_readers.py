"""Tests for `localizer.readers`, the aliases kept for the former public API.

The readers themselves are tested in the ``test_scans_*`` modules. `LINKS` and `write_bag`
are re-exported from `tests.test_scans_bag` for the tests that still import them here.
"""

from __future__ import annotations

import gzip
from pathlib import Path

import pytest
from rosbags.typesys.store import Typestore

from localizer import readers, scans
from localizer.errors import ScanError
from tests.test_scans_bag import LINKS as LINKS
from tests.test_scans_bag import write_bag as write_bag
from tests.test_scans_carmen import HEADER, flaser
from tests.test_scans_echo import FIVE, echo_doc


def test_aliases_are_the_package_functions() -> None:
    for name in ("read_scans", "read_echo_yaml", "read_carmen", "read_bag", "list_scan_topics"):
        assert getattr(readers, name) is getattr(scans, name)
    assert (readers.MAX_BEAMS, readers.MAX_FILE_BYTES) == (scans.MAX_BEAMS, scans.MAX_FILE_BYTES)
    assert set(readers.__all__) <= set(dir(readers))


def test_bytes_aliases_read_an_upload() -> None:
    carmen = gzip.compress((HEADER + flaser([1, 2, 3], (0, 0, 0))).encode())
    result = readers.read_scans_bytes("intel.log.gz", carmen)
    assert isinstance(result, scans.ScanRead) and result.source == "intel.log.gz"
    (scan,) = result
    (same,) = scans.read_scans(scans.Upload("intel.log.gz", carmen))
    assert scan.source == same.source == "intel.log.gz:4"
    assert scan.ranges.tobytes() == same.ranges.tobytes()
    assert readers.list_scan_topics_bytes("scan.yaml", echo_doc(FIVE).encode()) == []
    with pytest.raises(ScanError, match="^upload: empty file"):
        readers.read_scans_bytes("", b"")


def test_bytes_aliases_on_a_bag(tmp_path: Path, ts1: Typestore, ts2: Typestore) -> None:
    path = write_bag(tmp_path / "two.bag", "bag1", ts1, ts2, topics=("/scan", "/scan_rear"), tf=LINKS)
    data = path.read_bytes()
    assert readers.list_scan_topics_bytes("two.bag", data) == ["/scan", "/scan_rear"]
    result = readers.read_scans_bytes("two.bag", data, "/scan_rear")
    assert result.format is scans.Format.BAG1
    assert [s.source for s in result] == ["two.bag:/scan_rear#1", "two.bag:/scan_rear#2"]
    with pytest.raises(ScanError, match="2 LaserScan topics"):
        readers.read_scans_bytes("two.bag", data)
