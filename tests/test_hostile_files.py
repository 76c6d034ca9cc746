"""The hostile files of issue 9, built small in ``tmp_path``, and what each loader does with them.

`build_hostile` writes every case (a 10000² PNG of 120 KB, gzip bombs, an alias bomb, a
bit-flipped bag, ...) and `CASES` lists them with the CLI arguments that read them;
`tests.test_hostile_cli` runs them through ``globloc`` and `scripts/fuzz.py` reuses the
valid seeds. The tests here read each one in-process: one `LocalizerError`, one line.
"""

from __future__ import annotations

import functools
import gzip
import struct
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pytest

from localizer.errors import LocalizerError, format_error
from localizer.maps import load_map, save_map
from localizer.scans import read_scans, to_echo_yaml
from tests.synth import raycast, room_map

MAP_YAML = "image: {image}\nresolution: {resolution}\norigin: {origin}\nnegate: 0\noccupied_thresh: 0.65\n" \
           "free_thresh: 0.196\n"


def png_chunk(kind: bytes, data: bytes) -> bytes:
    """One PNG chunk with its CRC."""
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


@functools.cache
def blank_png(width: int, height: int) -> bytes:
    """A gray 8-bit PNG of zeros, compressed row by row (10000² makes about 120 KB, quickly)."""
    z = zlib.compressobj(9)
    row = bytes(width + 1)
    idat = b"".join(z.compress(row) for _ in range(height)) + z.flush()
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + png_chunk(b"IHDR", ihdr) + png_chunk(b"IDAT", idat) + png_chunk(b"IEND", b"")


def gzip_repeat(member_text: bytes, total_bytes: int) -> bytes:
    """A multi-member gzip that inflates to about ``total_bytes``: one small member, repeated."""
    member = gzip.compress(member_text, 9)
    return member * max(1, total_bytes // len(member_text))


def alias_bomb(levels: int) -> str:
    """A map YAML whose ``origin`` expands to 9**levels values through aliases (539 bytes at 9)."""
    lines = ["a0: &a0 [1, 1, 1, 1, 1, 1, 1, 1, 1]"]
    for i in range(1, levels + 1):
        lines.append(f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 9) + "]")
    return MAP_YAML.format(image="m.pgm", resolution=0.05, origin=f"*a{levels}") + "\n".join(lines) + "\n"


def valid_map(folder: Path) -> Path:
    """A small valid map (YAML + PGM) to pair with bad scans."""
    return save_map(room_map(res=0.1), folder / "room.yaml")


def valid_scan(folder: Path) -> Path:
    """A valid echo dump of the small map."""
    grid = room_map(res=0.1)
    path = folder / "scan.yaml"
    path.write_text(to_echo_yaml(raycast(grid, (6.0, 3.0, 0.4), n_beams=90)))
    return path


def flipped_mcap(folder: Path) -> Path:
    """A small valid MCAP bag with one byte of its message definitions flipped."""
    from tests.test_scans_bag import LINKS, ros1_store, ros2_store, write_bag

    bag = write_bag(folder / "flip_src", "mcap", ros1_store(), ros2_store(), tf=LINKS)
    (src,) = [f for f in bag.iterdir() if f.suffix == ".mcap"]
    data = bytearray(src.read_bytes())
    at = data.find(b"tf2_msgs/msg/TFMessage")
    while at >= 0:  # "tf2" -> "tf\x12": rosbags' message quotes the whole definition, control byte included
        data[at + 2] ^= 0x20
        at = data.find(b"tf2_msgs/msg/TFMessage", at + 1)
    out = folder / "flipped.mcap"
    out.write_bytes(bytes(data))
    return out


@dataclass(frozen=True)
class Case:
    """One hostile input: how to build it, and the ``globloc`` arguments that read it."""

    name: str
    build: Callable[[Path], list[str]]
    expect: str  # a piece of the one-line message


def _map_files(folder: Path, image: bytes, image_name: str, **fields: object) -> Path:
    (folder / image_name).write_bytes(image)
    text = MAP_YAML.format(image=image_name, resolution=fields.get("resolution", 0.05),
                           origin=fields.get("origin", "[0, 0, 0]"))
    path = folder / f"{image_name}.yaml"
    path.write_text(text)
    return path


def _localize(folder: Path, map_path: Path | None = None, scan: Path | None = None, *extra: str) -> list[str]:
    return ["localize", "--map", str(map_path or valid_map(folder)), "--scan", str(scan or valid_scan(folder)),
            *extra]


def _png_10000(folder: Path) -> list[str]:
    return _localize(folder, _map_files(folder, blank_png(10000, 10000), "huge.png"))


def _pgm_header_huge(folder: Path) -> list[str]:
    return _localize(folder, _map_files(folder, b"P5\n100000 100000\n255\n" + bytes(1000), "huge.pgm"))


