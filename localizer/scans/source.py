"""The input side that every scan format shares: what a source is, its checks, its format.

A source is a path (a file, or a ROS 2 bag folder) or an `Upload` (a file name with its
bytes, from the GUI). `open_input` checks it once (it exists, is a regular file or a
folder, is not empty, is within the ``file_bytes`` limit) and gives an `Input`, the one thing
every format reader takes: it opens the bytes as a binary stream, reads the head that
`sniff` detects the `Format` from (once, on first use), and puts an upload on disk for
``rosbags``. `text_blocks` reads a text input block by block (gunzipped when the magic
says so) within the ``text_bytes`` limit, and `ScanBudget` counts the scans and beams of
a file against theirs (`localizer.limits`), so that every format reads them the same way.
"""

from __future__ import annotations

import contextlib
import enum
import functools
import gzip
import io
import os
import re
import tempfile
import zlib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO, TypeAlias, cast

from .. import limits
from ..errors import ScanError, summarize
from ..fileio import open_regular

MAX_FILE_BYTES = limits.DEFAULTS.file_bytes
"""The default limit on a scan file (or bag folder); in force: ``limits.active().file_bytes``."""

MAX_BEAMS = limits.DEFAULTS.beams
"""The default limit on beams in one scan; in force: ``limits.active().beams``."""

TEXT_BLOCK = 1 << 20
"""Bytes the text readers take from a stream at a time."""

_GZIP_MAGIC = b"\x1f\x8b"
_BAG1_MAGIC = b"#ROSBAG V2.0"
_SQLITE_MAGIC = b"SQLite format 3\x00"
_MCAP_MAGIC = b"\x89MCAP0\r\n"
_SNIFF_BYTES = 64 * 1024

_CARMEN_LINE = re.compile(
    rb"^(?:FLASER|RLASER|ROBOTLASER\d|RAWLASER\d|ODOM|PARAM|NEFF|SYNC|TRUEPOS|LASER\d)[ \t]",
    re.MULTILINE,
)
_PCD_HEAD = re.compile(rb"\A(?:[ \t]*(?:#[^\n]*)?\r?\n)*(?:VERSION|FIELDS)[ \t]")
_ECHO_KEY = re.compile(
    rb"^(?:header|angle_min|angle_max|angle_increment|range_max|ranges)[ \t]*:", re.MULTILINE
)


class Format(enum.Enum):
    """The scan formats that `read_scans` tells apart.

    ``ECHO``: a ``ros2 topic echo`` / ``rostopic echo`` YAML dump; ``CARMEN``: a CARMEN
    log; ``BAG1``: a ROS 1 ``.bag``; ``DB3`` and ``MCAP``: one ROS 2 storage file;
    ``BAG_DIR``: a ROS 2 bag folder (or its ``metadata.yaml``); ``PCD``: a PCL point
    cloud (a 3-D lidar, cut to a planar scan by `localizer.scans.pointcloud`).
    """

    ECHO = "echo"
    CARMEN = "carmen"
    BAG1 = "bag1"
    DB3 = "db3"
    MCAP = "mcap"
    BAG_DIR = "bag_dir"
    PCD = "pcd"

    @property
    def bag_suffix(self) -> str | None:
        """The suffix ``rosbags`` needs on a bag file of this format; ``None`` if not a bag file."""
        return _BAG_SUFFIX.get(self)


_BAG_SUFFIX = {Format.BAG1: ".bag", Format.DB3: ".db3", Format.MCAP: ".mcap"}
_FORMAT_BY_SUFFIX = {
    ".bag": Format.BAG1,
    ".db3": Format.DB3,
    ".mcap": Format.MCAP,
    ".log": Format.CARMEN,
    ".clf": Format.CARMEN,
    ".gz": Format.CARMEN,
    ".yaml": Format.ECHO,
    ".yml": Format.ECHO,
    ".pcd": Format.PCD,
}


@dataclass(frozen=True)
class Upload:
    """A file uploaded in the GUI: its original name and its bytes.

    Attributes
    ----------
    name : str
        The file name; it names the file in messages and tells the format when the
        content does not. A ROS 2 bag must be one ``.db3`` or ``.mcap`` file.
    content : bytes
        The file's bytes.
    """

    name: str
    content: bytes


ScanSource: TypeAlias = str | os.PathLike[str] | Upload
"""What the readers accept: a path (a file or a ROS 2 bag folder) or an `Upload`."""


