"""Array type aliases shared by the library's signatures."""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]
AnyArray = npt.NDArray[Any]

Region = tuple[float, float, float, float]
"""``(xmin, ymin, xmax, ymax)`` in the map frame."""