def _png_truncated(folder: Path) -> list[str]:
    noise = np.random.default_rng(3).integers(0, 256, size=(64, 64), dtype=np.uint8)
    png = cv2.imencode(".png", noise)[1].tobytes()
    return _localize(folder, _map_files(folder, png[: len(png) // 2], "cut.png"))


def _png_bitflip(folder: Path) -> list[str]:
    noise = np.random.default_rng(4).integers(0, 256, size=(64, 64), dtype=np.uint8)
    png = bytearray(cv2.imencode(".png", noise)[1].tobytes())
    png[100] ^= 4  # inside IDAT: libpng says "IDAT: incorrect data check"
    return _localize(folder, _map_files(folder, bytes(png), "flip.png"))


def _png_bad_crc_fixed(folder: Path) -> list[str]:
    """A bit flip in IDAT whose chunk CRC was recomputed: only the decoder can tell."""
    noise = np.random.default_rng(5).integers(0, 256, size=(64, 64), dtype=np.uint8)
    png = cv2.imencode(".png", noise)[1].tobytes()
    at = png.index(b"IDAT")
    (length,) = struct.unpack(">I", png[at - 4 : at])
    data = bytearray(png[at + 4 : at + 4 + length])
    data[len(data) // 2] ^= 0xFF
    fixed = png[: at - 4] + png_chunk(b"IDAT", bytes(data)) + png[at + 8 + length :]
    return _localize(folder, _map_files(folder, fixed, "crcfixed.png"))


def _pgm_truncated(folder: Path) -> list[str]:
    return _localize(folder, _map_files(folder, b"P5\n64 64\n255\n" + bytes(100), "cut.pgm"))


def _pgm_ascii_truncated(folder: Path) -> list[str]:
    return _localize(folder, _map_files(folder, b"P2\n64 64\n255\n" + b"0 " * 100, "cut_ascii.pgm"))


def _pgm_header_flip(folder: Path) -> list[str]:
    return _localize(folder, _map_files(folder, b"P5\n6\x004 64\n255\n" + bytes(64 * 64), "hdrflip.pgm"))


def _resolution(value: str) -> Callable[[Path], list[str]]:
    def build(folder: Path) -> list[str]:
        image = cv2.imencode(".pgm", np.full((20, 20), 254, np.uint8))[1].tobytes()
        return _localize(folder, _map_files(folder, image, f"res{len(value)}.pgm", resolution=value))

    return build


def _origin_huge(folder: Path) -> list[str]:
    image = cv2.imencode(".pgm", np.full((20, 20), 254, np.uint8))[1].tobytes()
    return _localize(folder, _map_files(folder, image, "orig.pgm", origin="[1e308, 0, 0]"))


def _alias_bomb(levels: int) -> Callable[[Path], list[str]]:
    def build(folder: Path) -> list[str]:
        path = folder / f"bomb{levels}.yaml"
        path.write_text(alias_bomb(levels))
        return _localize(folder, path)

    return build


def _echo_10m_beams(folder: Path) -> list[str]:
    head = "header:\n  frame_id: laser\nangle_min: -1.0\nangle_increment: 0.001\nrange_min: 0.1\nrange_max: 10.0\n"
    body = gzip_repeat(b"- 0.0\n" * 100_000, 10_000_000 * 6)
    path = folder / "beams.yaml.gz"
    path.write_bytes(gzip.compress((head + "ranges:\n").encode()) + body)
    return _localize(folder, None, path)


def _echo_flow_8m_beams(folder: Path) -> list[str]:
    head = "angle_min: -1.0\nangle_increment: 0.001\nrange_min: 0.1\nrange_max: 10.0\nranges: ["
    path = folder / "flow.yaml.gz"
    path.write_bytes(gzip.compress(head.encode()) + gzip_repeat(b"0," * 100_000, 15 * 1024 * 1024))
    return _localize(folder, None, path)


def _log_no_newline(size: int) -> Callable[[Path], list[str]]:
    def build(folder: Path) -> list[str]:
        path = folder / f"nonl{size >> 30}.log.gz"
        path.write_bytes(gzip.compress(b"FLASER 3 ") + gzip_repeat(b"1" * (1 << 24), size))
        return _localize(folder, None, path)

    return build


def _log_comments(folder: Path) -> list[str]:
    path = folder / "comments.log.gz"
    path.write_bytes(gzip.compress(b"# CARMEN log\n") + gzip_repeat(b"# just a comment line, no laser\n" * 4096,
                                                                    3 << 30))
    return _localize(folder, None, path)


def _bitflip_mcap(folder: Path) -> list[str]:
    return _localize(folder, None, flipped_mcap(folder))


def _control_bytes(folder: Path) -> list[str]:
    path = folder / "ctl.yaml"
    path.write_text('angle_min: "\\e[31mred\\nsecond line"\nangle_increment: 0.1\nrange_min: 0\nrange_max: 5\n'
                    "ranges: [1, 2]\n")
    return _localize(folder, None, path)


def _control_path(folder: Path) -> list[str]:
    return _localize(folder, None, folder / "scan\x1b[2J\nname.yaml")


def _flag(*extra: str) -> Callable[[Path], list[str]]:
    return lambda folder: _localize(folder, None, None, *extra)


def _out_fifo(folder: Path) -> list[str]:
    import os

    fifo = folder / "out.fifo"
    os.mkfifo(fifo)
    return _localize(folder, None, None, "--out", str(fifo))


CASES = [
    Case("png_10000x10000", _png_10000, "image of 10000x10000 pixels is too large"),
    Case("pgm_header_100000x100000", _pgm_header_huge, "image of 100000x100000 pixels is too large"),
    Case("png_truncated", _png_truncated, "cannot decode image (PNG truncated"),
    Case("png_bitflip", _png_bitflip, "has a bad CRC"),
    Case("png_idat_corrupt_crc_ok", _png_bad_crc_fixed, "cannot decode image (not a valid PNG"),
    Case("pgm_truncated", _pgm_truncated, "PGM truncated: 100 of 4096 bytes"),
    Case("pgm_ascii_truncated", _pgm_ascii_truncated, "cannot decode image (not a valid PGM"),
    Case("pgm_header_bitflip", _pgm_header_flip, "corrupt or truncated PGM header"),
    Case("resolution_1e300", _resolution("1.0e+300"), "'resolution' must lie in [0.0001, 100]"),
    Case("resolution_1e-300", _resolution("1e-300"), "'resolution' must lie in [0.0001, 100]"),
    Case("origin_1e308", _origin_huge, "'origin' x must lie in"),
    Case("alias_bomb_9", _alias_bomb(9), "YAML aliases (*a9) are not allowed"),
    Case("alias_bomb_10", _alias_bomb(10), "YAML aliases (*a10) are not allowed"),
    Case("echo_gz_10M_beams", _echo_10m_beams, "over the limit of 16777216 bytes (--max-record-bytes)"),
    Case("echo_gz_flow_8M_beams", _echo_flow_8m_beams, "ranges holds more than"),
    Case("log_gz_3GiB_no_newline", _log_no_newline(3 << 30), "line 1 has more than 16777216 bytes"),
    Case("log_gz_5GiB_no_newline", _log_no_newline(5 << 30), "line 1 has more than 16777216 bytes"),
    Case("log_gz_3GiB_comments", _log_comments, "(--max-text-bytes)"),
    Case("mcap_bitflip", _bitflip_mcap, "cannot read bag: Could not parse: 'MSG: tf\\x12_msgs"),
    Case("control_bytes_in_values", _control_bytes, "\\x1b[31mred\\nsecond line"),
    Case("control_bytes_in_path", _control_path, "scan\\x1b[2J\\nname.yaml: no such file"),
    Case("sigma_r_1e300", _flag("--sigma-r", "1e300"), "sigma_r must lie in [0, 10] m"),
    Case("lidar_pose_1e308", _flag("--lidar-pose", "1e308", "0", "0"), "--lidar-pose x and y must lie in"),
    Case("region_1e308", _flag("--region", "0", "0", "1e308", "1"), "region bound must lie in"),
    Case("grid_yaw_step_0.01", _flag("--method", "grid", "--yaw-step", "0.01"), "36000 coarse headings"),
    Case("grid_search_poses", _flag("--method", "grid", "--xy-step", "0.01", "--yaw-step", "0.1",
                                    "--max-search-poses", "1000"), "(--max-search-poses)"),
    Case("top_k_1000000", _flag("--top-k", "1000000"), "top_k 1000000 is over the limit of 100 (--max-top-k)"),
    Case("out_dev_null", _flag("--out", "/dev/null"), "/dev/null: not a regular file but a character device"),
    Case("out_fifo", _out_fifo, "not a regular file but a FIFO"),
]


@pytest.fixture(scope="module")
def hostile(tmp_path_factory: pytest.TempPathFactory) -> dict[str, list[str]]:
    folder = tmp_path_factory.mktemp("hostile")
    return {case.name: case.build(folder) for case in CASES}


@pytest.mark.parametrize("case", [c for c in CASES if not c.name.startswith(("out_", "sigma", "lidar", "region",
                                                                               "grid", "top_k"))],
                         ids=lambda c: c.name)
def test_each_loader_refuses_in_one_line(hostile: dict[str, list[str]], case: Case) -> None:
    argv = hostile[case.name]
    map_path, scan_path = Path(argv[2]), Path(argv[4])
    with pytest.raises(LocalizerError) as info:
        load_map(map_path)
        read_scans(scan_path)
    line = format_error(info.value)
    assert case.expect in line
    assert "\n" not in line and len(line) <= 400


def test_the_10000_png_is_small(hostile: dict[str, list[str]]) -> None:
    png = Path(hostile["png_10000x10000"][2]).with_name("huge.png")
    assert png.stat().st_size < 200_000