@dataclass(frozen=True)
class Input:
    """A source that passed the file checks, ready for one read (see `open_input`).

    Attributes
    ----------
    label : str
        How messages and ``LaserScan.source`` name it: the path as given, or the upload's
        file name (``"upload"`` when it has none).
    name : str
        The file name that the format is guessed from when the content does not tell.
    path : Path or None
        The file or folder on disk; ``None`` for an upload.
    content : bytes
        The upload's bytes (empty for a path).
    is_dir : bool
        Whether ``path`` is a folder (a ROS 2 bag folder, if anything).
    """

    label: str
    name: str
    path: Path | None = None
    content: bytes = b""
    is_dir: bool = False

    @functools.cached_property
    def head(self) -> bytes:
        """The first 64 KiB, that `sniff` reads (empty for a folder)."""
        if self.path is None:
            return self.content[:_SNIFF_BYTES]
        if self.is_dir:
            return b""
        with _open_binary(self.path, self.label) as raw:
            try:
                return raw.read(_SNIFF_BYTES)
            except OSError as err:
                raise ScanError(f"{self.label}: cannot read ({err.strerror or err})") from err

    @functools.cached_property
    def format(self) -> Format:
        """The detected format, sniffed on first use only (a folder is `Format.BAG_DIR`)."""
        if self.is_dir:
            return Format.BAG_DIR
        return sniff(self.head, self.name, self.label)

    def open_binary(self) -> BinaryIO:
        """The whole input as a binary stream: the open file, or the upload in memory."""
        if self.path is None:
            return io.BytesIO(self.content)
        if self.is_dir:
            raise ScanError(f"{self.label}: not a regular file")
        return _open_binary(self.path, self.label)

    @contextlib.contextmanager
    def on_disk(self) -> Iterator[Path]:
        """The input as a path: its own, or for an upload a temporary copy, removed on exit.

        ``rosbags`` reads files only, and picks its reader by suffix, so the copy is named
        after the upload with the suffix of its detected format.
        """
        if self.path is not None:
            yield self.path
            return
        stem = re.sub(r"[^A-Za-z0-9_.-]", "_", Path(self.label).stem) or "upload"
        suffix = self.format.bag_suffix or Path(self.name).suffix
        with tempfile.TemporaryDirectory(prefix="globloc-bag-") as tmp:
            path = Path(tmp) / f"{stem}{suffix}"
            try:
                path.write_bytes(self.content)
            except OSError as err:
                raise ScanError(f"{self.label}: cannot write a temporary copy ({err})") from err
            yield path


def open_input(source: ScanSource) -> Input:
    """Check a source and wrap it as an `Input`; the format is not sniffed yet.

    Parameters
    ----------
    source : str, path-like or Upload
        A file, a folder (a ROS 2 bag) or an upload.

    Returns
    -------
    Input

    Raises
    ------
    ScanError
        If the file does not exist, cannot be read, is not a regular file, is empty or is
        over the ``file_bytes`` limit (`localizer.limits`); if the upload is empty or over
        it. A folder is checked by the bag reader.
    """
    if isinstance(source, Upload):
        label = source.name or "upload"
        _check_size(len(source.content), label)
        if not source.content:
            raise ScanError(f"{label}: empty file")
        return Input(label, Path(label).name, content=source.content)
    path = Path(source)
    label = str(source)
    try:
        is_dir = path.is_dir()
    except (OSError, ValueError) as err:  # a name too long, a NUL byte
        raise ScanError(f"{label}: cannot read ({getattr(err, 'strerror', None) or err})") from err
    if is_dir:
        return Input(label, path.name, path=path, is_dir=True)
    _check_file(path, label)
    return Input(label, path.name, path=path)


def sniff(head: bytes, name: str, label: str) -> Format:
    """Detect the format from the first bytes, then from the file name.

    Parameters
    ----------
    head : bytes
        The first 64 KiB of the file (or all of it, when shorter).
    name : str
        The file name, whose suffix decides when the content does not.
    label : str
        How messages name the file.

    Returns
    -------
    Format
        Never `Format.BAG_DIR` for a folder (this reads files); `Format.BAG_DIR` means a
        ROS 2 ``metadata.yaml``.

    Raises
    ------
    ScanError
        If ``head`` is empty, is corrupt or empty gzip data, is a gzip-compressed bag, or
        neither the content nor the suffix tells the format.

    Notes
    -----
    In order: the ROS 1 bag, SQLite and MCAP magic bytes; for gzip, the decompressed head
    (a compressed bag is an error) with the suffix before ``.gz``; for text (no NUL byte),
    ``metadata.yaml`` or ``rosbag2_bagfile_information``, then ``# CARMEN`` or a CARMEN
    message keyword at a line start, then a LaserScan key at a line start; last the suffix
    (``.bag``, ``.db3``, ``.mcap``, ``.log``/``.clf``/``.gz``, ``.yaml``/``.yml``, ``.pcd``;
    never a bag suffix for gzip data). A PCD header (comment lines, then ``VERSION`` or
    ``FIELDS``) is recognised before the text formats, since binary PCD data holds NULs.
    """
    if not head:
        raise ScanError(f"{label}: empty file")
    suffix = Path(name).suffix.lower()
    if head.startswith(_BAG1_MAGIC):
        return Format.BAG1
    if head.startswith(_SQLITE_MAGIC):
        return Format.DB3
    if head.startswith(_MCAP_MAGIC):
        return Format.MCAP
    if _PCD_HEAD.match(head):
        return Format.PCD
    text = head
    gz = head.startswith(_GZIP_MAGIC)
    if gz:
        try:
            text = zlib.decompressobj(wbits=31).decompress(head, _SNIFF_BYTES)
        except zlib.error as err:
            raise ScanError(f"{label}: corrupt gzip data ({err})") from err
        if not text:
            raise ScanError(f"{label}: gzip holds no data (empty or truncated)")
        if text.startswith((_BAG1_MAGIC, _SQLITE_MAGIC, _MCAP_MAGIC)):
            raise ScanError(f"{label}: gzip-compressed bag; decompress it first")
        suffix = Path(Path(name).stem).suffix.lower() or ".gz"
    if b"\x00" not in text:
        if name == "metadata.yaml" or b"rosbag2_bagfile_information" in text:
            return Format.BAG_DIR
        if text.lstrip().startswith(b"# CARMEN") or _CARMEN_LINE.search(text):
            return Format.CARMEN
        if _ECHO_KEY.search(text):
            return Format.ECHO
    found = _FORMAT_BY_SUFFIX.get(suffix)
    if found is not None and not (gz and found.bag_suffix is not None):
        return found
    raise ScanError(
        f"{label}: unknown scan format (expected a ROS 1 .bag, a ROS 2 bag folder, .db3 "
        "or .mcap, a CARMEN log, a `ros2 topic echo` YAML dump, or a .pcd point cloud)"
    )


