"""What may reach the page: one-line text, and numbers in range.

viser sends every widget value and scene node to the browser as msgpack; an integer
beyond 64 bits cannot be packed, and one such message used to break the websocket of
every page (issue 9: a map with ``resolution: 1.0e+300``). The page therefore draws only
maps whose every coordinate lies within the library's bound (`check_map`), and clamps
the numbers it writes into widgets from typed-in values (`bounded`). Text goes out as one
escaped, capped line (`one_line`, the library's).
"""

from __future__ import annotations

import math

from localizer import MapError, OccupancyMap, limits
from localizer.errors import one_line as one_line

#: The largest map side drawn [m]: the library's coordinate bound.
MAX_EXTENT_M = limits.COORDINATE_M


def check_map(grid: OccupancyMap) -> None:
    """Raise `MapError` unless ``grid``'s resolution, origin and extent are finite and in range."""
    rows, cols = grid.shape
    ox, oy, oyaw = grid.origin
    numbers = (grid.resolution, ox, oy, oyaw, rows * grid.resolution, cols * grid.resolution)
    if not all(math.isfinite(float(v)) for v in numbers) or not grid.resolution > 0:
        raise MapError(f"{grid.source}: resolution and origin must be finite numbers, got "
                       f"{grid.resolution!r} and {grid.origin!r}")
    far = max(abs(ox), abs(oy)) + math.hypot(rows, cols) * grid.resolution
    if far > MAX_EXTENT_M:
        raise MapError(f"{grid.source}: the map reaches {far:.3g} m from the map frame's origin, "
                       f"beyond the {MAX_EXTENT_M:g} m that can be drawn")


def bounded(value: float, low: float, high: float, default: float) -> float:
    """``value`` clamped to ``[low, high]``; ``default`` when it is not a finite number."""
    try:
        v = float(value)
    except (TypeError, ValueError, OverflowError):
        return default
    return default if not math.isfinite(v) else min(max(v, low), high)


def bounded_int(value: float, low: int, high: int, default: int) -> int:
    """``value`` as an integer clamped to ``[low, high]`` (never one that msgpack cannot pack)."""
    return int(round(bounded(value, low, high, default)))


#: Markdown that would change how a line renders mid-sentence (HTML is made entities first).
_MD_SPECIAL = str.maketrans({c: "\\" + c for c in "\\`*[]"})


def md(text: str, limit: int = 400) -> str:
    """``text`` (a file name, a library message) as literal text inside markdown.

    viser renders raw HTML in markdown unsanitised (``Markdown.tsx``), so an uploaded
    file named ``<img onerror=...>.yaml`` must not reach it as HTML: ``&``, ``<``, ``>``
    become entities and emphasis, code and link marks are backslash-escaped; one line, capped.
    """
    flat = one_line(text, limit)
    return flat.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;").translate(_MD_SPECIAL)


def md_code(text: str, language: str = "text") -> str:
    """``text`` as a fenced code block that no backtick run in it can close."""
    longest = max((len(run) for run in text.split("\n") for run in _backtick_runs(run)), default=0)
    fence = "`" * max(3, longest + 1)
    return f"{fence}{language}\n{text}\n{fence}"


def _backtick_runs(line: str) -> list[str]:
    runs, current = [], ""
    for ch in line:
        if ch == "`":
            current += ch
        elif current:
            runs.append(current)
            current = ""
    return runs + ([current] if current else [])
