"""Screen layout, in pixels of a top-down view: label placement and the uncertainty scale.

Pure functions of arrays, no viser. The page looks straight down with north up, so a map
point ``(x, y)`` lands at pixel ``(x, y) / m_per_px`` (y up) up to a shift; everything here
works in those pixel units, and `app.panels.candidates` converts back to metres.

Label sizes follow viser 1.1.1's screen-space labels: the font's em is ``12 *
font_screen_scale`` CSS px whatever the zoom, with a background padded by 0.2 of a line.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence

import numpy as np

#: Screen-space font scale of the candidate labels (viser's em is 12 px times this).
LABEL_FONT_SCALE = 1.1
#: The smallest drawn size of an uncertainty ellipse by default: its minor diameter [px].
MIN_ELLIPSE_PX = 8.0
#: Free space kept between two labels, and between a label and a keep-out shape [px].
LABEL_GAP_PX = 3.0
#: Directions tried around an anchor, best first (up-right first, as map labels go).
_DIRECTIONS_DEG = (45.0, 135.0, -45.0, -135.0, 90.0, -90.0, 0.0, 180.0, 22.5, 157.5, -22.5, -157.5,
                   67.5, 112.5, -67.5, -112.5)
#: Rings tried outward from the anchor, in label heights.
_RINGS = 8


def label_size_px(text: str, font_scale: float = LABEL_FONT_SCALE) -> tuple[float, float]:
    """Width and height [px] of a screen-space label's background, slightly generous.

    An em is ``12 * font_scale`` px; a line is taken as 1.25 em and a glyph as 0.64 em
    (digits and ``#`` of the common sans fonts are 0.55-0.64 em), plus viser's padding
    of 0.2 line on each axis.
    """
    em = 12.0 * font_scale
    line = 1.25 * em
    pad = 0.2 * line
    return 0.64 * em * max(len(text), 1) + pad, line + pad


def metres_per_pixel(height_m: float, fov_rad: float, image_height_px: float) -> float:
    """Ground metres per CSS pixel for a camera ``height_m`` above the map, looking down."""
    if not (height_m > 0 and 0 < fov_rad < math.pi and image_height_px > 0):
        raise ValueError(f"need height > 0, 0 < fov < pi, image height > 0, got "
                         f"{height_m}, {fov_rad}, {image_height_px}")
    return 2.0 * height_m * math.tan(fov_rad / 2.0) / image_height_px


def nice_ceil(value: float) -> float:
    """The smallest of 1, 2, 5, 10, 20, 50, ... that is at least ``value`` (at least 1)."""
    if not math.isfinite(value) or value <= 1.0:
        return 1.0
    decade = 10.0 ** math.floor(math.log10(value))
    for step in (1.0, 2.0, 5.0, 10.0):
        if step * decade >= value * (1 - 1e-12):
            return step * decade
    return 10.0 * decade  # pragma: no cover - the loop always returns


def auto_scale(minor_diameters_m: Sequence[float], m_per_px: float, min_px: float = MIN_ELLIPSE_PX,
               max_scale: float = 1000.0) -> float:
    """The uncertainty scale that draws every ellipse at least ``min_px`` across.

    One factor for all candidates (so their sizes compare), rounded up to 1, 2, 5 × 10ⁿ
    and capped at ``max_scale``; 1 (true size) when they are big enough already or when
    there is no ellipse.

    >>> auto_scale([0.05, 0.2], m_per_px=0.05)  # 0.05 m is 1 px: 8 px needs x8, rounded to 10
    10.0
    """
    sizes = [d for d in minor_diameters_m if math.isfinite(d) and d > 0]
    if not sizes or not m_per_px > 0:
        return 1.0
    return min(nice_ceil(min_px * m_per_px / min(sizes)), max_scale)


def _box_hits_disc(centre: np.ndarray, half: np.ndarray, disc: np.ndarray, gap: float) -> bool:
    nearest = np.clip(disc[:2], centre - half, centre + half)
    return bool(np.hypot(*(nearest - disc[:2])) < disc[2] + gap)


def _box_hits_segment(centre: np.ndarray, half: np.ndarray, seg: np.ndarray, gap: float) -> bool:
    # Dense samples along the segment: exact enough at a gap of a few pixels.
    n = max(2, int(np.hypot(*(seg[1] - seg[0])) / 2.0) + 2)
    pts = seg[0] + np.linspace(0.0, 1.0, n)[:, None] * (seg[1] - seg[0])
    inside = np.all(np.abs(pts - centre) < half + gap, axis=1)
    return bool(inside.any())


def _overlap_area(centre: np.ndarray, half: np.ndarray, others: list[tuple[np.ndarray, np.ndarray]]) -> float:
    area = 0.0
    for c, h in others:
        d = np.minimum(centre + half, c + h) - np.maximum(centre - half, c - h)
        if np.all(d > 0):
            area += float(d[0] * d[1])
    return area


def _spots(anchor: np.ndarray, half: np.ndarray, clearance: float, gap: float) -> Iterator[tuple[int, np.ndarray]]:
    """Candidate centres around ``anchor``: 16 directions on rings growing outward."""
    for ring in range(_RINGS):
        reach = clearance + gap + ring * (2.0 * half[1] + gap)  # anchor to the box's near edge
        for deg in _DIRECTIONS_DEG:
            u = np.array([math.cos(math.radians(deg)), math.sin(math.radians(deg))])
            yield ring, anchor + u * (reach + abs(u[0]) * half[0] + abs(u[1]) * half[1])


def layout_labels(
    anchors: np.ndarray,
    sizes: np.ndarray,
    discs: np.ndarray | None = None,
    segments: np.ndarray | None = None,
    clearance: np.ndarray | None = None,
    gap: float = LABEL_GAP_PX,
) -> np.ndarray:
    """Centres [px] for labels that overlap neither each other nor the keep-out shapes.

    Parameters
    ----------
    anchors : (n, 2) what each label names, in priority order (the first is placed first).
    sizes : (n, 2) label width and height.
    discs : (m, 3) ``x, y, radius`` circles to keep clear (selection ring, markers, ellipses).
    segments : (k, 2, 2) segments to keep clear (arrows).
    clearance : (n,) how far from its anchor each label starts looking [px].
    gap : space kept around every label.

    Returns
    -------
    (n, 2) label centres. Each label takes the first free spot of 16 directions on 8
    rings growing outward from its anchor; when none is free, the spot that overlaps the
    labels placed before it least (keep-out shapes count more). Deterministic.
    """
    anchors = np.asarray(anchors, dtype=float).reshape(-1, 2)
    sizes = np.asarray(sizes, dtype=float).reshape(-1, 2)
    if len(sizes) != len(anchors):
        raise ValueError(f"anchors and sizes must have the same length, got {len(anchors)} and {len(sizes)}")
    discs_ = np.zeros((0, 3)) if discs is None else np.asarray(discs, dtype=float).reshape(-1, 3)
    segs = np.zeros((0, 2, 2)) if segments is None else np.asarray(segments, dtype=float).reshape(-1, 2, 2)
    clear = np.zeros(len(anchors)) if clearance is None else np.asarray(clearance, dtype=float).reshape(-1)
    placed: list[tuple[np.ndarray, np.ndarray]] = []
    out = np.zeros_like(anchors)
    for i, (anchor, size) in enumerate(zip(anchors, sizes, strict=True)):
        half = size / 2.0
        grown = [(c, h + gap) for c, h in placed]
        best, best_cost = anchor, math.inf
        for ring, centre in _spots(anchor, half, float(clear[i]), gap):
            hits = sum(_box_hits_disc(centre, half, d, gap) for d in discs_) + sum(
                _box_hits_segment(centre, half, s, gap) for s in segs)
            overlap = _overlap_area(centre, half, grown)
            if hits == 0 and overlap == 0.0:
                best = centre
                break
            cost = overlap + 1e4 * hits + ring
            if cost < best_cost:
                best, best_cost = centre, cost
        out[i] = best
        placed.append((best, half))
    return out


def boxes_overlap(centres: np.ndarray, sizes: np.ndarray) -> list[tuple[int, int]]:
    """Pairs ``(i, j)`` of axis-aligned boxes that overlap (touching is not overlapping)."""
    c, h = np.asarray(centres, dtype=float), np.asarray(sizes, dtype=float) / 2.0
    pairs = []
    for i in range(len(c)):
        for j in range(i + 1, len(c)):
            if np.all(np.abs(c[i] - c[j]) < h[i] + h[j]):
                pairs.append((i, j))
    return pairs
