r"""Map images: the size their header claims, checked before decoding, and a decode that prints nothing.

`read_header` parses the header of a PNG, PGM/PPM/PBM, BMP or JPEG file without
decoding it, so that an image too large for `limits.Limits.cells`, or whose decoded
pixels (pixels x channels x bytes per sample, from the header) pass
`limits.Limits.image_bytes`, is refused before a byte of pixels is allocated; it also
checks what it can cheaply: PNG chunk lengths and the CRCs of the critical chunks
(ancillary chunks are skipped, never copied), the PGM pixel bytes a binary PNM needs. A
progressive JPEG is refused: libjpeg takes many seconds on a small hostile one. `decode` runs
OpenCV with its log silenced and the C library's stderr (libpng writes there) captured,
and turns any failure into one `MapError` that summarises what the decoder said.

Examples
--------
>>> read_header(b"P5\n# a comment\n3 2\n255\n" + bytes(6), "m.pgm")
ImageHeader(kind='PGM', width=3, height=2)
>>> read_header(b"P5\n100000 100000\n255\n", "m.pgm")  # doctest: +ELLIPSIS
Traceback (most recent call last):
...
localizer.errors.MapError: m.pgm: image of 100000x100000 pixels is too large: ... (--max-cells)
"""

from __future__ import annotations

import contextlib
import os
import struct
import sys
import tempfile
import threading
import zlib
from collections.abc import Iterator
from dataclasses import dataclass

import cv2
import numpy as np

from . import limits
from .errors import MapError, one_line

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_PNG_DEPTHS = {0: (1, 2, 4, 8, 16), 2: (8, 16), 3: (1, 2, 4, 8), 4: (8, 16), 6: (8, 16)}
_PNG_CRITICAL = (b"IHDR", b"PLTE", b"IDAT", b"IEND")
_PNM_KINDS = {b"P1": "PBM", b"P2": "PGM", b"P3": "PPM", b"P4": "PBM", b"P5": "PGM", b"P6": "PPM"}
_PNM_WHITESPACE = b" \t\n\r\x0b\x0c"
_JPEG_SOF = frozenset({0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF})
_JPEG_PROGRESSIVE = frozenset({0xC2, 0xC6, 0xCA, 0xCE})
#: Channels OpenCV decodes a PNG colour type to (a palette becomes BGR, or BGRA with tRNS).
_PNG_CHANNELS = {0: 1, 2: 3, 3: 4, 4: 2, 6: 4}
#: How lines that libjpeg, libpng and OpenCV print start (kept back from the terminal).
_DECODER_LINES = ("libpng", "[ WARN", "[ERROR", "[ INFO", "Corrupt JPEG", "Premature end of JPEG", "Invalid SOS",
                  "Inconsistent progression", "Warning: unknown JFIF", "Bogus", "Unsupported JPEG", "Not a JPEG",
                  "Huffman", "Invalid JPEG", "Quantization table", "Unsupported marker")
_DECODE_LOCK = threading.Lock()
_CAPTURE_BYTES = 4096
FORMATS = "PNG, PGM, PPM, PBM, BMP or JPEG"


@dataclass(frozen=True)
class ImageHeader:
    """What an image file's header says: its kind and size in pixels."""

    kind: str
    width: int
    height: int


def read_header(content: bytes, where: str) -> ImageHeader:
    """The kind and size of an image, from its header; raises `MapError` if it is unusable.

    Checks, before any decoding: the size against `limits.Limits.cells`; for PNG, that
    every chunk fits in the file, that IHDR, IDAT and IEND are there and that the
    critical chunks' CRCs match; for a binary PGM/PPM/PBM, that the pixel bytes are all
    there.
    """
    if content.startswith(PNG_SIGNATURE):
        header = _png_header(content, where)
    elif content[:2] in _PNM_KINDS:
        header = _pnm_header(content, where)
    elif content.startswith(b"BM"):
        header = _bmp_header(content, where)
    elif content.startswith(b"\xff\xd8\xff"):
        header = _jpeg_header(content, where)
    else:
        raise MapError(f"{where}: cannot decode image (not a {FORMATS} file)")
    return header


def _check_size(kind: str, width: int, height: int, where: str, pixel_bytes: int = 1) -> ImageHeader:
    """Refuse a size of no pixels, over the ``cells`` limit, or whose decoded pixels pass ``image_bytes``."""
    if width < 1 or height < 1:
        raise MapError(f"{where}: cannot decode image ({kind} header claims {width}x{height} pixels)")
    cells = width * height
    if cells > limits.active().cells:
        raise MapError(f"{where}: image of {width}x{height} pixels is too large: {cells} cells, {limits.over('cells')}")
    decoded = cells * pixel_bytes
    if decoded > limits.active().image_bytes:
        raise MapError(f"{where}: image of {width}x{height} pixels is too large: it decodes to {decoded} bytes "
                       f"({pixel_bytes} per pixel), {limits.over('image_bytes', 'bytes')}")
    return ImageHeader(kind, width, height)