# --------------------------------------------------------------------------------------
# Files, limits and payloads


def _check_file(path: Path, label: str) -> None:
    """Raise unless ``path`` is a readable, non-empty regular file within the size limit."""
    try:
        size = path.stat().st_size
    except FileNotFoundError as err:
        raise ScanError(f"{label}: no such file") from err
    except OSError as err:
        raise ScanError(f"{label}: cannot read ({err.strerror or err})") from err
    if not path.is_file():
        raise ScanError(f"{label}: not a regular file")
    _check_size(size, label)
    if size == 0:
        raise ScanError(f"{label}: empty file")


def _check_size(size: int, label: str, what: str = "file") -> None:
    """Refuse inputs over the ``file_bytes`` limit."""
    if size > limits.active().file_bytes:
        raise ScanError(f"{label}: {what} has {size} bytes, {limits.over('file_bytes', 'bytes')}")


def _check_beams(n: int, where: str) -> None:
    """Refuse scans over the ``beams`` limit."""
    if n > limits.active().beams:
        raise ScanError(f"{where}: {n} beams in one scan, {limits.over('beams')}")


class ScanBudget:
    """The ``scans`` and ``total_beams`` limits of one file, counted as a reader goes."""

    def __init__(self, label: str) -> None:
        self.label = label
        self.scans = 0
        self.beams = 0

    def add(self, beams: int, where: str) -> None:
        """Count one more scan of ``beams`` beams; raise `ScanError` when a limit is passed."""
        _check_beams(beams, where)
        self.scans += 1
        self.beams += beams
        active = limits.active()
        if self.scans > active.scans:
            raise ScanError(f"{self.label}: more than {active.scans} scans in one file, {limits.over('scans')}")
        if self.beams > active.total_beams:
            raise ScanError(
                f"{self.label}: more than {active.total_beams} beams in the scans of one file, "
                f"{limits.over('total_beams')}"
            )


def _open_binary(path: Path, label: str) -> BinaryIO:
    """Open ``path`` for binary reading, a regular file only (`localizer.fileio.open_regular`:
    a FIFO swapped in after `_check_file` is refused, never waited on), as a `ScanError` on failure.
    """
    try:
        return open_regular(path)
    except (OSError, ValueError) as err:
        raise ScanError(f"{label}: cannot open ({getattr(err, 'strerror', None) or err})") from err


def _maybe_gunzip(raw: BinaryIO) -> tuple[BinaryIO, bool]:
    """The stream, wrapped in a gzip reader when it starts with the gzip magic; may raise OSError."""
    gz = raw.read(2) == _GZIP_MAGIC
    raw.seek(0)
    return (cast(BinaryIO, gzip.GzipFile(fileobj=raw, mode="rb")) if gz else raw), gz


def text_blocks(raw: BinaryIO, label: str) -> Iterator[bytes]:
    """The bytes of a text input in blocks of `TEXT_BLOCK` bytes, gunzipped when it starts with the magic.

    Raises `ScanError` when the text passes the ``text_bytes`` limit (counted after
    gunzip), when the gzip data is truncated or corrupt (saying how much text came before),
    or on a read error. Memory stays at one block whatever the input.
    """
    try:
        stream, gz = _maybe_gunzip(raw)
    except OSError as err:
        raise ScanError(f"{label}: cannot read ({err.strerror or err})") from err
    limit = limits.active().text_bytes
    total = 0
    while True:
        try:
            block = stream.read(TEXT_BLOCK)
        except (EOFError, OSError, zlib.error) as err:
            what = "truncated or corrupt gzip data" if gz else "read error"
            raise ScanError(f"{label}: {what} after {total} bytes of text ({summarize(err)})") from err
        if not block:
            return
        total += len(block)
        if total > limit:
            what = "decompressed data has" if gz else "file has"
            raise ScanError(f"{label}: {what} more than {limit} bytes of text, {limits.over('text_bytes', 'bytes')}")
        yield block
