"""Small hostile files that cost gigabytes if read naively: compressed bags, images, clouds, dumps.

Each builder writes a real file (a bag written by ``rosbags``' writers, then its chunk
replaced) into a folder and returns its path. The compressed payloads are concatenated
streams of one small compressed block of zeros, so that a 1 GiB bomb costs a few
milliseconds and a few KB to make. Used by ``tests/test_bombs.py`` and by the fuzzer's
seeds (``tests/test_fuzz_readers.py``).
"""

from __future__ import annotations

import bz2
import struct
import zlib
from pathlib import Path

import lz4.frame
import numpy as np

from tests.test_hostile_files import png_chunk

try:
    from compression import zstd  # type: ignore[import-not-found]
except ImportError:
    from backports import zstd  # type: ignore[import-not-found,no-redef]

GIB = 1 << 30
_BLOCK = 1 << 20
_BAG1_MAGIC = b"#ROSBAG V2.0\n"


def zeros_stream(fmt: str, total: int) -> bytes:
    """``total`` zero bytes (a multiple of 1 MiB) compressed as concatenated ``fmt`` streams."""
    one = {"bz2": bz2.compress, "lz4": lz4.frame.compress, "zstd": zstd.compress}[fmt](bytes(_BLOCK))
    return one * (total // _BLOCK)


def _scan_bag(path: Path, kind: str, count: int = 3, beams: int = 12, compress: str = "") -> Path:
    """A bag of ``count`` random LaserScans, written by rosbags (compressed when asked)."""
    from rosbags.rosbag1 import Writer as Writer1
    from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin
    from rosbags.rosbag2 import Writer as Writer2

    from tests.test_scans_bag import ros1_store, ros2_store, scan_msg

    rng = np.random.default_rng(1)
    if kind == "bag1":
        ts, writer = ros1_store(), Writer1(path)
        if compress:
            writer.set_compression(getattr(Writer1.CompressionFormat, compress.upper()))
        serialize = ts.serialize_ros1
    else:
        ts = ros2_store()
        plugin = StoragePlugin.MCAP if kind == "mcap" else StoragePlugin.SQLITE3
        writer = Writer2(path, version=9, storage_plugin=plugin)
        if compress:
            mode = {"storage": CompressionMode.STORAGE, "file": CompressionMode.FILE,
                    "message": CompressionMode.MESSAGE}[compress]
            writer.set_compression(mode, CompressionFormat.ZSTD)
        serialize = ts.serialize_cdr
    scan_type = "sensor_msgs/msg/LaserScan"
    with writer:
        conn = writer.add_connection("/scan", scan_type, typestore=ts)
        for i in range(count):
            ranges = (1.0 + 4.0 * rng.random(beams)).tolist()
            writer.write(conn, 10 + i, serialize(scan_msg(ts, ranges, sec=5 + i), scan_type))
    return path


def _bag1_records(data: bytes) -> list[tuple[int, dict[str, bytes], int, int]]:
    """``(start, fields, data_start, data_end)`` of every record of a ROS 1 bag."""
    out = []
    pos = len(_BAG1_MAGIC)
    while pos + 4 <= len(data):
        (hlen,) = struct.unpack_from("<I", data, pos)
        fields: dict[str, bytes] = {}
        at = pos + 4
        while at < pos + 4 + hlen:
            (n,) = struct.unpack_from("<I", data, at)
            name, _, value = data[at + 4 : at + 4 + n].partition(b"=")
            fields[name.decode()] = value
            at += 4 + n
        (dlen,) = struct.unpack_from("<I", data, at)
        out.append((pos, fields, at + 4, at + 4 + dlen))
        pos = at + 4 + dlen
    return out


def ros1_bomb(folder: Path, fmt: str = "bz2", inflate: int = GIB) -> Path:
    """A ROS 1 bag whose one chunk (``fmt``: bz2 or lz4) inflates to ``inflate`` bytes.

    The chunk keeps its header (which still claims its old, small size) and its index;
    only its data is replaced, and the bag header's ``index_pos`` moved to match.
    """
    path = _scan_bag(folder / f"bomb_{fmt}.bag", "bag1", compress=fmt)
    data = bytearray(path.read_bytes())
    records = _bag1_records(bytes(data))
    (chunk,) = [r for r in records if r[1].get("op") == b"\x05"]
    _, fields, start, end = chunk
    new = zeros_stream(fmt, inflate)
    data[start - 4 : end] = struct.pack("<I", len(new)) + new
    header_start, header_fields, _, _ = next(r for r in records if r[1].get("op") == b"\x03")
    (index_pos,) = struct.unpack("<Q", header_fields["index_pos"])
    at = bytes(data).index(b"index_pos=", header_start) + len(b"index_pos=")
    data[at : at + 8] = struct.pack("<Q", index_pos + len(new) - (end - start))
    path.write_bytes(bytes(data))
    return path


def mcap_bomb(folder: Path, inflate: int = GIB) -> Path:
    """An MCAP file whose zstd chunk inflates to ``inflate`` bytes while it claims its old size.

    The chunk's compressed records are replaced in place (the file keeps every offset) by
    zstd frames of zeros, padded with a skippable frame to the old length.
    """
    from rosbags.rosbag2 import StoragePlugin  # noqa: F401  (the writer below needs rosbags)

    bag = _scan_bag(folder / "bomb_mcap", "mcap", count=1500, compress="storage")
    path = next(bag.glob("*.mcap"))
    data = bytearray(path.read_bytes())
    pos = 8
    while data[pos] != 0x06:
        (length,) = struct.unpack_from("<Q", data, pos + 1)
        pos += 9 + length
    (clen,) = struct.unpack_from("<I", data, pos + 9 + 28)
    assert data[pos + 9 + 32 : pos + 9 + 32 + clen] == b"zstd"
    at = pos + 9 + 32 + clen
    (rec_len,) = struct.unpack_from("<Q", data, at)
    bomb = zeros_stream("zstd", inflate)
    pad = rec_len - len(bomb) - 8
    assert pad >= 0, (rec_len, len(bomb))
    data[at + 8 : at + 8 + rec_len] = bomb + struct.pack("<II", 0x184D2A50, pad) + bytes(pad)
    out = folder / "bomb.mcap"
    out.write_bytes(bytes(data))
    return out


def compressed_db3(folder: Path, mode: str) -> Path:
    """A ROS 2 bag folder (sqlite3) compressed per ``mode``: "file" or "message" (zstd)."""
    return _scan_bag(folder / f"db3_{mode}", "db3", compress=mode)


def png(width: int, height: int, depth: int = 8, color_type: int = 0, extra: bytes = b"",
        idat: bytes | None = None) -> bytes:
    """A PNG of zero pixels, with ``extra`` chunks before its IDAT."""
    channels = {0: 1, 2: 3, 4: 2, 6: 4}[color_type]
    row = 1 + width * channels * depth // 8
    if idat is None:
        comp = zlib.compressobj(9)
        idat = b"".join(comp.compress(bytes(row)) for _ in range(height)) + comp.flush()
    ihdr = struct.pack(">IIBBBBB", width, height, depth, color_type, 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + png_chunk(b"IHDR", ihdr) + extra + png_chunk(b"IDAT", idat)
            + png_chunk(b"IEND", b""))