def _png_header(content: bytes, where: str) -> ImageHeader:
    pos = len(PNG_SIGNATURE)
    seen: list[bytes] = []
    header: ImageHeader | None = None
    color_type = -1
    while True:
        if pos + 8 > len(content):
            raise MapError(f"{where}: cannot decode image (PNG truncated at byte {pos}, before IEND)")
        length, ctype = struct.unpack_from(">I4s", content, pos)
        name = ctype.decode("latin-1")
        if length > 0x7FFFFFFF or not ctype.isalpha():
            raise MapError(f"{where}: cannot decode image (corrupt PNG chunk header at byte {pos})")
        end = pos + 12 + length
        if end > len(content):
            raise MapError(f"{where}: cannot decode image (PNG truncated: chunk {one_line(name)} at byte {pos} "
                           f"runs past the end)")
        if ctype in _PNG_CRITICAL:  # an ancillary chunk is skipped: not copied, its CRC not checked
            (crc,) = struct.unpack_from(">I", content, end - 4)
            if zlib.crc32(memoryview(content)[pos + 4 : end - 4]) != crc:
                raise MapError(f"{where}: cannot decode image (PNG chunk {name} at byte {pos} has a bad CRC: corrupt)")
        if not seen and ctype != b"IHDR":
            raise MapError(f"{where}: cannot decode image (PNG does not start with IHDR)")
        if ctype == b"IHDR":
            if seen or length != 13:
                raise MapError(f"{where}: cannot decode image (corrupt PNG IHDR)")
            width, height, depth, color_type, method, filt, interlace = struct.unpack_from(">IIBBBBB", content, pos + 8)
            if depth not in _PNG_DEPTHS.get(color_type, ()) or method or filt or interlace > 1:
                raise MapError(f"{where}: cannot decode image (PNG IHDR has bit depth {depth}, colour type "
                               f"{color_type}, compression {method}, filter {filt}, interlace {interlace})")
            sample = 2 if depth == 16 else 1
            header = _check_size("PNG", width, height, where, _PNG_CHANNELS[color_type] * sample)
        seen.append(ctype)
        pos = end
        if ctype == b"IEND":
            break
    if b"IDAT" not in seen:
        raise MapError(f"{where}: cannot decode image (PNG has no IDAT pixel data)")
    if color_type == 3 and b"PLTE" not in seen:
        raise MapError(f"{where}: cannot decode image (palette PNG without a PLTE chunk)")
    if header is None:  # unreachable: the first chunk is IHDR
        raise MapError(f"{where}: cannot decode image (PNG without IHDR)")
    return header


def pnm_fields(content: bytes, count: int) -> tuple[list[int], int] | None:
    """The first ``count`` numbers of a PNM header after the magic, and where the raster starts.

    Comments (``#`` to the end of the line) and whitespace separate the numbers; the
    raster starts one whitespace byte after the last. ``None`` when the header is not
    ``count`` decimal numbers within the first 64 KiB.
    """
    values: list[int] = []
    pos = 2
    end = min(len(content), 64 * 1024)
    while len(values) < count:
        while pos < end and (content[pos] in _PNM_WHITESPACE or content[pos] == 0x23):
            if content[pos] == 0x23:
                newline = content.find(b"\n", pos, end)
                pos = end if newline < 0 else newline
            pos += 1
        start = pos
        while pos < end and 0x30 <= content[pos] <= 0x39:
            pos += 1
        if pos == start or pos - start > 12 or (pos < end and content[pos] not in _PNM_WHITESPACE + b"#"):
            return None
        values.append(int(content[start:pos]))
    return values, pos + 1


def pgm_maxval(content: bytes) -> int | None:
    """The maxval of a binary or ASCII PGM header, or ``None`` for other formats."""
    if content[:2] not in (b"P5", b"P2"):
        return None
    tokens: list[bytes] = []
    for line in content[2:1024].split(b"\n"):
        tokens += line.split(b"#", 1)[0].split()
        if len(tokens) >= 3:
            break
    try:
        return int(tokens[2])
    except (IndexError, ValueError):
        return None


def _pnm_header(content: bytes, where: str) -> ImageHeader:
    magic = content[:2]
    kind = _PNM_KINDS[magic]
    bitmap = magic in (b"P1", b"P4")
    fields = pnm_fields(content, 2 if bitmap else 3)
    if fields is None:
        raise MapError(f"{where}: cannot decode image (corrupt or truncated {kind} header)")
    (width, height, *rest), raster = fields
    maxval = rest[0] if rest else 1
    header = _check_size(kind, width, height, where, (3 if kind == "PPM" else 1) * (2 if maxval > 255 else 1))
    if not 1 <= maxval <= 65535:
        raise MapError(f"{where}: cannot decode image ({kind} maxval {maxval} must lie in 1..65535)")
    if magic in (b"P4", b"P5", b"P6"):
        sample = 1 if maxval < 256 else 2
        row = (width + 7) // 8 if bitmap else width * sample * (3 if magic == b"P6" else 1)
        need, have = row * height, max(len(content) - raster, 0)
        if have < need:
            raise MapError(f"{where}: cannot decode image ({kind} truncated: {have} of {need} bytes of pixel data)")
    return header


