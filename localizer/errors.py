r"""One exception family for everything a user can get wrong, and how to show it on one line.

The CLI prints `format_error` of the error after ``globloc: error:`` and exits with 2; the
GUI shows the same text as a notification. Messages name the file (or argument) and the
bad value. Values from the input go into messages through `shown` (a short repr) and
messages of other libraries through `summarize`, so that a message stays one short line
whatever the input holds.

Examples
--------
>>> format_error(MapError("m.yaml: got 'a\nb\x1b[31m'"))
"m.yaml: got 'a\\nb\\x1b[31m'"
>>> shown(list(range(100)))
'[0, 1, 2, 3, ...]'
"""

from __future__ import annotations

import reprlib
import unicodedata

MESSAGE_CHARS = 400
"""Longest message shown, in characters (after escaping)."""

_ESCAPES = {"\n": "\\n", "\r": "\\r", "\t": "\\t"}
_UNPRINTABLE = frozenset({"Cc", "Cf", "Cs", "Co", "Cn", "Zl", "Zp"})
_REPR = reprlib.Repr()
_REPR.maxlevel = 2
_REPR.maxlist = _REPR.maxtuple = _REPR.maxset = _REPR.maxfrozenset = _REPR.maxdeque = 4
_REPR.maxdict = 4
_REPR.maxstring = 60
_REPR.maxother = 60
_REPR.maxlong = 40


class LocalizerError(Exception):
    """Base class of all user-facing errors."""


class MapError(LocalizerError):
    """A map YAML or image that cannot be read as map_server reads it."""


class ScanError(LocalizerError):
    """A scan file that cannot be read, or holds no usable ranges."""


class ConfigError(LocalizerError):
    """A parameter outside its allowed range."""


class ExportError(LocalizerError):
    """A pose that cannot be exported (for example, no valid covariance)."""


class OutputError(LocalizerError):
    """A file that globloc will not write: a device, a folder, a symlink loop, ..."""


class RosError(LocalizerError):
    """ROS 2 support missing (the ``globloc[ros]`` extra), a bad message, or a graph problem."""


def _escape(ch: str) -> str:
    if ch in _ESCAPES:
        return _ESCAPES[ch]
    if ch.isprintable() or unicodedata.category(ch) not in _UNPRINTABLE:
        return ch  # printable, or a space other than " " (still one line)
    code = ord(ch)
    return f"\\x{code:02x}" if code < 0x100 else f"\\u{code:04x}" if code < 0x10000 else f"\\U{code:08x}"


def one_line(text: str, limit: int = MESSAGE_CHARS) -> str:
    r"""``text`` as one printable line: line breaks and control characters escaped, length capped.

    Parameters
    ----------
    text : str
        Any text (a path, a message, bytes decoded with ``surrogateescape``).
    limit : int
        The most characters returned; a longer text ends in ``...``.

    Returns
    -------
    str
        ``\n``, ``\r`` and ``\t`` as those two characters; other control, format,
        surrogate and line-separator characters as ``\xNN`` / ``\uNNNN``.
    """
    head = text[: limit + 1]  # escaping never shortens, so nothing beyond is ever shown
    out = "".join(_escape(ch) for ch in head)
    if len(out) > limit or len(text) > len(head):
        out = out[: max(limit - 3, 0)] + "..."
    return out


def shown(value: object, limit: int = 60) -> str:
    """A short, one-line repr of a value from the input, for messages.

    Lists and mappings show their first few items, strings their first characters, and
    nesting stops two levels down, so that no input (an alias bomb, a megabyte of text)
    makes a long message or takes long to show.
    """
    try:
        text = _REPR.repr(value)
    except Exception:  # a repr that fails must not hide the error being reported
        text = f"<{type(value).__name__}>"
    return one_line(text, limit)


def summarize(err: BaseException | str, limit: int = 160) -> str:
    """A one-line summary of another library's exception (or its text), for the end of our message.

    Whitespace runs (line breaks included) become one space, control characters are
    escaped and the text is capped at ``limit`` characters; an empty message gives the
    exception's type name.
    """
    if isinstance(err, str):
        text, name = err, "error"
    else:
        name = type(err).__name__
        try:
            text = str(err)
        except Exception:
            text = ""
    text = " ".join(text[: 8 * limit].split())
    return one_line(text or name, limit)


def format_error(err: BaseException) -> str:
    """The one line that the CLI and the GUI show for an error.

    A `LocalizerError` shows its message (escaped and capped, see `one_line`); anything
    else is a bug and shows as ``internal error (Type: summary)``.
    """
    if isinstance(err, LocalizerError):
        return one_line(str(err))
    return f"internal error ({type(err).__name__}: {summarize(err)})"
