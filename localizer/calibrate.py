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

import base64
import dataclasses
import functools
import math
import zlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from . import frames
from ._types import FloatArray, IntArray
from .errors import LocalizerError
from .geometry import Pose
from .hypotheses import Candidate, Hypotheses, angle_diff, probabilities
from .model import scan_points
from .prepared import PreparedMap
from .rank import RayRanker
from .scans import LaserScan
from .settings import Settings

#: Profile format version, bumped when its fields change meaning (2: the spread from the
#: 95th percentile, `min_p1` kept; a version-1 file is read with today's margin and p1 floor).
PROFILE_VERSION = 2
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
#: What a profile's ``source`` ends with when its poses were tracked on the map (`localizer.calibrate_poses`).
TRACKED_WORDS = "tracked from odometry"
#: Quantile levels kept of each measure.
LEVELS = (0.005, 0.01, 0.05, 0.1, 0.5, 0.9, 0.95, 0.99, 0.995)
#: The quantile that sets each measure's spread: median to it, times `SPREAD_SCALE`, where
#: a normal tail puts the 99th percentile. Not the 99th itself: of a few hundred scans it
#: rests on two or three, often label noise, and a map with two stray scans lost most of
#: its power to flag a scan from elsewhere (measured: `globloc bench --calibrated`).
SPREAD_TAIL = 0.95
SPREAD_SCALE = 2.3263478740408408 / 1.6448536269514722  # z(0.99) / z(0.95)
#: Not consistent when `MapProfile.score` exceeds this: the sum of the measures' excesses
#: over the median, in spreads. One constant for every map, chosen on the shared logs and
#: checked leave-one-building-out (`globloc bench --calibrated`).
MARGIN = 3.0
#: The measures the consistency score sums, and whether more is worse.
SCORED = (("misfit", True), ("see_through", True), ("inliers", False))
#: Least spreads, so that a map whose scans all fit alike still allows ordinary noise.
MIN_SPREAD = {"misfit": 0.08, "inliers": 0.05, "see_through": 0.02, "sigma_xy": 0.02, "sigma_yaw": math.radians(0.3)}
#: The most the probabilities are tempered (a share of the default effective points): a
#: temper fitted on a few dozen global answers with one miss would otherwise flatten them.
MIN_TEMPER = 0.2
#: Ambiguous when the calibrated p1 is below this: the level the verdicts promise (an
#: unflagged answer with p1 >= 0.95 is right at least 98% of the time); a scan from another
#: building that fits one place a little better than the next lands below it (chosen on
#: the shared logs, checked leave-one-building-out by `globloc bench --calibrated`).
MIN_P1 = 0.95
#: A match of the global answer to the logged pose [m, rad] (the bench's rule).
RIGHT_M = 0.25
RIGHT_YAW = math.radians(3.0)


@dataclass(frozen=True)
class Quantiles:
    """Some quantiles of one measure over the map's own scans (`LEVELS`)."""

    levels: tuple[float, ...]
    values: tuple[float, ...]

    @classmethod
    def of(cls, sample: Sequence[float]) -> Quantiles:
        """The quantiles of the finite values of ``sample`` (NaN where there are none)."""
        v = np.asarray([x for x in sample if math.isfinite(x)], dtype=np.float64)
        if not len(v):
            return cls(LEVELS, tuple(math.nan for _ in LEVELS))
        return cls(LEVELS, tuple(float(q) for q in np.quantile(v, LEVELS)))

    def at(self, level: float) -> float:
        """The quantile at ``level`` (interpolated between the kept levels)."""
        return float(np.interp(level, self.levels, self.values))

    def share_below(self, value: float) -> float:
        """About what share of the map's own scans measure below ``value``."""
        return float(np.interp(value, self.values, self.levels, left=0.0, right=1.0))


