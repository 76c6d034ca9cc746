r"""The second stage: free-space evidence from each beam's ray, to re-rank a pool of poses.

The endpoint likelihood of method.md §4 never looks along a beam. At a wrong pose in a
repetitive building the endpoints can fit about as well as at the right one, while many
beams pass straight through walls to get there. The ray model classifies every beam at
a pose (`localizer.kernels.ray`): an inlier (its endpoint within ``inlier_sigmas`` σ of
a wall), a beam that *sees through* a wall (its ray crosses an occupied cell more than
``see_through_m`` before its endpoint), or an unexplained return in known free space or
in unknown space.

Notes
-----
A map cell marked occupied blocks a beam unless the map is wrong there (glass, a door
left open, a mapping error); if that happens with probability ε per crossed wall, a
beam that sees through one costs :math:`-\ln ε` in negative log likelihood, on top of
its endpoint term, and a beam that does not costs nothing (:math:`-\ln(1-ε) \approx 0`).
So the combined cost of a pose is

.. math:: C(q) = J(q) + w_t\, n_t(q) + w_f\, n_f(q),

with :math:`n_t` the beams that see through a wall and :math:`n_f` the unexplained
returns in known free space (their endpoint term is already in J; :math:`w_f` prices
the extra evidence that the space was mapped free). Because :math:`C \ge J`, a pool that
holds every distinct pose with :math:`J \le C_{best}` holds the pose of least C: the
branch and bound widens its margin until it does (`localizer.search.bnb`).
The weights are chosen by `globloc bench` on the shared logs (see docs/how-it-works.md, "Ray model").
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._types import AnyArray, FloatArray, IntArray
from ._validate import check_int_range, check_non_negative, check_positive
from .geometry import Pose
from .kernels.ray import BEAM_FREE, BEAM_INLIER, BEAM_THROUGH, BEAM_UNKNOWN, _beam_classes, _ray_counts, _through_cells
from .model import ModelConfig, ScanPoints
from .prepared import PreparedMap, map_cells

__all__ = [
    "BEAM_FREE",
    "BEAM_INLIER",
    "BEAM_THROUGH",
    "BEAM_UNKNOWN",
    "RankConfig",
    "RayRanker",
]


@dataclass(frozen=True)
class RankConfig:
    """The ray model's settings.

    Attributes
    ----------
    pool : distinct poses the search hands to the ray model (at least ``top_k`` are
        used); 0 turns the second stage off (the endpoint J alone ranks, as before).
    see_through_m : a beam sees through a wall when its ray crosses an occupied cell
        more than this before its endpoint [m].
    see_through_weight : :math:`w_t`, NLL per beam that sees through a wall.
    free_weight : :math:`w_f`, NLL per unexplained return in known free space.
    max_margin : per search point, the widest J margin the branch and bound searches to
        make the pool hold the pose of least combined cost; beyond it the pool is not
        certified and the result says so.
    """

    pool: int = 16
    see_through_m: float = 0.25
    see_through_weight: float = 3.0
    free_weight: float = 0.0
    max_margin: float = 0.05

    def __post_init__(self) -> None:
        check_int_range("rank_pool", self.pool, 0)
        check_positive("rank_see_through_m", self.see_through_m)
        check_non_negative("rank_see_through_weight", self.see_through_weight)
        check_non_negative("rank_free_weight", self.free_weight)
        check_non_negative("rank_max_margin", self.max_margin)

    @property
    def enabled(self) -> bool:
        """Whether the second stage runs."""
        return self.pool > 0


@dataclass(frozen=True)
class RayRanker:
    """The ray model on one prepared map, as the searches call it."""

    prepared: PreparedMap
    model: ModelConfig
    config: RankConfig

    def _cells(self) -> AnyArray:
        cells = self.prepared.cells
        return cells if cells is not None else map_cells(self.prepared.grid)

    def counts(self, points: ScanPoints, poses_grid: FloatArray) -> IntArray:
        """Beams per class ``(inlier, through, free, unknown)`` at each grid-frame pose; (P, 4)."""
        origins = points.ray_origins
        far2 = self.model.inlier_sigmas**2 * points.sigma2
        out: IntArray = _ray_counts(
            self.prepared.field.view(), self._cells(), np.ascontiguousarray(poses_grid, dtype=np.float64),
            origins[:, 0].copy(), origins[:, 1].copy(), points.xy[:, 0].copy(), points.xy[:, 1].copy(),
            np.ascontiguousarray(far2), float(self.config.see_through_m),
        )
        return out

    def extra_cost(self, counts: IntArray) -> FloatArray:
        """:math:`w_t n_t + w_f n_f` of each row of `counts`."""
        c = self.config
        out: FloatArray = c.see_through_weight * counts[:, BEAM_THROUGH] + c.free_weight * counts[:, BEAM_FREE]
        return out

    def beam_classes(self, points: ScanPoints, pose_grid: Pose) -> IntArray:
        """The class of every beam at one grid-frame pose (for drawing the fit)."""
        origins = points.ray_origins
        far2 = self.model.inlier_sigmas**2 * points.sigma2
        out: IntArray = _beam_classes(
            self.prepared.field.view(), self._cells(), float(pose_grid[0]), float(pose_grid[1]),
            float(pose_grid[2]), origins[:, 0].copy(), origins[:, 1].copy(), points.xy[:, 0].copy(),
            points.xy[:, 1].copy(), np.ascontiguousarray(far2), float(self.config.see_through_m),
        )
        return out

    def through_cells(self, points: ScanPoints, pose_grid: Pose) -> IntArray:
        """The first wall each see-through beam crosses at one grid-frame pose, as flat cell
        indices (row-major, image order), one per such beam; the other beams give none.
        """
        origins = points.ray_origins
        out: IntArray = _through_cells(
            self._cells(), float(self.prepared.field.resolution), float(pose_grid[0]), float(pose_grid[1]),
            float(pose_grid[2]), origins[:, 0].copy(), origins[:, 1].copy(), points.xy[:, 0].copy(),
            points.xy[:, 1].copy(), float(self.config.see_through_m),
        )
        return out[out >= 0]
