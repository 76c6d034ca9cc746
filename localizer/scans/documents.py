r"""The texts between the ``---`` lines of a YAML dump, read block by block.

`chunks` splits a ``ros2 topic echo`` dump (plain or gzip) into the texts between its
document separator lines without reading the whole file: memory stays at one block
plus one document, and every size limit (text, document, documents) is checked as the
bytes arrive. The split is the one of the regular expression
``^(?:---|\.\.\.)[ \t]*\r?$`` (multiline) over the whole text: a text after a
separator starts at the end of the separator line, its newline included.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from typing import BinaryIO

from .. import limits
from ..errors import ScanError
from .source import text_blocks

_SEPARATOR = re.compile(rb"\n(?:---|\.\.\.)[ \t]*\r?(?=\n)")
"""A document separator line (``---`` or ``...``), after the newline before it."""
_LAST_SEPARATOR = re.compile(rb"(?:---|\.\.\.)[ \t]*\r?")
_BOM = b"\xef\xbb\xbf"


def chunks(raw: BinaryIO, label: str) -> Iterator[tuple[int, str, bool]]:
    """Split a dump into the text between separator lines, reading it block by block.

    Yields ``(line, text, closed)``: the line number where the text starts (a text after
    a separator starts at the separator line's end), the text, and whether a separator
    line follows it. Raises `ScanError` for NUL bytes (binary data), a text that is not
    UTF-8, one longer than the ``record_bytes`` limit, more texts than the ``scans`` limit
    (plus one), and a file of only whitespace; `text_blocks` bounds the whole and reads gzip.
    """
    active = limits.active()
    cur = bytearray()
    cur_line, cur_offset, offset = 1, 0, 0
    tail = b""
    count = 0
    content = False
    head = True

    def emit(closed: bool) -> tuple[int, str, bool]:
        nonlocal count
        count += 1
        if count > active.scans + 1:
            raise ScanError(f"{label}: more than {active.scans} YAML documents, {limits.over('scans')}")
        try:
            return cur_line, cur.decode("utf-8"), closed
        except UnicodeDecodeError as err:
            raise ScanError(f"{label}: not UTF-8 text (byte {cur_offset + err.start})") from err

    def add(data: bytes) -> None:
        cur.extend(data)
        if len(cur) > active.record_bytes:
            raise ScanError(f"{label}: the document at line {cur_line} has more than {active.record_bytes} bytes, "
                            f"{limits.over('record_bytes', 'bytes')}")

    for block in text_blocks(raw, label):
        if b"\x00" in block:
            raise ScanError(f"{label}: binary data, not a YAML text dump")
        content = content or bool(block.strip())
        data = tail + block
        if head:
            if len(data) < len(_BOM) and _BOM.startswith(data):
                tail = data
                continue
            head = False
            if data.startswith(_BOM):
                data, offset = data[len(_BOM) :], len(_BOM)
                cur_offset = offset
        cut = data.rfind(b"\n") + 1
        whole, tail = data[:cut], data[cut:]
        pos = 0
        if b"---" in whole or b"..." in whole:
            for m in _SEPARATOR.finditer(b"\n" + whole):
                add(whole[pos : m.start()])
                yield emit(True)
                cur_line += cur.count(b"\n")
                cur.clear()
                pos = m.end() - 1
                cur_offset = offset + pos
        add(whole[pos:])
        offset += len(whole)
        if len(tail) > active.record_bytes:
            add(tail)
    if not content:
        raise ScanError(f"{label}: empty file")
    if tail.startswith(_BOM) and head:
        tail = tail[len(_BOM) :]
    if _LAST_SEPARATOR.fullmatch(tail) is not None:
        yield emit(True)
        cur_line += cur.count(b"\n")
        cur.clear()
    else:
        add(tail)
    yield emit(False)
