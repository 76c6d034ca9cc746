r"""The frames of a map and the one way to convert between them.

Three frames, and one function pair per neighbouring pair:

- **cell** ``(row, col)``: image order, row 0 at the *top* of the image, as the PGM stores
  it. Fractional cell coordinates put cell centres on integers.
- **grid frame G** ``(u, v)`` metres: origin at the lower-left corner of the lower-left
  cell, u along the columns, v up the image. The kernels work here.
- **map frame** ``(x, y)``: G placed by the map's ``origin = (x, y, yaw)`` (the pose of
  G in the map frame, to parent ``map`` from local ``G``, as map_server reads it).

=============================  ====================================================
cell → G                       `cell_to_grid`
G → cell (fractional)          `grid_to_cell`
G → cell (integer, the rule)   `cell_containing`, checked with `on_map`
G → map, map → G (points)      `grid_to_map`, `map_to_grid`
G → map, map → G (poses)       `poses_grid_to_map`, `poses_map_to_grid`
=============================  ====================================================

Coordinates travel as pairs of arrays, ``(rows, cols)``, ``(u, v)`` and ``(x, y)``, so
that masks over the whole map can be built by broadcasting a row and a column.

**The one rounding rule.** A point belongs to the cell that contains it:
``col = floor(u / res)``, ``row = n_rows - 1 - floor(v / res)``. A point on a cell edge
belongs to the cell above/right of the edge (in G). Every mask lookup of a pose goes
through `cell_containing`; the kernels sample the distance field with the same
convention (`localizer.kernels.common`).

Examples
--------
>>> frame = GridFrame(n_rows=4, n_cols=6, resolution=0.5, origin=(10.0, 20.0, 0.0))
>>> u, v = cell_to_grid(frame, np.array([0, 3]), np.array([0, 5]))  # two corner cells' centres
>>> u.tolist(), v.tolist()
([0.25, 2.75], [1.75, 0.25])
>>> [a.tolist() for a in grid_to_map(frame, u, v)]
[[10.25, 12.75], [21.75, 20.25]]
>>> cell_containing(frame, np.array([0.25, 2.0]), np.array([1.75, 0.0]))
(array([0, 3]), array([0, 4]))
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from ._types import BoolArray, FloatArray, IntArray
from .geometry import Pose, wrap_angles


@dataclass(frozen=True)
class GridFrame:
    """Where a grid of cells lies: its size, cell size and origin pose.

    Attributes
    ----------
    n_rows, n_cols : cells of the (unpadded) map.
    resolution : metres per cell.
    origin : pose of G (the lower-left corner of the map) in the map frame.
    """

    n_rows: int
    n_cols: int
    resolution: float
    origin: Pose

    @property
    def shape(self) -> tuple[int, int]:
        """``(rows, cols)``."""
        return (self.n_rows, self.n_cols)


class HasFrame(Protocol):
    """Anything placed in the map frame: a map, its distance field, a prepared map."""

    @property
    def frame(self) -> GridFrame: ...  # noqa: D102


def cell_to_grid(
    frame: GridFrame,
    rows: FloatArray | IntArray | float,
    cols: FloatArray | IntArray | float,
    within: tuple[FloatArray | float, FloatArray | float] = (0.5, 0.5),
) -> tuple[FloatArray, FloatArray]:
    """G coordinates ``(u, v)`` of a point inside cells ``(rows, cols)``.

    ``within`` is the point's place inside its cell in image order, ``(down, right)``
    from the cell's top-left corner in cells: ``(0.5, 0.5)`` (default) is the centre.
    """
    res = frame.resolution
    u = (np.asarray(cols, dtype=np.float64) + within[1]) * res
    v = (frame.n_rows - np.asarray(rows, dtype=np.float64) - within[0]) * res
    return u, v


def grid_to_cell(frame: GridFrame, u: FloatArray, v: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Fractional ``(rows, cols)`` of G points; cell centres land on integers."""
    cols = np.asarray(u, dtype=np.float64) / frame.resolution - 0.5
    rows = frame.n_rows - 0.5 - np.asarray(v, dtype=np.float64) / frame.resolution
    return rows, cols


def cell_containing(frame: GridFrame, u: FloatArray, v: FloatArray) -> tuple[IntArray, IntArray]:
    """Integer ``(rows, cols)`` of the cells that contain G points (the one rule).

    The indices may lie outside the map: check them with `on_map`.
    """
    cols = np.floor(np.asarray(u, dtype=np.float64) / frame.resolution).astype(np.int64)
    rows = frame.n_rows - 1 - np.floor(np.asarray(v, dtype=np.float64) / frame.resolution).astype(np.int64)
    return rows, cols


def on_map(frame: GridFrame, rows: IntArray, cols: IntArray) -> BoolArray:
    """Mask of the integer cells that lie on the map."""
    return (rows >= 0) & (rows < frame.n_rows) & (cols >= 0) & (cols < frame.n_cols)


def grid_to_map(frame: GridFrame, u: FloatArray, v: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Map-frame ``(x, y)`` of G coordinates (``u``, ``v`` broadcast together)."""
    ox, oy, oyaw = frame.origin
    c, s = math.cos(oyaw), math.sin(oyaw)
    return ox + c * u - s * v, oy + s * u + c * v


def map_to_grid(frame: GridFrame, x: FloatArray | float, y: FloatArray | float) -> tuple[FloatArray, FloatArray]:
    """G coordinates ``(u, v)`` of map-frame ``x``, ``y``."""
    ox, oy, oyaw = frame.origin
    c, s = math.cos(oyaw), math.sin(oyaw)
    dx, dy = np.asarray(x, dtype=np.float64) - ox, np.asarray(y, dtype=np.float64) - oy
    return c * dx + s * dy, -s * dx + c * dy


def poses_map_to_grid(frame: GridFrame, poses_map: FloatArray) -> FloatArray:
    """Map-frame poses ``(N, 3)`` in G; the yaw is not wrapped (the kernels need no wrap)."""
    ox, oy, oyaw = frame.origin
    c, s = math.cos(oyaw), math.sin(oyaw)
    p = np.atleast_2d(np.asarray(poses_map, dtype=np.float64))
    dx, dy = p[:, 0] - ox, p[:, 1] - oy
    out = np.empty_like(p)
    out[:, 0] = c * dx + s * dy
    out[:, 1] = -s * dx + c * dy
    out[:, 2] = p[:, 2] - oyaw
    return np.ascontiguousarray(out)


def poses_grid_to_map(frame: GridFrame, poses_grid: FloatArray) -> FloatArray:
    """G poses ``(N, 3)`` in the map frame, yaw wrapped to (-π, π]."""
    ox, oy, oyaw = frame.origin
    c, s = math.cos(oyaw), math.sin(oyaw)
    p = np.atleast_2d(np.asarray(poses_grid, dtype=np.float64))
    out = np.empty_like(p)
    out[:, 0] = ox + c * p[:, 0] - s * p[:, 1]
    out[:, 1] = oy + s * p[:, 0] + c * p[:, 1]
    out[:, 2] = wrap_angles(p[:, 2] + oyaw)
    return out