@dataclass(frozen=True)
class MapProfile:
    """What one map's own log says about how scans fit it.

    Attributes
    ----------
    map_hash : the content hash of the map it was learned on (`prepared.map_content_hash`).
    source : the log, and where its poses came from.
    n_log, n_used, left_out : scans in the log, measured, and left out by reason.
    misfit, inliers, see_through, sigma_xy, sigma_yaw : the fit at the true pose.
    kappa_scale : the factor on the covariance's κ from the NEES (1: as today).
    nees : the NEES quantiles after that scale; ``in95`` the share inside the 95% ellipsoid.
    effective_points : the tempered independent observations per scan, for probabilities.
    n_global, global_right : scans localized globally for the temper, and how many right.
    margin, min_p1 : the consistency margin and the p1 floor the verdicts use.
    transparent : the wall cells (flat indices, row-major, image order) that the map's own
        scans see through, sorted.
    """

    map_hash: str
    source: str
    n_log: int
    n_used: int
    left_out: dict[str, int]
    misfit: Quantiles
    inliers: Quantiles
    see_through: Quantiles
    sigma_xy: Quantiles
    sigma_yaw: Quantiles
    kappa_scale: float
    nees: Quantiles
    in95: float
    effective_points: float
    n_global: int
    global_right: int
    margin: float = MARGIN
    min_p1: float = MIN_P1
    transparent: tuple[int, ...] = ()
    version: int = PROFILE_VERSION

    @functools.cached_property
    def _transparent(self) -> IntArray:
        return np.asarray(self.transparent, dtype=np.int64)

    def fit(self, candidate: Candidate) -> tuple[float, float, float]:
        """``(misfit, see_through, inliers)`` of ``candidate`` as this map judges them: beams
        through the walls its own scans see through (`transparent`) are not counted.
        """
        return seen_fit(candidate, self._transparent)

    def spread(self, name: str, worse_up: bool = True) -> float:
        """Measure ``name``'s spread over the map's own scans: median to the `SPREAD_TAIL` quantile,
        times `SPREAD_SCALE` (at least `MIN_SPREAD`).
        """
        q: Quantiles = getattr(self, name)
        tail = q.at(SPREAD_TAIL if worse_up else 1.0 - SPREAD_TAIL)
        return max(abs(tail - q.at(0.5)) * SPREAD_SCALE, MIN_SPREAD[name])

    def excess(self, name: str, value: float, worse_up: bool = True) -> float:
        """How far ``value`` lies beyond the map's own median, the worse way, in spreads (>= 0)."""
        if not math.isfinite(value):
            return 0.0
        q: Quantiles = getattr(self, name)
        beyond = (value - q.at(0.5)) * (1.0 if worse_up else -1.0)
        return max(beyond, 0.0) / self.spread(name, worse_up)

    def score(self, misfit: float, see_through: float, inliers: float) -> dict[str, float]:
        """Each scored measure's excess (`excess`); their sum, against `margin`, is the verdict."""
        values = {"misfit": misfit, "see_through": see_through, "inliers": inliers}
        return {name: self.excess(name, values[name], up) for name, up in SCORED}

    def upper(self, name: str) -> float:
        """The most of measure ``name`` a result may have with the others at the median."""
        q: Quantiles = getattr(self, name)
        return q.at(0.5) + self.margin * self.spread(name)

    def lower(self, name: str) -> float:
        """The least of measure ``name`` (the inlier share) a result may have with the others at the median."""
        q: Quantiles = getattr(self, name)
        return q.at(0.5) - self.margin * self.spread(name, worse_up=False)

    def summary(self) -> str:
        """What it learned, in words and numbers, for the CLI."""
        m, i, t = self.misfit, self.inliers, self.see_through
        left = ", ".join(f"{n} {why}" for why, n in self.left_out.items() if n) or "none"
        return "\n".join([
            f"calibrated from {self.source}: {self.n_used} of {self.n_log} scans measured (left out: {left})",
            f"fit at the true pose: misfit median {m.at(0.5):.2f}, p99 {m.at(0.99):.2f}, p99.5 {m.at(0.995):.2f}; "
            f"inliers median {i.at(0.5):.2f}, p1 {i.at(0.01):.2f}; see-through median {t.at(0.5):.1%}, "
            f"p99 {t.at(0.99):.1%}",
            f"not consistent when the excesses over the median, in spreads (median to p95 of the map's own "
            f"scans, ×{SPREAD_SCALE:.2f}), sum past {self.margin:g}: alone, misfit above "
            f"{self.upper('misfit'):.2f}, inliers below "
            f"{self.lower('inliers'):.2f}, see-through above {self.upper('see_through'):.1%}",
            f"walls its own scans see through (glass, open doors): {len(self.transparent)} cells, not counted "
            "as seeing through walls",
            f"covariance: κ × {self.kappa_scale:.2f} from the NEES against the log's poses "
            f"(median NEES {self.nees.at(0.5):.2f}, {self.in95:.0%} inside the 95% ellipsoid)" if TRACKED_WORDS not in
            self.source else "covariance: κ × 1.00: the poses were tracked on this map, so their errors say "
            "nothing of κ",
            f"probabilities: tempered to {self.effective_points:.1f} independent points per scan "
            f"({self.global_right} of {self.n_global} scans localized globally were right); "
            f"ambiguous below p1 {self.min_p1:g}",
        ])

    def to_dict(self) -> dict[str, object]:
        """As the YAML and the cache keep it."""
        out: dict[str, object] = {}
        for name in self.__dataclass_fields__:
            value = getattr(self, name)
            if isinstance(value, Quantiles):
                value = {"levels": list(value.levels), "values": list(value.values)}
            elif name == "transparent":
                value = pack_cells(self._transparent)
            out[name] = value
        return out


