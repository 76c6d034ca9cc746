"""Issue 19, items 5 to 8: small files that hung, or cost gigabytes or minutes, before their limit applied.

Each class has unit tests on the reader, and a case through the CLI (the harness of
``tests/test_hostile_cli.py``: exit 2, one line, under 5 s CPU and 500 MB peak RSS). The
hostile files are built here (``tests/bombs.py``); the big ones are sparse files or
concatenated compressed streams, so they cost little to make.
"""

from __future__ import annotations

import os
import struct
import tracemalloc
import zlib
from collections.abc import Callable, Iterator
from pathlib import Path

import cv2
import numpy as np
import pytest

from localizer import images, limits, stack
from localizer.errors import MapError, ScanError
from localizer.maps import load_map
from localizer.model import ModelConfig
from localizer.scans import LaserScan, read_scans
from localizer.scans import echo as echo_module
from tests import bombs
from tests.ros_fixtures import pcd_bytes
from tests.test_hostile_cli import LIMIT_S, _check_one_line, _Harness
from tests.test_hostile_files import MAP_YAML, png_chunk, valid_map

# --------------------------------------------------------------------------------------
# Builders of the hostile inputs (each returns the path to read)


def _fifo(path: Path) -> Path:
    os.mkfifo(path)
    return path


def bag_dir_with_fifo_storage(folder: Path, suffix: str = ".db3") -> Path:
    """A ROS 2 bag folder whose ``metadata.yaml`` names a storage file that is a FIFO."""
    bag = bombs._scan_bag(folder / f"fifo_bag{suffix[1:]}", "db3" if suffix == ".db3" else "mcap")
    (real,) = [f for f in bag.iterdir() if f.suffix == suffix]
    real.unlink()
    _fifo(real)
    return bag


def bag_dir_with_extra_fifo(folder: Path) -> Path:
    """A ROS 2 bag folder with a valid storage file and a FIFO named like an MCAP file beside it."""
    bag = bombs._scan_bag(folder / "fifo_beside", "mcap")
    _fifo(bag / "other.mcap")
    return bag


def pcd_with_trailing(folder: Path, data: str, trailing: int = bombs.GIB) -> Path:
    """A valid 4-point PCD followed by ``trailing`` zero bytes (a sparse file: no disk taken)."""
    pts = np.array([[1.0, 0.0, 0.5], [0.0, 2.0, 0.5], [-3.0, 0.0, 0.5], [0.5, -0.5, 0.4]])
    path = folder / f"trailing_{data}.pcd"
    content = pcd_bytes(pts, data)
    with path.open("wb") as f:
        f.write(content)
        f.truncate(len(content) + trailing)
    return path


def _map_with(folder: Path, image_name: str, image: bytes | None = None, sparse_tail: int = 0,
              image_field: str | None = None) -> Path:
    if image is not None:
        path = folder / image_name
        with path.open("wb") as f:
            f.write(image)
            if sparse_tail:
                f.truncate(len(image) + sparse_tail)
    yaml_path = folder / f"{image_name}.yaml"
    yaml_path.write_text(MAP_YAML.format(image=image_field or image_name, resolution=0.05, origin="[0, 0, 0]"))
    return yaml_path


def png_with_ancillary(folder: Path, size: int) -> Path:
    """A small PNG with a ``tEXt``-like ancillary chunk of ``size`` zero bytes (written sparse)."""
    small = bombs.png(16, 12)
    ihdr_end = 8 + 25
    crc = zlib.crc32(b"zzZz")
    block = bytes(1 << 20)
    for _ in range(size // len(block)):
        crc = zlib.crc32(block, crc)
    path = folder / "ancillary.png"
    with path.open("wb") as f:
        f.write(small[:ihdr_end] + struct.pack(">I", size) + b"zzZz")
        f.seek(size, os.SEEK_CUR)
        f.write(struct.pack(">I", crc) + small[ihdr_end:])
    return _map_with(folder, "ancillary.png")


def rgba16_png(width: int, height: int) -> bytes:
    """A 16-bit RGBA PNG of zeros: small on disk, 8 bytes a pixel once decoded."""
    return bombs.png(width, height, depth=16, color_type=6)


def progressive_jpeg() -> bytes:
    img = (np.random.default_rng(0).random((120, 160)) * 255).astype(np.uint8)
    ok, data = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_PROGRESSIVE, 1])
    assert ok
    return bytes(data.tobytes())


