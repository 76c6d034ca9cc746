"""Min-pooled copies of the distance field and of the free space, for the branch and bound.

Both are built once per map (and per depth, or per search region) and kept by the
`localizer.prepared.PreparedMap`; `localizer.search.bnb` hands them to the kernels.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._types import AnyArray, BoolArray, IntArray
from .errors import LocalizerError
from .field import DistanceField
from .kernels.pyramid import _quantize_down, _sliding_min_cols, _sliding_min_rows

QUANTA_PER_CELL = 8  # pooled distances are stored as uint8 multiples of res/8 (capped at 255)


@dataclass(frozen=True)
class Pyramid:
    """Min-pooled levels of one distance field.

    Attributes
    ----------
    levels : (L, H, W) uint8; ``levels[k-1, a, b] * quantum`` is the minimum of the
        padded field over rows ``a..a+2^k`` and columns ``b..b+2^k`` (truncated at the
        far edges), rounded down to a multiple of ``quantum`` and capped at 255 of them.
    outside : ``field.outside`` in the same units.
    quantum : metres per unit, ``resolution / QUANTA_PER_CELL``.
    """

    levels: AnyArray
    outside: float
    quantum: float = 1.0

    @property
    def depth(self) -> int:
        """L, the number of pooled levels."""
        return int(self.levels.shape[0])

    @property
    def nbytes(self) -> int:
        """Memory held by the levels."""
        return int(self.levels.nbytes)


def build_pyramid(field: DistanceField, depth: int) -> Pyramid:
    """Min-pool ``field.distance`` over windows of ``2^k + 1`` cells, k = 1..depth.

    Each level is two separable van Herk / Gil-Werman passes over the field quantized
    down to uint8, O(cells) whatever the window. Rounding down keeps every pooled value a
    lower bound of the distances it pools; the cap (32 cells at 8 per cell) only loosens
    the bound of points farther than that from any wall.

    Examples
    --------
    >>> import numpy as np
    >>> from localizer.field import build_field
    >>> from localizer.maps import OccupancyMap
    >>> data = np.zeros((5, 5), np.int8); data[2, 2] = 100
    >>> p = build_pyramid(build_field(OccupancyMap(data, 1.0, (0.0, 0.0, 0.0)), pad_m=0.0), 1)
    >>> (p.levels[0, 0] * p.quantum).tolist()  # min over 3x3 windows from row 0
    [0.0, 0.0, 0.0, 1.0, 2.0]
    """
    if depth < 1:
        raise LocalizerError(f"pyramid depth must be >= 1, got {depth}")
    h, w = field.distance.shape
    quantum = field.resolution / QUANTA_PER_CELL
    base = np.empty((h, w), np.uint8)
    _quantize_down(field.distance, base, quantum, 255)
    levels = np.empty((depth, h, w), np.uint8)
    tmp = np.empty((h, w), np.uint8)
    for k in range(1, depth + 1):
        window = (1 << k) + 1
        _sliding_min_rows(base, tmp, window)
        _sliding_min_cols(tmp, levels[k - 1], window)
    out_q = np.empty((1, 1), np.uint8)
    _quantize_down(np.array([[field.outside]]), out_q, quantum, 255)
    return Pyramid(levels, float(out_q[0, 0]), quantum)


@dataclass(frozen=True)
class FreePyramid:
    """"Any allowed cell in the block" for blocks of ``2^k`` cells, k = 0..depth.

    Level k is the uint8 image ``flat[offsets[k]:offsets[k] + heights[k] * widths[k]]``
    of ``heights[k] × widths[k]`` blocks, block (i, j) covering map cells
    ``i 2^k .. (i+1) 2^k - 1`` (rows) and the same for columns; level 0 is the allowed
    mask itself.
    """

    flat: AnyArray
    offsets: IntArray
    widths: IntArray
    heights: IntArray

    def level(self, k: int) -> AnyArray:
        """Level ``k`` as a (heights[k], widths[k]) image."""
        start = int(self.offsets[k])
        h, w = int(self.heights[k]), int(self.widths[k])
        return self.flat[start : start + h * w].reshape(h, w)


def free_pyramid(allowed: BoolArray, depth: int) -> FreePyramid:
    """The `FreePyramid` of an allowed-cell mask, up to blocks of ``2^depth`` cells."""
    parts = [np.ascontiguousarray(allowed, dtype=np.uint8)]
    for _ in range(depth):
        prev = parts[-1]
        hp, wp = prev.shape
        padded = np.zeros((hp + hp % 2, wp + wp % 2), np.uint8)
        padded[:hp, :wp] = prev
        parts.append(padded.reshape(padded.shape[0] // 2, 2, padded.shape[1] // 2, 2).max(axis=(1, 3)))
    heights = np.array([p.shape[0] for p in parts], np.int64)
    widths = np.array([p.shape[1] for p in parts], np.int64)
    offsets = np.concatenate([[0], np.cumsum(heights * widths)[:-1]]).astype(np.int64)
    flat = np.ascontiguousarray(np.concatenate([p.ravel() for p in parts]))
    return FreePyramid(flat, offsets, widths, heights)
