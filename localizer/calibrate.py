"""A map's own yardstick (`MapProfile`): how real scans fit it at their true poses.

The verdicts' global constants were chosen on four buildings; on a map with thick,
noisy walls the right answers fit "loosely" by those constants, and on a clean map a
scan from another building fits well enough to pass. Every map was built from a log of
scans with the poses SLAM gave them, and that log shows how well *this* map's own scans
fit it. `calibrate_map` measures, on a few hundred scans spread over the log:

- the walls its own scans see through (glass, doors open while it was mapped): the wall
  cells that beams of at least `MIN_SEEN` scans at their logged poses cross before their
  endpoint; a beam through one of them is not counted as seeing through walls
  (`MapProfile.fit`), on the map's own scans as on a query;
- the fit at the true pose (each scan settled from its logged pose by the same local
  refinement a clicked guess gets): misfit, inlier share, see-through share, and the
  1σ of the calibrated covariance, as quantiles (`Quantiles`);
- the covariance scale: the NEES of the local refinement against the logged pose, and
  the factor on κ that puts 95% of them inside the 95% ellipsoid, never below 1: the
  scans that built a map fit it at their own poses better than any later scan will,
  so their errors can only widen the ellipses, never narrow them;
- the probability temper: a few scans localized globally; the number of independent
  observations per scan that makes the probabilities of the right candidates most
  likely (only ever lower than the default: tempering never makes p more confident).

The verdicts then compare a result against these: `MapProfile.score` sums how far the
best pose's misfit, see-through share and inlier share lie beyond the median of the
map's own scans, each in units of that measure's own spread (median to the 95th
percentile, scaled to where a normal tail puts the 99th: `SPREAD_TAIL`); past `MARGIN`
the scan is not consistent with the map. A sum, because a scan from another
building is usually a little worse on all three, while a right answer on a hard spot is
worse on one (measured: `globloc bench --calibrated`, docs/calibration.md). The profile is kept in the prepared-map
cache under the map's key, and as a small YAML beside the map (`localizer.calibrate_io`).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from . import frames
from ._types import FloatArray, IntArray
from .errors import LocalizerError
from .geometry import Pose
from .hypotheses import Hypotheses, angle_diff, probabilities
from .model import scan_points
from .prepared import PreparedMap
from .profile import MapProfile, Quantiles, hit_inliers, seen_fit
from .rank import RayRanker
from .scans import LaserScan
from .settings import Settings

#: Scans measured at their true pose (spread evenly over the log).
DEFAULT_SCANS = 200
#: Scans of those localized globally, for the probability temper.
DEFAULT_GLOBAL = 30
#: A scan whose logged pose the local refinement moves further than this is label noise.
SETTLE_M = 0.2
SETTLE_YAW = math.radians(2.5)
#: The SLAM poses' own error, added to Σ in the NEES (as `globloc bench --variants` does).
LABEL_SIGMA = (0.02, 0.02, math.radians(0.2))
CHI2_3_95 = 7.814727903251178
#: Scans of the log (spread over it) whose beams at their logged poses find the walls the
#: map's own scans see through, and how many distinct scans must cross a wall cell for it
#: to count: two, so that one scan with a wrong pose cannot make walls transparent (their
#: wall neighbours were tried too, for a later scan's pose a few cm off: no better).
MASK_SCANS = 2000
MIN_SEEN = 2
#: The most the probabilities are tempered (a share of the default effective points): a
#: temper fitted on a few dozen global answers with one miss would otherwise flatten them.
MIN_TEMPER = 0.2
#: A match of the global answer to the logged pose [m, rad] (the bench's rule).
RIGHT_M = 0.25
RIGHT_YAW = math.radians(3.0)


@dataclass
class WallCrossings:
    """Which wall cells the log's own scans see through at their logged poses (`transparent_walls`).

    ``cells`` (sorted) and ``scans``: each cell and how many distinct scans cross it;
    ``by_scan``: the cells each walked scan crosses, by its index in the log.
    """

    cells: IntArray
    scans: IntArray
    by_scan: dict[int, IntArray]

    def transparent(self, without: int | None = None) -> IntArray:
        """The cells at least `MIN_SEEN` scans see through; ``without``: not counting that scan.

        A scan's own fit is measured with the walls the *other* scans see through, as a
        later scan's would be: counting its own crossings would make the map's own scans
        look cleaner than any query, and the yardstick too tight.
        """
        counts = self.scans
        own = self.by_scan.get(without) if without is not None else None
        if own is not None and len(own):
            counts = counts - np.isin(self.cells, own)
        out: IntArray = self.cells[counts >= MIN_SEEN]
        return out


def transparent_walls(
    prepared: PreparedMap, scans: Sequence[LaserScan], settings: Settings, picks: Sequence[int],
    progress: Callable[[float], object] | None = None,
) -> WallCrossings:
    """The wall cells ``scans[picks]`` see through at their logged poses, with how many scans cross each.

    ``progress(fraction)`` every 50 scans (the GUI's Cancel raises through it).
    """
    ranker = RayRanker(prepared, settings.model, settings.rank)
    by_scan: dict[int, IntArray] = {}
    for n, k in enumerate(picks):
        if progress is not None and n % 50 == 0:
            progress(n / len(picks))
        scan = scans[k]
        pose = frames.poses_map_to_grid(prepared.frame, np.array([scan.reference_pose], dtype=np.float64))[0]
        try:
            points = scan_points([scan], settings.model, scan.T_base_lidar)
        except LocalizerError:  # a scan with no valid range says nothing
            continue
        by_scan[k] = np.unique(ranker.through_cells(points, (float(pose[0]), float(pose[1]), float(pose[2]))))
    if not by_scan:
        return WallCrossings(np.zeros(0, np.int64), np.zeros(0, np.int64), {})
    cells, seen = np.unique(np.concatenate(list(by_scan.values())), return_counts=True)  # one count per scan
    return WallCrossings(cells, seen, by_scan)


@dataclass
class _Measured:
    """The per-scan measures of a calibration run."""

    misfit: list[float] = field(default_factory=list)
    inliers: list[float] = field(default_factory=list)
    inliers_seen: list[float] = field(default_factory=list)
    see_through: list[float] = field(default_factory=list)
    sigma_xy: list[float] = field(default_factory=list)
    sigma_yaw: list[float] = field(default_factory=list)
    nees_parts: list[tuple[FloatArray, FloatArray]] = field(default_factory=list)  # (error, Σ)


def spread_picks(n: int, count: int) -> list[int]:
    """``count`` indices spread evenly over ``range(n)``."""
    if n <= count:
        return list(range(n))
    return sorted({int(i) for i in np.linspace(0, n - 1, count).round()})


def calibrate_map(
    prepared: PreparedMap,
    scans: Sequence[LaserScan],
    settings: Settings | None = None,
    *,
    source: str = "<log>",
    n_scans: int = DEFAULT_SCANS,
    n_global: int = DEFAULT_GLOBAL,
    progress: Callable[[float], object] | None = None,
    tracked: bool = False,
) -> MapProfile:
    """Learn ``prepared``'s profile from ``scans`` with their logged poses (``reference_pose``).

    ``tracked``: the poses were tracked on this very map (`localizer.calibrate_poses`), so
    each is already where the map puts it and the NEES against them says nothing of κ:
    ``kappa_scale`` stays 1.
    """
    from .api import localize, measure_at

    settings = settings or Settings()
    posed = [k for k, s in enumerate(scans) if s.reference_pose is not None]
    if not posed:
        raise LocalizerError(
            f"{source}: no scan has a map pose; calibrate needs a log with the poses SLAM gave its scans "
            "(a CARMEN log's corrected poses, a bag's /tf map -> base or /amcl_pose) or odometry to track them by "
            "(localizer.api.calibrate)")
    left_out = {"without a pose": len(scans) - len(posed), "label noise (the map moves them)": 0,
                "no fit": 0}
    crossings = transparent_walls(prepared, scans, settings, [posed[i] for i in spread_picks(len(posed), MASK_SCANS)],
                                  None if progress is None else lambda f: progress(0.05 * f))
    if progress is not None:
        progress(0.05)
    picks = [posed[i] for i in spread_picks(len(posed), n_scans)]
    got = _Measured()
    kept: list[int] = []
    for n, k in enumerate(picks):
        scan = scans[k]
        truth: Pose = scan.reference_pose  # type: ignore[assignment]
        at_truth = measure_at(prepared, [scan], truth, settings, T_base_lidar=scan.T_base_lidar)
        settled = at_truth.pose
        if not _close(settled, truth, SETTLE_M, SETTLE_YAW):
            left_out["label noise (the map moves them)"] += 1
            continue
        if at_truth.covariance is None or not math.isfinite(at_truth.inlier_rms):
            left_out["no fit"] += 1
            continue
        kept.append(k)
        misfit, through, inliers = seen_fit(at_truth, crossings.transparent(without=k))
        got.misfit.append(misfit)
        got.inliers.append(inliers)
        got.inliers_seen.append(hit_inliers(at_truth, inliers))
        got.see_through.append(through)
        cov = np.asarray(at_truth.covariance)
        got.sigma_xy.append(math.sqrt(max(float(np.linalg.eigvalsh(cov[:2, :2])[-1]), 0.0)))
        got.sigma_yaw.append(math.sqrt(max(float(cov[2, 2]), 0.0)))
        # the NEES: the refinement from the logged pose against it, with the covariance it gets there
        err = np.array([settled[0] - truth[0], settled[1] - truth[1], float(angle_diff(settled[2], truth[2]))])
        got.nees_parts.append((err, cov))
        if progress is not None:
            progress(0.05 + 0.75 * (n + 1) / len(picks))
    if len(kept) < 10:
        raise LocalizerError(f"{source}: only {len(kept)} scans fit the map at their logged poses "
                             "(is this the log that built this map, and the lidar mounted as set?)")
    scale = 1.0 if tracked else kappa_scale(got.nees_parts)
    nees = [float(e @ np.linalg.solve(scale * c + np.diag(np.square(LABEL_SIGMA)), e)) for e, c in got.nees_parts]
    # the temper: a few of the kept scans localized globally
    trials = [kept[i] for i in spread_picks(len(kept), n_global)]
    outcomes: list[tuple[FloatArray, int, int]] = []  # (ranked costs, index of the right one or -1, points)
    for n, k in enumerate(trials):
        scan = scans[k]
        hyps = localize(prepared, [scan], settings, T_base_lidar=scan.T_base_lidar, profile=None)
        truth = scan.reference_pose  # type: ignore[assignment]
        right = next((j for j, c in enumerate(hyps.candidates) if _close(c.pose, truth, RIGHT_M, RIGHT_YAW)), -1)
        outcomes.append((np.array([c.ranked_cost for c in hyps.candidates]), right, hyps.n_points))
        if progress is not None:
            progress(0.8 + 0.2 * (n + 1) / len(trials))
    neff = temper(outcomes, settings.hypotheses.effective_points)
    return MapProfile(
        map_hash=prepared.content_hash, source=source, n_log=len(scans), n_used=len(kept),
        left_out={**left_out, "not sampled": len(posed) - len(picks)},
        misfit=Quantiles.of(got.misfit), inliers=Quantiles.of(got.inliers), see_through=Quantiles.of(got.see_through),
        sigma_xy=Quantiles.of([s * math.sqrt(scale) for s in got.sigma_xy]),
        sigma_yaw=Quantiles.of([s * math.sqrt(scale) for s in got.sigma_yaw]),
        kappa_scale=scale, nees=Quantiles.of(nees), in95=float(np.mean([v <= CHI2_3_95 for v in nees])) if nees
        else math.nan, effective_points=neff, n_global=len(outcomes),
        global_right=sum(r == 0 for _, r, _ in outcomes), transparent=tuple(int(c) for c in crossings.transparent()),
        tracked=tracked, inliers_seen=Quantiles.of(got.inliers_seen),
    )


def kappa_scale(parts: Sequence[tuple[FloatArray, FloatArray]], target: float = 0.95) -> float:
    """The factor s on Σ that puts ``target`` of the NEES eᵀ(sΣ + Σ_label)⁻¹e inside the 95% ellipsoid.

    Bisection on log s (the share inside grows with s); 1 without enough errors to tell.
    """
    if len(parts) < 10:
        return 1.0
    label = np.diag(np.square(LABEL_SIGMA))

    def inside(s: float) -> float:
        return float(np.mean([e @ np.linalg.solve(s * c + label, e) <= CHI2_3_95 for e, c in parts]))

    lo, hi = 0.0, math.log(100.0)
    if inside(math.exp(lo)) >= target:
        return math.exp(lo)
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        if inside(math.exp(mid)) >= target:
            hi = mid
        else:
            lo = mid
    return math.exp(hi)


def temper(outcomes: Sequence[tuple[FloatArray, int, int]], default: float) -> float:
    """The effective points per scan (``MIN_TEMPER`` to 1 times ``default``) that make the right candidates most likely.

    Each outcome is a global answer's ranked costs, the index of the right candidate (-1:
    none was) and the points the costs are over. A miss counts as the probability left
    to poses beyond the candidates (taken as that of the worst one).
    """
    cases = [(c, r, n) for c, r, n in outcomes if len(c)]
    if not cases:
        return default
    grid = np.geomspace(default * MIN_TEMPER, default, 60)

    def loglik(neff: float) -> float:
        total = 0.0
        for cost, right, n in cases:
            p = probabilities(cost, n, neff)
            total += math.log(max(float(p[right] if right >= 0 else p[-1] * 0.5), 1e-300))
        return total

    scores = [loglik(float(g)) for g in grid]
    return float(grid[int(np.argmax(scores))])


def _close(a: Pose | FloatArray, b: Pose, tol_m: float, tol_yaw: float) -> bool:
    return math.hypot(a[0] - b[0], a[1] - b[1]) <= tol_m and abs(float(angle_diff(a[2], b[2]))) <= tol_yaw


def rescore(hyps: Hypotheses, profile: MapProfile | None, settings: Settings | None = None) -> Hypotheses:
    """``hyps`` as `localize` would have given them with ``profile``.

    The search does not read the profile, so the candidates stay; their probabilities are
    tempered, their covariances scaled and the verdicts taken again. A result found with
    another profile has its κ scale taken back first (a covariance is linear in κ), so it
    is scaled by ``profile``'s alone, never by both. The GUI re-judges a result this way
    after calibrating, and ``globloc bench --calibrated`` scores one search before and after.
    """
    from . import verdicts
    from .calibrate_io import Calibration

    if profile is None or not hyps.candidates:
        return hyps
    settings = settings or Settings()
    ranked = np.array([c.ranked_cost for c in hyps.candidates])
    probs = probabilities(ranked, hyps.n_points, profile.effective_points)
    old = hyps.calibration.profile if hyps.calibration is not None else None
    scale = profile.kappa_scale / (old.kappa_scale if old is not None else 1.0)
    candidates = [dataclasses.replace(c, probability=float(p), covariance=None if c.covariance is None
                                      else scale * np.asarray(c.covariance)) for c, p in zip(hyps.candidates, probs,
                                                                                             strict=True)]
    flat = any(r.code == "flat" for r in hyps.ambiguity_reasons)
    h = settings.hypotheses
    why = verdicts.ambiguity_reasons(candidates, probs, flat, h, profile)
    inconsistent = verdicts.consistency_reasons(hyps.verdict_fit, h, profile)
    return dataclasses.replace(
        hyps, candidates=candidates, ambiguous=bool(why), ambiguity_note=" ".join(r.text for r in why),
        ambiguity_reasons=tuple(why), consistent=not inconsistent, consistency_reasons=tuple(inconsistent),
        calibration=Calibration(profile, "given"),
    )
