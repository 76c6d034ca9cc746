"""The distance field D_m(r) of method.md §3: exact EDT of the occupied cells, padded.

The field is kept in image order (row 0 at the top), padded by ``pad`` cells of free
space on every side so that endpoints just outside the mapped area still see a smooth
distance (seed §3). Sampling is bilinear between cell centres (`kernels`), which makes
J(q) continuous for refinement and for the finite-difference Hessian.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import limits
from ._types import BoolArray, FloatArray
from .errors import ConfigError, MapError
from .frames import GridFrame
from .geometry import Pose
from .kernels.common import FieldView
from .kernels.edt import squared_distances
from .maps import OccupancyMap

DEFAULT_PAD_M = 2.0


@dataclass(frozen=True)
class DistanceField:
    """Distances in metres to the nearest occupied cell, on the padded map grid.

    Attributes
    ----------
    distance : (rows + 2 pad, cols + 2 pad) float64, image order.
    pad : cells of padding on each side.
    frame : where the unpadded map lies (`localizer.frames`).
    free : (rows, cols) bool, the map's free cells, where a robot may stand.
    outside : the distance reported for points beyond the padded grid.
    """

    distance: FloatArray
    pad: int
    frame: GridFrame
    free: BoolArray
    outside: float

    @property
    def resolution(self) -> float:
        """Metres per cell, as the map."""
        return self.frame.resolution

    @property
    def n_rows(self) -> int:
        """Rows of the unpadded map."""
        return self.frame.n_rows

    @property
    def n_cols(self) -> int:
        """Columns of the unpadded map."""
        return self.frame.n_cols

    @property
    def origin(self) -> Pose:
        """The map origin (pose of G, the grid's lower-left corner, in the map frame)."""
        return self.frame.origin

    @property
    def shape(self) -> tuple[int, int]:
        """``(rows, cols)`` of the unpadded map."""
        return self.frame.shape

    @property
    def reach(self) -> float:
        """The diagonal of the padded field [m]: a point farther than this from a pose on the
        map lands off the field whatever the heading, so its cost is the same everywhere.
        """
        h, w = self.distance.shape
        return math.hypot(h, w) * self.resolution

    def view(self) -> FieldView:
        """The arrays and scalars the kernels take (`localizer.kernels.common.FieldView`)."""
        return FieldView(self.distance, self.resolution, self.pad, self.n_rows, self.outside)


def build_field(grid: OccupancyMap, pad_m: float = DEFAULT_PAD_M, distance: FloatArray | None = None) -> DistanceField:
    """Exact Euclidean distance transform of ``grid``'s occupied cells.

    ``distance`` is a field computed before for the same map and padding (the disk cache,
    `localizer.cache`); it is checked for shape and used instead of the EDT.

    Unknown cells are not occupied (seed §3). The EDT is exact (Felzenszwalb & Huttenlocher,
    `localizer.kernels.edt`) and bit-for-bit the same on every run, which OpenCV's is not.

    Examples
    --------
    >>> import numpy as np
    >>> from localizer.maps import OccupancyMap
    >>> data = np.zeros((5, 5), np.int8); data[2, 2] = 100
    >>> f = build_field(OccupancyMap(data, 1.0, (0.0, 0.0, 0.0)), pad_m=1.0)
    >>> float(f.distance[1 + 2, 1 + 4])
    2.0
    """
    if not math.isfinite(pad_m) or pad_m < 0:
        raise ConfigError(f"pad_m must be a finite distance >= 0, got {pad_m}")
    occupied = grid.occupied
    if not occupied.any():
        raise MapError(f"{grid.source}: map has no occupied cells, nothing to match a scan against")
    pad_cells = pad_m / grid.resolution if grid.resolution > 0 else math.inf
    if not math.isfinite(pad_cells) or pad_cells > limits.active().cells:
        raise MapError(f"{grid.source}: {pad_m} m of padding at resolution {grid.resolution} m is too many cells")
    pad = int(math.ceil(pad_cells))
    rows, cols = grid.shape
    if (rows + 2 * pad) * (cols + 2 * pad) > limits.active().cells:
        raise MapError(
            f"{grid.source}: {cols}x{rows} cells at resolution {grid.resolution} m plus {pad_m} m of "
            f"padding is too large a distance field ({limits.over('cells')}); is the resolution right?"
        )
    shape = (rows + 2 * pad, cols + 2 * pad)
    if distance is not None and (distance.shape != shape or distance.dtype != np.float64):
        raise MapError(f"{grid.source}: a stored distance field of shape {distance.shape} does not fit {shape}")
    if distance is None:
        obstacle = np.pad(occupied, pad, constant_values=False)
        distance = np.sqrt(squared_distances(obstacle)) * grid.resolution  # exact, the same on every run
    return DistanceField(
        distance=distance, pad=pad, frame=grid.frame, free=grid.free, outside=float(distance.max())
    )
