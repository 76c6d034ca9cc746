"""The verdicts on a result, with their reasons: ambiguous, not consistent with the map.

A localizer that is confidently wrong is worse than none, so every result says whether
it can be trusted and why not:

- **ambiguous**: another distinct pose is nearly as likely (``runner_up``); the best
  pose is not pinned down along some direction, a corridor (``poorly_constrained``, or
  ``no_covariance`` when the Hessian is not even positive definite); or the search's pool
  filled with distinct poses all nearly as good (``flat``);
- **not consistent**: even the best pose explains too little of the scan: too few
  inliers (``few_inliers``), a loose fit (``loose_fit``) or too many beams through walls
  (``sees_through_walls``): a scan from another building or floor, a lidar mounted
  upside down;
- **moved** (`localizer.stack`): stacked scans disagree with each other.

The thresholds are `HypothesisConfig`'s on a map that is not calibrated. A calibrated
map (`localizer.profile.MapProfile`) brings its own: a result is not consistent when its
misfit, see-through and inlier shares together lie too far beyond those of the map's own
scans (`MapProfile.score`: the excesses over the median in units of the map's own spread,
summed, against its margin); the reason is named after the worst of them; a best pose is
poorly constrained when its 1σ exceeds both the global bound and the map's own; and the
result is ambiguous also when its calibrated p1 is below the profile's ``min_p1``
(`localizer.profile.MIN_P1`).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from ._types import FloatArray
from .hypotheses import Candidate, HypothesisConfig, Reason

if TYPE_CHECKING:
    from .profile import MapProfile

_OWN = "this map's own scans"


def ambiguity_reasons(
    candidates: list[Candidate], probs: FloatArray, flat: bool, config: HypothesisConfig,
    profile: MapProfile | None = None,
) -> list[Reason]:
    """Why the result is ambiguous (empty: it is not); ``profile``: the map's own yardstick."""
    reasons: list[Reason] = []
    max_xy, max_yaw = config.max_sigma_xy, config.max_sigma_yaw
    if profile is not None:
        max_xy = max(max_xy, profile.upper("sigma_xy"))
        max_yaw = max(max_yaw, profile.upper("sigma_yaw"))
        if len(probs) and float(probs[0]) < profile.min_p1 and not (len(probs) >= 2 and
                                                              probs[1] / probs[0] >= config.ambiguity_ratio):
            reasons.append(Reason(
                "low_probability",
                f"candidate #1 has p {float(probs[0]):.2f} by this map's calibrated probabilities, below "
                f"{profile.min_p1:g}: check the candidates before you choose",
            ))
    if len(probs) >= 2:
        second = float(probs[1] / probs[0])
        if second >= config.ambiguity_ratio:
            reasons.append(Reason(
                "runner_up",
                f"candidate #2 is {second:.0%} as likely as #1: the scan fits several places, "
                "check the candidates before you choose",
            ))
    if candidates:
        best = candidates[0]
        if best.covariance is None or not best.covariance_ok:
            reasons.append(Reason(
                "no_covariance",
                "the best pose is not pinned down in some direction (a featureless corridor or wall): "
                "drive to where the scan sees more",
            ))
        else:
            cov = np.asarray(best.covariance)
            sigma_xy = math.sqrt(max(float(np.linalg.eigvalsh(cov[:2, :2])[-1]), 0.0))
            sigma_yaw = math.sqrt(max(float(cov[2, 2]), 0.0))
            if sigma_xy > max_xy or sigma_yaw > max_yaw:
                reasons.append(Reason(
                    "poorly_constrained",
                    f"the best pose is loosely pinned down (1σ {sigma_xy:.2f} m, "
                    f"{math.degrees(sigma_yaw):.1f}° along its worst direction, as in a corridor)",
                ))
    if flat:
        reasons.append(Reason(
            "flat",
            "many places fit the scan about equally: the right one may not be among the candidates",
        ))
    return reasons


FIT_CODES = ("sees_through_walls", "few_inliers", "loose_fit")
"""The consistency reasons a candidate's **fit** is named after, worst first."""


def fit_code(candidate: Candidate, config: HypothesisConfig, profile: MapProfile | None = None) -> str | None:
    """The worst of `FIT_CODES` that the consistency rule finds at ``candidate``.

    ``""``: it fits; ``None``: it was not scored (no beams, no inlier rms). The CLI's and
    the page's **fit** column name this code in their own words.
    """
    if candidate.beams is None and not math.isfinite(candidate.inlier_rms):
        return None
    codes = {r.code for r in consistency_reasons(candidate, config, profile)}
    return next((code for code in FIT_CODES if code in codes), "")


def consistency_reasons(
    best: Candidate, config: HypothesisConfig, profile: MapProfile | None = None
) -> list[Reason]:
    """Why even the best pose does not explain the scan (empty: it does); ``profile``: the map's own."""
    if profile is not None:
        return _calibrated_consistency(best, profile)
    reasons: list[Reason] = []
    if best.inlier_fraction < config.min_inliers:
        reasons.append(Reason(
            "few_inliers",
            f"only {best.inlier_fraction:.0%} of the scan fits the map at the best pose: "
            "is this the right map (building, floor), and the lidar mounted as set?",
        ))
    through = best.see_through
    if math.isfinite(best.misfit) and best.misfit > config.max_misfit and not reasons:
        reasons.append(Reason(
            "loose_fit",
            f"the scan fits the map only loosely even at the best pose (misfit {best.misfit:.2f}, "
            f"above {config.max_misfit:g}): is this the right map, and the lidar mounted as set?",
        ))
    if math.isfinite(through) and through > config.max_see_through:
        reasons.append(Reason(
            "sees_through_walls",
            f"{through:.0%} of the beams at the best pose pass through walls of the map: "
            "is this the right map, and the lidar mounted as set?",
        ))
    return reasons


def _calibrated_consistency(best: Candidate, profile: MapProfile) -> list[Reason]:
    """`consistency_reasons` against the map's own scans' fit: one reason, named by the worst measure."""
    misfit, through, inliers = profile.fit(best)
    parts = profile.score(misfit, through, inliers)
    total = sum(parts.values())
    if total <= profile.margin:
        return []
    worst = max(parts, key=lambda name: parts[name])
    code = {"misfit": "loose_fit", "see_through": "sees_through_walls", "inliers": "few_inliers"}[worst]
    words = []
    for name, value, shown in (("misfit", misfit, f"misfit {misfit:.2f}"),
                               ("see_through", through, f"{through:.0%} of beams through walls"),
                               ("inliers", inliers, f"inliers {inliers:.0%}")):
        if parts[name] > 0 and math.isfinite(value):
            share = profile.worse_share(name, value)
            words.append(f"{shown} (worse than {share:.0%} of {_OWN})")
    return [Reason(
        code,
        f"the scan fits this map worse than its own scans do, by {total:.1f} spreads where {profile.margin:g} is "
        f"the limit: {', '.join(words)}: is this the right map (building, floor), and the lidar mounted as set?",
    )]
