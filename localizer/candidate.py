"""One pose hypothesis (`Candidate`) and the JSON rule of every result: no NaN, no inf.

Low in the import order (geometry and NumPy only), so that what holds candidates (the
map's profile, the verdicts, the export, `localizer.hypotheses.Hypotheses`) imports it
without a circle; `localizer.hypotheses` re-exports all of it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .geometry import Pose


def json_number(value: float) -> float | None:
    """``value``, or ``None`` where JSON has no number (NaN, inf)."""
    return float(value) if math.isfinite(value) else None


def json_safe(value: Any) -> Any:
    """``value`` with every NaN or inf float, however deeply nested, replaced by ``None``."""
    if isinstance(value, float):
        return json_number(value)
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    return value



def misfit_of(inlier_rms: float, see_through: float) -> float:
    """How badly a scan fits at a pose: its inliers' RMS in σ plus 1.5 × its see-through share (NaN: none)."""
    return inlier_rms + 1.5 * (0.0 if math.isnan(see_through) else see_through)


@dataclass(frozen=True)
class Candidate:
    """One pose hypothesis for the robot base in the map frame.

    Attributes
    ----------
    pose : ``(x, y, yaw)``.
    cost : J(q) at the pose (lower is better).
    probability : share of the hypothesis among all returned, normalised to sum to 1.
    inlier_fraction : share of scan points within a few σ of an occupied cell.
    covariance : (3, 3) over (x, y, yaw), ``None`` when the Hessian is not positive definite.
    covariance_ok : whether ``covariance`` is valid; ``covariance_note`` says why not.
    source : ``"search"`` or ``"manual"`` (refined from a user's guess).
    ranked_cost : the cost the candidates are ranked by: J plus the ray model's
        (`localizer.rank`), or J without it.
    beams : beams per class ``(inlier, through, free, unknown)`` at the pose (the ray
        model's classes), or ``None`` when it did not run.
    inlier_rms : RMS of dᵢ/σᵢ over the inliers: how tightly they fit (`model.fit_quality`).
    through_cells : the first wall each see-through beam crosses, as flat cell indices of
        the map (`localizer.rank.RayRanker.through_cells`), or ``None``; a calibrated map
        does not count the walls its own scans see through (`MapProfile.fit`).
    """

    pose: Pose
    cost: float
    probability: float
    inlier_fraction: float
    covariance: np.ndarray | None
    covariance_ok: bool
    covariance_note: str = ""
    source: str = "search"
    ranked_cost: float = math.nan
    beams: tuple[int, int, int, int] | None = None
    inlier_rms: float = math.nan
    through_cells: np.ndarray | None = field(default=None, repr=False, compare=False)

    @property
    def see_through(self) -> float:
        """Share of the beams that pass through a wall of the map (NaN without the ray model)."""
        if self.beams is None or sum(self.beams) == 0:
            return math.nan
        return self.beams[1] / sum(self.beams)

    @property
    def misfit(self) -> float:
        """Inlier RMS in σ plus 1.5 x the see-through share: how badly the scan fits here.

        At the right pose both terms are small (RMS about 0.3, a few % through walls);
        a scan from elsewhere fits its inliers loosely and sees through walls.
        """
        return misfit_of(self.inlier_rms, self.see_through)

    @property
    def sigmas(self) -> tuple[float, float, float] | None:
        """Standard deviations of x, y and yaw, when the covariance is valid."""
        if self.covariance is None:
            return None
        d = np.sqrt(np.diag(self.covariance))
        return (float(d[0]), float(d[1]), float(d[2]))

    def to_dict(self) -> dict[str, object]:
        """The candidate as the CLI's JSON prints it (a number that is not finite is null)."""
        return {
            "x": self.pose[0],
            "y": self.pose[1],
            "yaw": self.pose[2],
            "cost": json_number(self.cost),
            "probability": json_number(self.probability),
            "inlier_fraction": json_number(self.inlier_fraction),
            "covariance": None if self.covariance is None else self.covariance.tolist(),
            "covariance_ok": self.covariance_ok,
            "ranked_cost": json_number(self.ranked_cost),
            "inlier_rms": json_number(self.inlier_rms),
            "see_through": json_number(self.see_through),
            "misfit": json_number(self.misfit),
            "beams": None if self.beams is None else dict(zip(("inlier", "through", "free", "unknown"),
                                                              self.beams, strict=True)),
        }
