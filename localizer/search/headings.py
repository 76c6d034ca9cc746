"""The headings of the branch and bound, and where each search point lands under each.

Headings are ``2π/T`` apart with ``T >= 2π r_q / res`` (a multiple of 2^J), so that a
point at range ``r_q`` (`BnbConfig.heading_quantile` of the ranges: the 80th
percentile by default) moves by at most one cell between neighbouring headings. The farthest return
no longer sets T (a 40 m return made ~3000 headings); the points beyond ``r_q`` move
more than a cell per step, which the bounds cover (each point's footprint is its own
motion) and the σ² widening by half a heading step prices. The heading tables
hold, for every heading node of the tree, where each point lands and how far it moves
(`localizer.kernels.bnb`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from .._types import AnyArray, FloatArray, IntArray
from ..errors import LocalizerError
from ..kernels.bnb import _heading_tables
from ..model import ScanPoints
from .config import BnbConfig

GOLDEN = 0.6180339887498949


def heading_count(points: ScanPoints, resolution: float, cells: float = 1.0, quantile: float = 1.0) -> int:
    """Headings T over 360° so that a point at the ``quantile`` of the ranges (1: the
    farthest) moves at most ``cells`` cells between neighbouring headings.
    """
    ranges = np.hypot(points.xy[:, 0], points.xy[:, 1])
    r_max = float(np.quantile(ranges, quantile)) if len(points) else 0.0
    r_max = max(r_max, resolution)
    return max(8, int(math.ceil(2.0 * math.pi * r_max / (cells * resolution))))


def heading_levels(n_min: int, depth: int) -> tuple[int, int]:
    """``(T, J)``: T >= ``n_min`` headings, a multiple of 2^J, with at least 8 heading roots."""
    top_j = int(max(0, min(depth, math.floor(math.log2(max(n_min, 1))) - 3)))
    step = 1 << top_j
    return int(math.ceil(n_min / step) * step), top_j


@dataclass(frozen=True)
class HeadingTables:
    """Per heading node, where each point lands and how far it moves (see `kernels.bnb`).

    Attributes
    ----------
    n_headings : T; heading t is ``t * 2π/T`` in the grid frame.
    top : J, the level of the heading roots (2^J headings each).
    offsets : (J + 2,) first row of each level, then the row count.
    lo_r, lo_c, span : (rows, N) int32.
    fr, fc : (T, N) bilinear fractions of each heading.
    """

    n_headings: int
    top: int
    offsets: IntArray
    lo_r: AnyArray
    lo_c: AnyArray
    span: AnyArray
    fr: FloatArray
    fc: FloatArray

    @property
    def step(self) -> float:
        """The heading step [rad]."""
        return 2.0 * math.pi / self.n_headings

    def first_points(self, n: int) -> HeadingTables:
        """The tables of the first ``n`` points only."""
        return replace(
            self, lo_r=np.ascontiguousarray(self.lo_r[:, :n]), lo_c=np.ascontiguousarray(self.lo_c[:, :n]),
            span=np.ascontiguousarray(self.span[:, :n]), fr=np.ascontiguousarray(self.fr[:, :n]),
            fc=np.ascontiguousarray(self.fc[:, :n]),
        )


def heading_tables(px: FloatArray, py: FloatArray, resolution: float, n_headings: int, top: int) -> HeadingTables:
    """Tables of every heading node for levels 0..``top`` of ``n_headings`` headings."""
    if n_headings % (1 << top):
        raise LocalizerError(f"{n_headings} headings do not split into 2^{top} per root")
    counts = [n_headings >> j for j in range(top + 1)]
    offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    rows, n = int(offsets[-1]), len(px)
    lo_r = np.empty((rows, n), np.int32)
    lo_c = np.empty((rows, n), np.int32)
    span = np.empty((rows, n), np.int32)
    fr = np.empty((n_headings, n))
    fc = np.empty((n_headings, n))
    _heading_tables(
        np.ascontiguousarray(px, dtype=np.float64), np.ascontiguousarray(py, dtype=np.float64),
        float(resolution), 2.0 * math.pi / n_headings, offsets, lo_r, lo_c, span, fr, fc,
    )
    return HeadingTables(n_headings, top, offsets, lo_r, lo_c, span, fr, fc)


def search_points(
    points: ScanPoints, config: BnbConfig, resolution: float, reach: float = math.inf
) -> tuple[ScanPoints, int, int]:
    """The points that drive the search, T and J.

    ``config.points`` points, σ² widened by half a cell and half a heading step, in an
    order whose prefixes spread over the whole scan (so that a partial sum reaches the
    threshold early). Points beyond ``reach`` (`DistanceField.reach`) are left out: they
    land off the map at every pose, so they add the same cost to every pose, and keeping
    them would set T by a return the map cannot explain (a 900 m reading made 113 000
    headings and 1.3 GB of tables).
    """
    if len(points) == 0:
        raise LocalizerError("no scan points to search with")
    if not np.all(np.isfinite(points.xy)):
        raise LocalizerError("scan points must be finite")
    near = np.hypot(points.xy[:, 0], points.xy[:, 1]) <= reach
    if not near.any():
        raise LocalizerError(f"every scan point lies farther than {reach:.0f} m, beyond the whole map")
    if not near.all():
        points = points.subset(np.flatnonzero(near))
    pts = points.decimate(config.points)
    n_min = heading_count(pts, resolution, quantile=config.heading_quantile)
    n_headings, top_j = heading_levels(n_min, config.depth)
    pts = pts.inflated(resolution / 2, math.pi / n_headings)
    order = np.argsort((np.arange(len(pts)) * GOLDEN) % 1.0, kind="stable")
    return pts.subset(order), n_headings, top_j