#: The most transparent wall cells a profile may hold (a few thousand on real maps).
MAX_TRANSPARENT = 2_000_000


def pack_cells(cells: IntArray) -> str:
    """Sorted flat cell indices as short text: their gaps as little-endian uint32, zlib, base64."""
    gaps = np.diff(np.concatenate([[0], np.asarray(cells, np.int64)])).astype("<u4")
    return base64.b64encode(zlib.compress(gaps.tobytes(), 9)).decode("ascii")


def unpack_cells(text: str) -> tuple[int, ...]:
    """`pack_cells`'s text back, checked: at most `MAX_TRANSPARENT` strictly rising indices.

    Raises ValueError (one line) on anything else, before inflating more than that.
    """
    if not isinstance(text, str) or len(text) > 4 * MAX_TRANSPARENT:
        raise ValueError("transparent cells must be a short base64 text")
    try:
        packed = base64.b64decode(text.encode("ascii"), validate=True)
        inflate = zlib.decompressobj()
        raw = inflate.decompress(packed, 4 * MAX_TRANSPARENT)
    except (ValueError, zlib.error, UnicodeEncodeError):
        raise ValueError("transparent cells are not base64 zlib text") from None
    if inflate.unconsumed_tail or not inflate.eof or len(raw) % 4:
        raise ValueError(f"transparent cells: more than {MAX_TRANSPARENT} or truncated")
    gaps = np.frombuffer(raw, "<u4").astype(np.int64)
    if len(gaps) > 1 and not np.all(gaps[1:] > 0):
        raise ValueError("transparent cells must rise strictly")
    return tuple(int(c) for c in np.cumsum(gaps))


def seen_fit(candidate: Candidate, transparent: IntArray) -> tuple[float, float, float]:
    """``(misfit, see_through, inliers)`` of ``candidate``, its beams through the walls in
    ``transparent`` (sorted flat cell indices) counted as not seeing through.
    """
    beams, cells = candidate.beams, candidate.through_cells
    if beams is None or not sum(beams) or cells is None or not len(transparent) or not len(cells):
        return candidate.misfit, candidate.see_through, candidate.inlier_fraction
    at = np.searchsorted(transparent, cells)
    known = int(np.count_nonzero(transparent[np.minimum(at, len(transparent) - 1)] == cells))
    through = (beams[1] - known) / sum(beams)
    return candidate.inlier_rms + 1.5 * through, through, candidate.inlier_fraction


