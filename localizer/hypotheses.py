"""Ranked pose hypotheses: non-maximum suppression, probabilities and the ambiguity flag."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .geometry import Pose, wrap_angles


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
    """

    pose: Pose
    cost: float
    probability: float
    inlier_fraction: float
    covariance: np.ndarray | None
    covariance_ok: bool
    covariance_note: str = ""
    source: str = "search"

    @property
    def sigmas(self) -> tuple[float, float, float] | None:
        """Standard deviations of x, y and yaw, when the covariance is valid."""
        if self.covariance is None:
            return None
        d = np.sqrt(np.diag(self.covariance))
        return (float(d[0]), float(d[1]), float(d[2]))

    def to_dict(self) -> dict[str, object]:
        """The candidate as the CLI's JSON prints it."""
        return {
            "x": self.pose[0],
            "y": self.pose[1],
            "yaw": self.pose[2],
            "cost": self.cost,
            "probability": self.probability,
            "inlier_fraction": self.inlier_fraction,
            "covariance": None if self.covariance is None else self.covariance.tolist(),
            "covariance_ok": self.covariance_ok,
        }


@dataclass(frozen=True)
class Hypotheses:
    """The search result: candidates best first, and whether the answer is ambiguous."""

    candidates: list[Candidate]
    ambiguous: bool
    ambiguity_note: str = ""
    timing: dict[str, float] = field(default_factory=dict)
    n_points: int = 0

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
            "n_points": self.n_points,
        }


def angle_diff(a: np.ndarray | float, b: np.ndarray | float) -> np.ndarray:
    """Smallest signed difference ``a - b`` of angles, in (-π, π]."""
    return wrap_angles(np.asarray(a) - np.asarray(b))


def non_maximum_suppression(
    poses: np.ndarray, cost: np.ndarray, radius: float, yaw_radius: float, limit: int
) -> np.ndarray:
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


def probabilities(cost: np.ndarray, n_points: int, effective_points: float) -> np.ndarray:
    """Normalised probabilities ``∝ exp(-(J_k - J_min) n_eff / N)``.

    Scan errors are strongly correlated between neighbouring beams, so the N points carry
    about ``n_eff`` independent observations; without this tempering every runner-up
    would get probability 0 and an ambiguous building would never show.
    """
    scale = effective_points / max(n_points, 1)
    w = np.exp(-(cost - cost.min()) * scale)
    return w / w.sum()


def ambiguity(probs: np.ndarray, ratio: float) -> tuple[bool, str]:
    """Ambiguous when a runner-up is at least ``ratio`` times as likely as the best."""
    if len(probs) < 2:
        return False, ""
    second = float(probs[1] / probs[0])
    if second >= ratio:
        return True, (
            f"candidate #2 is {second:.0%} as likely as #1: the scan fits several places, "
            "check the candidates before you choose"
        )
    return False, ""
