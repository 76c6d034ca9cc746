"""Bag chunks: the size each one claims to inflate to, checked before ``rosbags`` decompresses it.

``rosbags`` decompresses every chunk of a ROS 1 ``.bag`` or an MCAP file whole, so a
small file can claim (and take) gigabytes. `check_chunks` walks the record headers of
the file (not its data) and refuses a chunk whose declared uncompressed size is over the
``chunk_bytes`` limit (`localizer.limits`). It only reads headers: a damaged file is left
to ``rosbags`` to report, and a walk stops after `MAX_RECORDS` records.
"""

from __future__ import annotations

import struct
from pathlib import Path
from typing import BinaryIO

from .. import limits
from ..errors import ScanError

MAX_RECORDS = 1_000_000
"""Records walked per file at most (a file of tiny records would take long to walk)."""

_MCAP_MAGIC = b"\x89MCAP0\r\n"
_BAG1_MAGIC = b"#ROSBAG V2.0\n"


def check_chunks(bag: Path, label: str) -> None:
    """Refuse a bag (file or ROS 2 folder) with a chunk that claims more than ``chunk_bytes``."""
    if bag.is_dir():
        files = sorted(f for f in bag.iterdir() if f.suffix == ".mcap")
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


def _refuse(label: str, size: int, offset: int) -> None:
    limit = limits.active().chunk_bytes
    if size > limit:
        raise ScanError(
            f"{label}: the chunk at byte {offset} inflates to {size} bytes, {limits.over('chunk_bytes', 'bytes')}"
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
        header = raw.read(header_len)
        data_len_bytes = raw.read(4)
        if len(header) < header_len or len(data_len_bytes) < 4:
            return
        fields = _fields(header)
        if fields.get("op") == b"\x05" and len(fields.get("size", b"")) == 4:
            (uncompressed,) = struct.unpack("<I", fields["size"])
            _refuse(label, uncompressed, pos)
        (data_len,) = struct.unpack("<I", data_len_bytes)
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