def echo_documents(folder: Path, count: int) -> Path:
    doc = "angle_min: 0.0\nangle_max: 0.0\nangle_increment: 0.1\nrange_min: 0.0\nrange_max: 5.0\nranges: [1.0]\n---\n"
    path = folder / f"docs_{count}.yaml"
    path.write_text(doc * count)
    return path


# --------------------------------------------------------------------------------------
# Item 6: compressed data inflated whole


def test_inflate_stops_at_the_cap_and_reads_concatenated_streams() -> None:
    import bz2

    from localizer.scans.bagcheck import ChunkTooLarge, inflate

    data = bombs.zeros_stream("bz2", 8 << 20)
    assert inflate(bz2.BZ2Decompressor, data, 8 << 20) == bytes(8 << 20)
    with pytest.raises(ChunkTooLarge, match="--max-chunk-bytes"):
        inflate(bz2.BZ2Decompressor, data, (8 << 20) - 1)
    with pytest.raises(ChunkTooLarge, match="more than the 100 bytes it claims"):
        inflate(bz2.BZ2Decompressor, data, 100, claim=100)
    with pytest.raises(ValueError, match="cut short"):
        inflate(bz2.BZ2Decompressor, data[: len(data) // 2 + 3], 8 << 20)


def test_many_tiny_streams_cost_linear_time_and_are_bounded() -> None:
    import bz2

    from localizer.scans.bagcheck import MAX_STREAMS, ChunkTooLarge, inflate

    empty = bz2.compress(b"")
    assert inflate(bz2.BZ2Decompressor, empty * 1000, 100) == b""
    with pytest.raises(ChunkTooLarge, match=f"more than {MAX_STREAMS} compressed streams"):
        inflate(bz2.BZ2Decompressor, empty * (MAX_STREAMS + 1), 100)


def test_a_ros1_chunk_whose_data_is_over_the_limit_is_refused_from_its_header(tmp_path: Path) -> None:
    """An uncompressed chunk that claims 1 byte: rosbags reads its data whole, whatever the claim."""
    bag = bombs._scan_bag(tmp_path / "plain.bag", "bag1", count=50)
    data = bytearray(bag.read_bytes())
    (chunk,) = [r for r in bombs._bag1_records(bytes(data)) if r[1].get("op") == b"\x05"]
    at = bytes(data).index(b"size=", chunk[0]) + len(b"size=")
    data[at : at + 4] = struct.pack("<I", 1)
    bag.write_bytes(bytes(data))
    with limits.override(chunk_bytes=1000), pytest.raises(ScanError, match=r"the chunk at byte \d+ holds \d+ bytes"):
        read_scans(bag)


def test_a_ros1_record_header_over_the_record_limit_is_refused(tmp_path: Path) -> None:
    bag = tmp_path / "h.bag"
    bag.write_bytes(b"#ROSBAG V2.0\n" + struct.pack("<I", 0xFFFFFF00) + bytes(64))
    with pytest.raises(ScanError, match=r"header of 4294967040 bytes, over the limit of \d+ bytes "
                                        r"\(--max-record-bytes\)"):
        read_scans(bag)


@pytest.mark.parametrize("fmt", ["bz2", "lz4"])
def test_a_ros1_chunk_that_lies_about_its_size_is_capped(tmp_path: Path, fmt: str) -> None:
    bag = bombs.ros1_bomb(tmp_path, fmt, inflate=16 << 20)
    with limits.override(chunk_bytes=1 << 20), pytest.raises(ScanError, match=r"chunk inflates to over the limit "
                                                                              r"of 1048576 bytes \(--max-chunk-bytes"):
        read_scans(bag)


def test_an_honest_compressed_ros1_bag_still_reads(tmp_path: Path) -> None:
    for fmt in ("bz2", "lz4"):
        bag = bombs._scan_bag(tmp_path / f"ok_{fmt}.bag", "bag1", compress=fmt)
        assert len(read_scans(bag)) == 3


def test_an_mcap_zstd_chunk_that_inflates_past_its_claim_is_refused(tmp_path: Path) -> None:
    with pytest.raises(ScanError, match="a chunk inflates to more than the .* bytes it claims"):
        read_scans(bombs.mcap_bomb(tmp_path))


def test_an_honest_zstd_mcap_still_reads(tmp_path: Path) -> None:
    bag = bombs._scan_bag(tmp_path / "zstd", "mcap", compress="storage")
    assert len(read_scans(bag)) == 3


@pytest.mark.parametrize("mode", ["file", "message"])
def test_a_compressed_ros2_bag_is_refused_before_it_is_inflated(tmp_path: Path, mode: str,
                                                                monkeypatch: pytest.MonkeyPatch) -> None:
    bag = bombs.compressed_db3(tmp_path, mode)
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    monkeypatch.setenv("TMPDIR", str(tmp))
    import tempfile

    monkeypatch.setattr(tempfile, "tempdir", None)
    with pytest.raises(ScanError, match=f"compressed per {mode} .* decompress it first"):
        read_scans(bag)
    assert list(tmp.iterdir()) == []  # nothing was inflated into the temporary folder


# --------------------------------------------------------------------------------------
# Item 5: a FIFO where a regular file is expected


@pytest.fixture
def alarm() -> Iterator[None]:
    """A hang fails the test after 20 s instead of blocking the run."""
    import signal

    class Hung(BaseException):  # not an OSError: a reader's `except OSError` must not swallow it
        pass

    def hung(*_: object) -> None:
        raise Hung("hung on a FIFO")

    old = signal.signal(signal.SIGALRM, hung)
    signal.alarm(20)
    yield
    signal.alarm(0)
    signal.signal(signal.SIGALRM, old)


@pytest.mark.parametrize("suffix", [".db3", ".mcap"])
def test_a_storage_file_that_is_a_fifo_is_refused(tmp_path: Path, alarm: None, suffix: str) -> None:
    with pytest.raises(ScanError, match="not a regular file"):
        read_scans(bag_dir_with_fifo_storage(tmp_path, suffix))


def test_a_fifo_beside_the_storage_file_is_not_opened(tmp_path: Path, alarm: None) -> None:
    assert len(read_scans(bag_dir_with_extra_fifo(tmp_path))) == 3


@pytest.mark.parametrize("name", ["scan.yaml", "run.log", "cloud.pcd", "scan.yaml.gz", "run.bag", "run.mcap"])
def test_a_scan_file_that_is_a_fifo_is_refused(tmp_path: Path, alarm: None, name: str) -> None:
    with pytest.raises(ScanError, match="not a regular file"):
        read_scans(_fifo(tmp_path / name))


# --------------------------------------------------------------------------------------
# Item 7: bytes read or copied before the limit applied


@pytest.mark.parametrize("data", ["binary", "ascii"])
def test_a_pcd_with_a_gib_of_trailing_bytes_is_refused_before_reading_them(tmp_path: Path, data: str) -> None:
    tracemalloc.start()
    try:
        with pytest.raises(ScanError, match="after the last point|trailing data"):
            read_scans(pcd_with_trailing(tmp_path, data))
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 8 << 20


def test_a_few_trailing_pcd_bytes_are_a_warning(tmp_path: Path) -> None:
    read = read_scans(pcd_with_trailing(tmp_path, "binary", trailing=10))
    assert any("10 bytes after the last point are ignored" in w for w in read.warnings)


def test_an_ancillary_png_chunk_is_skipped_not_copied() -> None:
    big = bytes(64 << 20)
    small = bombs.png(16, 12)
    content = small[:33] + png_chunk(b"zzZz", big) + small[33:]
    del big
    tracemalloc.start()
    try:
        header = images.read_header(content, "m.png")
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert (header.width, header.height) == (16, 12)
    assert peak < 1 << 20


def test_the_decoded_size_is_checked_from_the_header() -> None:
    content = rgba16_png(64, 64)  # 32 KiB once decoded
    with limits.override(image_bytes=30_000), pytest.raises(MapError, match=r"decodes to 32768 bytes \(8 per pixel\)"
                                                                            r", over the limit of 30000 bytes"):
        images.read_header(content, "m.png")
    with limits.override(image_bytes=40_000):
        images.read_header(content, "m.png")


def test_an_image_of_unknown_size_is_read_with_the_cap(tmp_path: Path) -> None:
    with pytest.raises(MapError, match=r"image file has more than 134217728 bytes \(its size on disk says 0\)"):
        load_map(_map_with(tmp_path, "pagemap", image_field="/proc/self/pagemap"))


def test_a_progressive_jpeg_is_refused_and_nothing_is_printed(tmp_path: Path,
                                                              capfd: pytest.CaptureFixture[str]) -> None:
    path = _map_with(tmp_path, "p.jpg", progressive_jpeg())
    with pytest.raises(MapError, match="progressive JPEG is not read"):
        load_map(path)
    assert capfd.readouterr().err == ""


def test_libjpeg_lines_are_the_decoders() -> None:
    assert "Corrupt JPEG data: 12 extraneous bytes before marker 0xd9".startswith(images._DECODER_LINES)
    assert "Premature end of JPEG file".startswith(images._DECODER_LINES)
    assert not "a line of another thread".startswith(images._DECODER_LINES)


def test_the_default_limits_fit_the_contract() -> None:
    """The image and chunk limits are what one file may take in memory: well inside 500 MB."""
    assert limits.DEFAULTS.image_bytes <= 128 * limits.MIB
    assert limits.DEFAULTS.chunk_bytes <= 64 * limits.MIB


# --------------------------------------------------------------------------------------
# Item 8: work that grew with the square of the input


def test_echo_documents_are_counted_before_any_is_parsed(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    parsed = []
    real = echo_module.load_document

    def counting(text: str, max_nodes: int) -> object:
        parsed.append(1)
        return real(text, max_nodes)

    monkeypatch.setattr(echo_module, "load_document", counting)
    path = echo_documents(tmp_path, 1001)
    with limits.override(scans=1000), pytest.raises(ScanError, match="more than 1000 YAML documents"):
        read_scans(path)
    assert parsed == []
    assert len(read_scans(echo_documents(tmp_path, 5))) == 5


def _one_beam_scans(n: int, moved_from: int | None = None) -> list[LaserScan]:
    out = []
    for k in range(n):
        r = 2.0 + (1.0 if moved_from is not None and k >= moved_from else 0.0)
        out.append(LaserScan(ranges=np.array([r, r, r]), angle_min=-0.1, angle_increment=0.1, range_min=0.0,
                             range_max=10.0))
    return out


def test_the_stack_check_registers_a_bounded_number_of_scans(monkeypatch: pytest.MonkeyPatch) -> None:
    calls: list[int] = []
    real = stack.local_refine

    def counting(*args: object, **kwargs: object) -> object:
        calls.append(1)
        return real(*args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(stack, "local_refine", counting)
    check = stack.check_stack(_one_beam_scans(3000, moved_from=2000), ModelConfig())
    assert len(calls) == stack.STACK_MAX_CHECKED
    assert len(check.offsets) == 3000
    assert check.moved and check.moved_scans[-1] == 2999
    gap = 3000 // stack.STACK_MAX_CHECKED + 1
    assert all(k >= 2000 - gap for k in check.moved_scans)  # a moved scan takes those back to the last still one
    assert 2000 in check.moved_scans


def test_checked_scans_spread_and_keep_the_last() -> None:
    assert stack.checked_scans(list(range(5)), most=10) == [0, 1, 2, 3, 4]
    picks = stack.checked_scans(list(range(1, 1001)), most=50)
    assert len(picks) == 50 and picks[0] == 1 and picks[-1] == 1000


# --------------------------------------------------------------------------------------
# Every class through the CLI: exit 2, one line, <= 5 s CPU, <= 500 MB


def _scan_case(build: Callable[[Path], Path]) -> Callable[[Path], list[str]]:
    return lambda folder: ["localize", "--map", str(valid_map(folder)), "--scan", str(build(folder))]


def _map_case(build: Callable[[Path], Path]) -> Callable[[Path], list[str]]:
    from tests.test_hostile_files import valid_scan

    return lambda folder: ["localize", "--map", str(build(folder)), "--scan", str(valid_scan(folder))]


CLI_CASES: list[tuple[str, Callable[[Path], list[str]], str]] = [
    ("ros1_bz2_1GiB", _scan_case(lambda f: bombs.ros1_bomb(f, "bz2")), "(--max-chunk-bytes)"),
    ("ros1_lz4_256MiB", _scan_case(lambda f: bombs.ros1_bomb(f, "lz4", 256 << 20)), "(--max-chunk-bytes)"),
    ("mcap_zstd_1GiB", _scan_case(bombs.mcap_bomb), "bytes it claims"),
    ("db3_file_compressed", _scan_case(lambda f: bombs.compressed_db3(f, "file")), "compressed per file"),
    ("db3_message_compressed", _scan_case(lambda f: bombs.compressed_db3(f, "message")), "compressed per message"),
    ("bag_storage_fifo", _scan_case(bag_dir_with_fifo_storage), "not a regular file"),
    ("bag_mcap_storage_fifo", _scan_case(lambda f: bag_dir_with_fifo_storage(f, ".mcap")), "not a regular file"),
    ("pcd_binary_1GiB_trailing", _scan_case(lambda f: pcd_with_trailing(f, "binary")), "after the last point"),
    ("pcd_ascii_1GiB_trailing", _scan_case(lambda f: pcd_with_trailing(f, "ascii")), "trailing data"),
    ("echo_100001_one_beam", _scan_case(lambda f: echo_documents(f, 100_001)), "more than 100000 YAML documents"),
    ("png_300MB_ancillary", _map_case(lambda f: png_with_ancillary(f, 300 << 20)), "(--max-image-bytes)"),
    ("png_450MB_zeros_after", _map_case(lambda f: _map_with(f, "z.png", bombs.png(16, 12), 450 << 20)),
     "(--max-image-bytes)"),
    ("image_proc_pagemap", _map_case(lambda f: _map_with(f, "pm", image_field="/proc/self/pagemap")),
     "image file has more than"),
    ("png_rgba16_6000", _map_case(lambda f: _map_with(f, "rgba.png", rgba16_png(6000, 6000))), "decodes to"),
    ("jpeg_progressive", _map_case(lambda f: _map_with(f, "p.jpg", progressive_jpeg())), "progressive JPEG"),
]


@pytest.fixture(scope="module")
def harness() -> Iterator[_Harness]:
    h = _Harness()
    yield h
    h.close()


@pytest.mark.parametrize(("name", "build", "expect"), CLI_CASES, ids=[c[0] for c in CLI_CASES])
def test_bomb_through_the_cli(harness: _Harness, tmp_path: Path, name: str, build: Callable[[Path], list[str]],
                              expect: str) -> None:
    argv = build(tmp_path)
    before = {p: p.stat().st_mtime_ns for p in tmp_path.rglob("*") if p.is_file()}
    _check_one_line(harness.run(argv, tmp_path), expect)
    after = {p: p.stat().st_mtime_ns for p in tmp_path.rglob("*") if p.is_file() and p.name not in
             ("stdout.txt", "stderr.txt")}
    assert after == {p: t for p, t in before.items() if p in after}  # no file of the user's changed


def test_stack_of_8000_one_beam_scans_through_the_cli(harness: _Harness, tmp_path: Path) -> None:
    """Not an error: the check is bounded, so the run ends (the scans disagree, which it says)."""
    argv = _scan_case(lambda f: echo_documents(f, 8000))(tmp_path)
    result = harness.run(argv, tmp_path)
    assert result["rc"] in (0, 2), result
    assert float(str(result["cpu_s"])) < LIMIT_S, result
