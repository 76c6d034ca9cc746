"""Bag chunks: the size each one claims to inflate to, and a cap on what it really inflates to.

``rosbags`` decompresses every chunk of a ROS 1 ``.bag`` or an MCAP file whole, so a
small file can claim (and take) gigabytes. Two checks bound it:

* `check_chunks` walks the record headers of the file (not its data) and refuses a chunk
  whose data, or whose declared uncompressed size, is over the ``chunk_bytes`` limit
  (`localizer.limits`), and a ROS 1 record header over ``record_bytes``, at once. It only
  reads headers: a damaged file is left to ``rosbags`` to report, and a walk stops after
  `MAX_RECORDS` records.
* the claim can be false (a ROS 1 chunk's ``size`` is not even read by ``rosbags``), so
  `cap_decompressors` replaces the decompressors of ``rosbags``' ROS 1 and MCAP readers
  by streamed ones that stop once the output passes ``chunk_bytes`` (and, for MCAP, the
  size the chunk claims): `ChunkTooLarge`. A bomb costs at most ``chunk_bytes`` of memory.

ROS 2 bags compressed per file or per message (``compression_mode`` in
``metadata.yaml``) are refused before ``rosbags`` opens them (`refuse_compressed`): it
inflates a compressed file whole into the temporary folder.
"""

from __future__ import annotations

import bz2
import functools
import struct
from collections.abc import Callable
from pathlib import Path
from typing import Any, BinaryIO

from .. import limits
from ..errors import ScanError

MAX_RECORDS = 1_000_000
"""Records walked per file at most (a file of tiny records would take long to walk)."""

FEED_BYTES = 1 << 20
"""Compressed bytes given to a decompressor at a time."""

MAX_STREAMS = 10_000
"""Compressed streams (bz2 streams, zstd or lz4 frames) one chunk may hold; a writer makes one."""

_MCAP_MAGIC = b"\x89MCAP0\r\n"
_BAG1_MAGIC = b"#ROSBAG V2.0\n"
_MCAP_CHUNK_FIELDS = 4096  # an MCAP chunk's fields before its records: times, sizes, CRC, compression name


class ChunkTooLarge(Exception):
    """A chunk inflated past ``chunk_bytes`` (or its own claim); `_bag_errors` names the file."""


def check_chunks(bag: Path, label: str) -> None:
    """Refuse a bag (file or ROS 2 folder) with a chunk that claims more than ``chunk_bytes``."""
    if bag.is_dir():
        files = sorted(f for f in bag.iterdir() if f.suffix == ".mcap" and f.is_file())
    else:
        files = [bag] if bag.suffix in (".mcap", ".bag") else []
    for path in files:
        try:
            with path.open("rb") as raw:
                head = raw.read(len(_BAG1_MAGIC))
                if head.startswith(_MCAP_MAGIC):
                    _walk_mcap(raw, label)
                elif head == _BAG1_MAGIC:
                    _walk_bag1(raw, label)
        except (OSError, ValueError, OverflowError, struct.error):
            continue  # unreadable, cut short or a length past any file: rosbags will say so


def _refuse(label: str, size: int, offset: int, verb: str = "inflates to") -> None:
    """Refuse a chunk whose data (``verb``: "holds") or claimed inflated size is over ``chunk_bytes``."""
    limit = limits.active().chunk_bytes
    if size > limit:
        raise ScanError(
            f"{label}: the chunk at byte {offset} {verb} {size} bytes, {limits.over('chunk_bytes', 'bytes')}"
        )


def _walk_mcap(raw: BinaryIO, label: str) -> None:
    """MCAP records: opcode (u8), length (u64), content; a chunk (0x06) holds its uncompressed size."""
    pos = len(_MCAP_MAGIC)
    raw.seek(pos)
    for _ in range(MAX_RECORDS):
        head = raw.read(9)
        if len(head) < 9:
            return
        op, length = struct.unpack("<BQ", head)
        if op == 0x06:
            content = raw.read(24)
            if len(content) < 24:
                return
            _, _, uncompressed = struct.unpack("<QQQ", content)
            _refuse(label, uncompressed, pos)
            _refuse(label, length - _MCAP_CHUNK_FIELDS, pos, "holds")
        elif op == 0x02:  # the footer: nothing after it
            return
        pos += 9 + length
        raw.seek(pos)