def _bmp_header(content: bytes, where: str) -> ImageHeader:
    if len(content) < 26:
        raise MapError(f"{where}: cannot decode image (BMP header truncated)")
    (dib,) = struct.unpack_from("<I", content, 14)
    if dib == 12:
        width, height = struct.unpack_from("<HH", content, 18)
    elif dib >= 40 and len(content) >= 26:
        width, height = struct.unpack_from("<ii", content, 18)
    else:
        raise MapError(f"{where}: cannot decode image (BMP header of {dib} bytes)")
    return _check_size("BMP", width, abs(height), where, 4)  # OpenCV decodes a BMP to BGR or BGRA


def _jpeg_header(content: bytes, where: str) -> ImageHeader:
    pos = 2
    while pos + 4 <= len(content):
        if content[pos] != 0xFF:
            raise MapError(f"{where}: cannot decode image (corrupt JPEG marker at byte {pos})")
        marker = content[pos + 1]
        if marker == 0xFF:
            pos += 1
            continue
        if marker in (0x01, *range(0xD0, 0xD8)):
            pos += 2
            continue
        (length,) = struct.unpack_from(">H", content, pos + 2)
        if marker in _JPEG_SOF:
            if pos + 10 > len(content):
                break
            if marker in _JPEG_PROGRESSIVE:
                raise MapError(f"{where}: cannot decode image (progressive JPEG is not read; save the map as PNG "
                               "or PGM)")
            height, width = struct.unpack_from(">HH", content, pos + 5)
            return _check_size("JPEG", width, height, where, max(1, min(content[pos + 9], 4)))
        if marker == 0xDA or length < 2:
            break
        pos += 2 + length
    raise MapError(f"{where}: cannot decode image (JPEG without a frame header: truncated?)")


def decode(content: bytes, header: ImageHeader, where: str) -> np.ndarray:
    """Decode an image whose header passed `read_header`; nothing is printed.

    Returns the array as ``cv2.imdecode(..., IMREAD_UNCHANGED)`` does. Raises `MapError`
    when OpenCV cannot decode it, with the decoder's own complaint summarised, or when
    the decoded size is not the size the header claims.
    """
    with _quiet() as said:
        try:
            img = cv2.imdecode(np.frombuffer(content, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
        except cv2.error as err:
            img, failure = None, str(err)
        else:
            failure = ""
    if img is None:
        detail = _summary(failure or said())
        raise MapError(f"{where}: cannot decode image (not a valid {header.kind}, or truncated{detail})")
    if img.shape[:2] != (header.height, header.width):
        raise MapError(f"{where}: cannot decode image ({header.kind} decoded to {img.shape[1]}x{img.shape[0]} "
                       f"pixels, its header says {header.width}x{header.height})")
    return img


def _summary(text: str) -> str:
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    libpng = [line for line in lines if line.startswith("libpng")]
    pick = (libpng or lines or [""])[-1]
    return f": {one_line(pick, 120)}" if pick else ""


@contextlib.contextmanager
def _quiet() -> Iterator[_Said]:
    """Silence OpenCV's log and capture what C code writes to fd 2 while the block runs.

    One decode at a time holds fd 2; another thread's stderr output during it is passed
    on afterwards (only the decoder's libpng and OpenCV lines are kept back). Without a
    usable fd 2 (a daemon) the block just runs.
    """
    said = _Said()
    with _DECODE_LOCK:
        level = cv2.utils.logging.getLogLevel()
        cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)
        try:
            with _fd2_to(said):
                yield said
        finally:
            cv2.utils.logging.setLogLevel(level)


class _Said:
    """What the decoder wrote to stderr (call it once the block is over)."""

    text = ""

    def __call__(self) -> str:
        return self.text


@contextlib.contextmanager
def _fd2_to(said: _Said) -> Iterator[None]:
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError, AttributeError):
        yield
        return
    with contextlib.ExitStack() as stack:
        try:
            tmp = stack.enter_context(tempfile.TemporaryFile())
        except OSError:
            os.close(saved)
            yield
            return
        os.dup2(tmp.fileno(), 2)
        try:
            yield
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            tmp.seek(0)
            text = tmp.read(64 * _CAPTURE_BYTES).decode("utf-8", "replace")
            ours = [ln for ln in text.splitlines() if ln.startswith(_DECODER_LINES)]
            others = [ln for ln in text.splitlines() if ln and ln not in ours]
            said.text = "\n".join(ours)[-_CAPTURE_BYTES:]
            if others:
                with contextlib.suppress(OSError, ValueError):
                    os.write(2, ("\n".join(others) + "\n").encode())
