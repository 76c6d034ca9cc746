"""The slow reference that the branch and bound must match: J at every leaf of its grid."""

from __future__ import annotations

import math

import numpy as np

from .. import frames
from .._types import FloatArray
from ..errors import LocalizerError
from ..model import ModelConfig, ScanPoints, grid_costs
from ..prepared import PreparedMap
from .config import BnbConfig, SearchConfig
from .headings import search_points


def exhaustive_leaves(
    prepared: PreparedMap, points: ScanPoints, model: ModelConfig, search: SearchConfig, config: BnbConfig,
    chunk: int = 16,
) -> tuple[FloatArray, float, int]:
    """The reference that `branch_and_bound` must match: J at *every* leaf, the minimum kept.

    Scores every allowed cell centre at every one of the T headings with the same
    search points (`model.grid_costs`, the grid search's kernel). Returns the grid-frame
    pose of the first minimum (heading-major order), its J, and the point samples used.
    Slow by design: T x cells x N samples.
    """
    frame = prepared.frame
    pts, n_t, _ = search_points(points, config, frame.resolution, prepared.field.reach)
    allowed = prepared.allowed(search.region)
    if not allowed.any():
        where = "inside the search region" if search.region is not None else "in the map"
        raise LocalizerError(f"no free cells {where}: nowhere for the robot to stand")
    rows, cols = np.nonzero(allowed)
    u, v = frames.cell_to_grid(frame, rows, cols)
    positions = np.column_stack([u, v])
    thetas = np.arange(n_t, dtype=np.float64) * (2.0 * math.pi / n_t)
    best, best_pose = math.inf, np.zeros(3)
    for start in range(0, n_t, chunk):
        J = grid_costs(prepared.field, pts, model, positions, thetas[start : start + chunk])
        flat = int(np.argmin(J))
        t, m = divmod(flat, len(positions))
        if J[t, m] < best:
            best = float(J[t, m])
            best_pose = np.array([positions[m, 0], positions[m, 1], thetas[start + t]])
    return best_pose, best, int(n_t) * len(positions) * len(pts)