def _walk_bag1(raw: BinaryIO, label: str) -> None:
    """ROS 1 records: header length (u32), fields ``name=value``, data length (u32), data."""
    pos = len(_BAG1_MAGIC)
    raw.seek(pos)
    for _ in range(MAX_RECORDS):
        size = raw.read(4)
        if len(size) < 4:
            return
        (header_len,) = struct.unpack("<I", size)
        if header_len > limits.active().record_bytes:
            raise ScanError(f"{label}: the record at byte {pos} has a header of {header_len} bytes, "
                            f"{limits.over('record_bytes', 'bytes')}")
        header = raw.read(header_len)
        data_len_bytes = raw.read(4)
        if len(header) < header_len or len(data_len_bytes) < 4:
            return
        fields = _fields(header)
        if fields.get("op") == b"\x05" and len(fields.get("size", b"")) == 4:
            (uncompressed,) = struct.unpack("<I", fields["size"])
            _refuse(label, uncompressed, pos)
        (data_len,) = struct.unpack("<I", data_len_bytes)
        if fields.get("op") == b"\x05":
            _refuse(label, data_len, pos, "holds")
        pos += 8 + header_len + data_len
        raw.seek(pos)


def _fields(header: bytes) -> dict[str, bytes]:
    out: dict[str, bytes] = {}
    at = 0
    while at + 4 <= len(header):
        (n,) = struct.unpack_from("<I", header, at)
        field = header[at + 4 : at + 4 + n]
        name, sep, value = field.partition(b"=")
        if sep:
            out[name.decode("latin-1")] = value
        at += 4 + n
    return out


def refuse_compressed(metadata: object, label: str) -> None:
    """Refuse a ROS 2 bag whose ``metadata.yaml`` says its files or messages are compressed."""
    info = metadata.get("rosbag2_bagfile_information") if isinstance(metadata, dict) else None
    mode = str(info.get("compression_mode") or "").lower() if isinstance(info, dict) else ""
    if mode not in ("", "none"):
        fmt = str(info.get("compression_format") or "?")[:20] if isinstance(info, dict) else "?"
        raise ScanError(
            f"{label}: a ROS 2 bag compressed per {mode[:20]} ({fmt}) is not read: its data would be inflated "
            "without a bound; decompress it first (ros2 bag convert, with compression_mode: none)"
        )


def inflate(make: Callable[[], Any], data: bytes, cap: int, claim: int | None = None) -> bytes:
    """Decompress ``data`` (one or more concatenated streams) streamed, refusing more than ``cap`` bytes.

    ``make`` builds a decompressor object with ``decompress(data, max_length)``, ``eof``,
    ``needs_input`` and ``unused_data`` (``bz2``, ``zstd``, ``lz4.frame``). The input is fed
    `FEED_BYTES` at a time, so that many small streams cost linear time. Raises
    `ChunkTooLarge` once the output would pass ``cap`` or there are more than
    `MAX_STREAMS` streams; ``ValueError`` on a stream cut short.
    """
    view = memoryview(data)
    out: list[bytes] = []
    total = pos = streams = 0
    feed: bytes | memoryview = b""
    while feed or pos < len(view):
        streams += 1
        if streams > MAX_STREAMS:
            raise ChunkTooLarge(f"more than {MAX_STREAMS} compressed streams in one chunk (corrupt)")
        dec = make()
        while True:
            if not feed and dec.needs_input:
                if pos >= len(view):
                    raise ValueError("compressed chunk cut short")
                feed, pos = view[pos : pos + FEED_BYTES], pos + FEED_BYTES
            piece = dec.decompress(feed, max_length=cap + 1 - total)
            feed = b""
            total += len(piece)
            if total > cap:
                if claim is not None and claim < limits.active().chunk_bytes:
                    raise ChunkTooLarge(f"a chunk inflates to more than the {claim} bytes it claims (corrupt)")
                raise ChunkTooLarge(f"a chunk inflates to {limits.over('chunk_bytes', 'bytes')}")
            if piece:
                out.append(piece)
            if dec.eof:
                feed = dec.unused_data  # at most one feed: the start of the next stream
                break
    return out[0] if len(out) == 1 else b"".join(out)


@functools.cache
def cap_decompressors() -> None:
    """Put streamed, capped decompressors into ``rosbags``' ROS 1 and MCAP readers (once)."""
    import lz4.frame  # type: ignore[import-untyped]
    from rosbags.rosbag1 import reader as rosbag1_reader
    from rosbags.rosbag2 import storage_mcap

    try:
        from compression import zstd  # type: ignore[import-not-found]
    except ImportError:  # before Python 3.14: what rosbags itself uses
        from backports import zstd

    def most() -> int:
        return limits.active().chunk_bytes

    def bag1(make: Callable[[], Any]) -> Callable[[bytes], bytes]:
        return lambda data: inflate(make, data, most())

    def mcap(make: Callable[[], Any]) -> Callable[[bytes, int], bytes]:
        return lambda data, size: inflate(make, data, min(size, most()), size)

    rosbag1_reader.decompressors.update(bz2=bag1(bz2.BZ2Decompressor), lz4=bag1(lz4.frame.LZ4FrameDecompressor))
    storage_mcap.DECOMPRESSORS.update(lz4=mcap(lz4.frame.LZ4FrameDecompressor), zstd=mcap(zstd.ZstdDecompressor))