def transparent_walls(
    prepared: PreparedMap, scans: Sequence[LaserScan], settings: Settings, picks: Sequence[int]
) -> tuple[int, ...]:
    """The wall cells that beams of at least `MIN_SEEN` of ``scans[picks]`` see through at their logged poses."""
    ranker = RayRanker(prepared, settings.model, settings.rank)
    found: list[IntArray] = []
    for n, k in enumerate(picks):
        scan = scans[k]
        pose = frames.poses_map_to_grid(prepared.frame, np.array([scan.reference_pose], dtype=np.float64))[0]
        try:
            points = scan_points([scan], settings.model, scan.T_base_lidar)
        except LocalizerError:  # a scan with no valid range says nothing
            continue
        cells = np.unique(ranker.through_cells(points, (float(pose[0]), float(pose[1]), float(pose[2]))))
        found.append(np.stack([np.full(len(cells), n, np.int64), cells], axis=1))
    if not found:
        return ()
    pairs = np.concatenate(found)
    cells, seen = np.unique(pairs[:, 1], return_counts=True)  # each scan counted once per cell above
    return tuple(int(c) for c in cells[seen >= MIN_SEEN])


@dataclass
class _Measured:
    """The per-scan measures of a calibration run."""

    misfit: list[float] = field(default_factory=list)
    inliers: list[float] = field(default_factory=list)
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
            "(a CARMEN log's corrected FLASER/ROBOTLASER1 poses; a bag's /tf map -> base is not read yet)")
    left_out = {"without a pose": len(scans) - len(posed), "label noise (the map moves them)": 0,
                "no fit": 0}
    transparent = transparent_walls(prepared, scans, settings, [posed[i] for i in spread_picks(len(posed), MASK_SCANS)])
    seen = np.asarray(transparent, dtype=np.int64)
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
        misfit, through, inliers = seen_fit(at_truth, seen)
        got.misfit.append(misfit)
        got.inliers.append(inliers)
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
        global_right=sum(r == 0 for _, r, _ in outcomes), transparent=transparent,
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
    """``hyps`` (found with no profile) as `localize` would have given them with ``profile``.

    The search does not read the profile, so the candidates stay; their probabilities are
    tempered, their covariances scaled and the verdicts taken again. The GUI re-judges a
    result this way after calibrating, and ``globloc bench --calibrated`` scores one search
    before and after.
    """
    from . import verdicts
    from .calibrate_io import Calibration

    if profile is None or not hyps.candidates:
        return hyps
    settings = settings or Settings()
    ranked = np.array([c.ranked_cost for c in hyps.candidates])
    probs = probabilities(ranked, hyps.n_points, profile.effective_points)
    scale = profile.kappa_scale
    candidates = [dataclasses.replace(c, probability=float(p), covariance=None if c.covariance is None
                                      else scale * np.asarray(c.covariance)) for c, p in zip(hyps.candidates, probs,
                                                                                             strict=True)]
    flat = any(r.code == "flat" for r in hyps.ambiguity_reasons)
    h = settings.hypotheses
    why = verdicts.ambiguity_reasons(candidates, probs, flat, h, profile)
    inconsistent = verdicts.consistency_reasons(candidates[0], h, profile)
    return dataclasses.replace(
        hyps, candidates=candidates, ambiguous=bool(why), ambiguity_note=" ".join(r.text for r in why),
        ambiguity_reasons=tuple(why), consistent=not inconsistent, consistency_reasons=tuple(inconsistent),
        calibration=Calibration(profile, "given"),
    )
