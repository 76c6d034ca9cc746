"""Ranked pose hypotheses: the distinctness rule, probabilities and the ambiguity flag.

`Hypotheses` holds what sits below it: the candidates (`localizer.candidate`, re-exported
here), the scan set's own checks (`localizer.scan_checks`) and the map's calibration.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from ._types import FloatArray, IntArray
from ._validate import check_positive, check_range
from .candidate import Candidate as Candidate
from .candidate import json_number as json_number
from .candidate import json_safe as json_safe
from .candidate import misfit_of as misfit_of
from .geometry import wrap_angles
from .stats import SearchStats

if TYPE_CHECKING:
    from .calibrate_io import Calibration
    from .scan_checks import Drive, StackCheck


@dataclass(frozen=True)
class Reason:
    """One reason for a verdict: a stable ``code`` for scripts, a ``text`` for people."""

    code: str
    text: str

    def to_dict(self) -> dict[str, str]:
        """As ``--json`` prints it."""
        return {"code": self.code, "text": self.text}


@dataclass(frozen=True)
class HypothesisConfig:
    """How poses become distinct, ranked hypotheses.

    Attributes
    ----------
    nms_radius, nms_yaw : two poses closer than both [m, rad] are the same hypothesis.
    effective_points : independent observations per scan, for probabilities.
    ambiguity_ratio : ambiguous when #2 is at least this times as likely as #1.
    max_sigma_xy, max_sigma_yaw : ambiguous when the best pose's 1σ along its worst
        direction exceeds this [m, rad] (a corridor).
    min_inliers : not consistent when fewer of the best pose's points are inliers.
    max_see_through : not consistent when more of the best pose's beams see through walls.
    max_misfit : not consistent when the best pose's misfit, its inliers' RMS in σ plus
        1.5 times its see-through share (`Candidate.misfit`), exceeds this.

    The thresholds were chosen on the shared logs (docs/how-it-works.md, "Hypotheses and
    verdicts"); the verdicts and their reasons are `localizer.verdicts`.
    """

    nms_radius: float = 0.5
    nms_yaw: float = math.radians(20.0)
    effective_points: float = 30.0
    ambiguity_ratio: float = 0.3
    max_sigma_xy: float = 0.1
    max_sigma_yaw: float = math.radians(1.5)
    min_inliers: float = 0.55
    max_see_through: float = 0.25
    max_misfit: float = 1.15

    def __post_init__(self) -> None:
        check_positive("nms_radius", self.nms_radius)
        check_positive("nms_yaw", self.nms_yaw)
        check_positive("effective_points", self.effective_points)
        check_range("ambiguity_ratio", self.ambiguity_ratio, 0.0, 1.0, low_open=True)
        check_positive("max_sigma_xy", self.max_sigma_xy)
        check_positive("max_sigma_yaw", self.max_sigma_yaw)
        check_range("min_inliers", self.min_inliers, 0.0, 1.0)
        check_range("max_see_through", self.max_see_through, 0.0, 1.0)
        check_positive("max_misfit", self.max_misfit)

    def distinct(self, poses: FloatArray, cost: FloatArray, limit: int) -> IntArray:
        """Indices of up to ``limit`` mutually distinct poses, lowest cost first (the one rule).

        See `non_maximum_suppression`. The branch-and-bound kernel applies the same rule
        in cells and heading steps (`in_cells`).
        """
        return non_maximum_suppression(poses, cost, self.nms_radius, self.nms_yaw, limit)

    def in_cells(self, resolution: float, heading_step: float) -> tuple[float, float]:
        """The rule in the kernel's units: ``(radius² in cells², yaw in heading steps)``."""
        return ((self.nms_radius / resolution) ** 2, self.nms_yaw / heading_step)

    @property
    def default_margin(self) -> float:
        """Per point, how far above J* a runner-up can still be flagged as ambiguous."""
        return -math.log(self.ambiguity_ratio) / self.effective_points


@dataclass(frozen=True)
class Hypotheses:
    """The search result: candidates best first, and whether the answer is ambiguous.

    Attributes
    ----------
    candidates : best first.
    ambiguous, ambiguity_note : the flag and why, in words (all the reasons' texts).
    timing : seconds per stage (``edt_s``, ``search_s``, ``covariance_s``, ``total_s``, ...).
    stats : the search's counters (`localizer.search.SearchStats`).
    n_points : scan points the costs and covariances are over.
    ambiguity_reasons : why it is ambiguous (`localizer.verdicts`).
    consistent, consistency_reasons : whether the best pose explains the scan, and why not.
    moved, stack : whether stacked scans disagree (`localizer.scan_checks.StackCheck`).
    motion : the drive the scans were taken on (`localizer.scan_checks.Drive`), ``None`` for a
        robot standing still; the poses are then those of its last scan.
    certified : whether the search proved that #1 has the least ranked cost over the whole
        map (the branch and bound's pool covered it); not a verdict: a search that cannot
        prove it is still usually right, and the grid method never proves it.
    judged : the fit the consistency verdict reads when it is not #1's own: for a drive, its
        last scan alone, measured at #1 (`localizer.scanset.DriveSet.judged_scans`).
    """

    candidates: list[Candidate]
    ambiguous: bool
    ambiguity_note: str = ""
    timing: dict[str, float] = field(default_factory=dict)
    stats: SearchStats = field(default_factory=lambda: SearchStats(0, 0))
    n_points: int = 0
    ambiguity_reasons: tuple[Reason, ...] = ()
    consistent: bool = True
    consistency_reasons: tuple[Reason, ...] = ()
    moved: bool = False
    stack: StackCheck | None = None
    certified: bool = False
    motion: Drive | None = None
    calibration: Calibration | None = None
    judged: Candidate | None = None

    @property
    def verdict_fit(self) -> Candidate:
        """The fit the consistency verdict reads: `judged` (a drive's last scan at #1), else #1."""
        return self.judged if self.judged is not None else self.candidates[0]

    @property
    def consistency_note(self) -> str:
        """Why the best pose does not explain the scan, in words ("" when it does)."""
        return " ".join(r.text for r in self.consistency_reasons)

    @property
    def trusted(self) -> bool:
        """Neither ambiguous, nor inconsistent with the map, nor from a moving robot."""
        return not (self.ambiguous or self.moved or not self.consistent)

    @property
    def best(self) -> Candidate:
        """The first candidate."""
        return self.candidates[0]

    def to_dict(self) -> dict[str, object]:
        """The result as the CLI's ``--json`` prints it."""
        return {
            "candidates": [c.to_dict() for c in self.candidates],
            "ambiguous": self.ambiguous,
            "ambiguity_note": self.ambiguity_note,
            "timing": dict(self.timing),
            "stats": self.stats.to_dict(),
            "n_points": self.n_points,
            "ambiguity_reasons": [r.to_dict() for r in self.ambiguity_reasons],
            "consistent": self.consistent,
            "consistency_note": self.consistency_note,
            "consistency_reasons": [r.to_dict() for r in self.consistency_reasons],
            "moved": self.moved,
            "stack": None if self.stack is None else self.stack.to_dict(),
            "motion": None if self.motion is None else self.motion.to_dict(),
            "certified": self.certified,
            "calibration": None if self.calibration is None else self.calibration.to_dict(),
            "consistency_judged_on": "the drive's last scan at #1" if self.judged is not None else "#1",
        }


def angle_diff(a: FloatArray | float, b: FloatArray | float) -> FloatArray:
    """Smallest signed difference ``a - b`` of angles, in (-π, π]."""
    return wrap_angles(np.asarray(a) - np.asarray(b))


def non_maximum_suppression(
    poses: FloatArray, cost: FloatArray, radius: float, yaw_radius: float, limit: int
) -> IntArray:
    """Indices of up to ``limit`` distinct poses, lowest cost first.

    A pose is suppressed when a better kept pose lies within ``radius`` metres *and*
    ``yaw_radius`` radians of it; the same place facing another way stays distinct.
    Ties are broken by index, so the result is deterministic.
    """
    order = np.lexsort((np.arange(len(cost)), cost))
    kept: list[int] = []
    kept_poses = np.empty((0, 3))
    for idx in order:
        p = poses[idx]
        if len(kept):
            near = np.hypot(kept_poses[:, 0] - p[0], kept_poses[:, 1] - p[1]) < radius
            turned = np.abs(angle_diff(kept_poses[:, 2], p[2])) < yaw_radius
            if np.any(near & turned):
                continue
        kept.append(int(idx))
        kept_poses = np.vstack([kept_poses, p])
        if len(kept) >= limit:
            break
    return np.array(kept, dtype=np.int64)


def probabilities(cost: FloatArray, n_points: int, effective_points: float) -> FloatArray:
    """Normalised probabilities ``∝ exp(-(J_k - J_min) n_eff / N)``.

    Scan errors are strongly correlated between neighbouring beams, so the N points carry
    about ``n_eff`` independent observations; without this tempering every runner-up
    would get probability 0 and an ambiguous building would never show.
    """
    scale = effective_points / max(n_points, 1)
    w = np.exp(-(cost - cost.min()) * scale)
    out: FloatArray = w / w.sum()
    return out
