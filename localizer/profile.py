"""A map's own yardstick, `MapProfile`: how the scans of the log that built it fit it.

`localizer.calibrate` learns it; the verdicts read it (`localizer.verdicts`): a result is
not consistent when its misfit, see-through and inlier shares together lie too far beyond
those of the map's own scans (`MapProfile.score`: each measure's excess over the median,
in units of its own spread, summed, against the margin), with the beams through the walls
its own scans see through not counted (`MapProfile.fit`). It is kept beside the map and in
the cache (`localizer.calibrate_io`); `transparent` travels as short text (`pack_cells`).
"""

from __future__ import annotations

import base64
import functools
import math
import zlib
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from ._types import IntArray
from .candidate import Candidate, misfit_of

#: Profile format version, bumped when its fields change meaning (2: the spread from the
#: 95th percentile, `min_p1` kept; a version-1 file is read with today's margin and p1 floor).
PROFILE_VERSION = 2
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
MIN_SPREAD = {"misfit": 0.08, "inliers": 0.05, "inliers_seen": 0.05, "see_through": 0.02,
               "sigma_xy": 0.02, "sigma_yaw": math.radians(0.3)}
#: Ambiguous when the calibrated p1 is below this: the level the verdicts promise (an
#: unflagged answer with p1 >= 0.95 is right at least 98% of the time); a scan from another
#: building that fits one place a little better than the next lands below it (chosen on
#: the shared logs, checked leave-one-building-out by `globloc bench --calibrated`).
MIN_P1 = 0.95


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
    tracked : the poses were tracked on this map from odometry (`localizer.calibrate_poses`):
        they say nothing of κ, which stays 1.
    inliers_seen : the inlier share over the beams that reached something (`hit_inliers`),
        the one the watchdog reads; ``None`` in a profile from before it was kept.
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
    transparent: tuple[int, ...] = field(default=(), repr=False)
    tracked: bool = False
    inliers_seen: Quantiles | None = None
    version: int = PROFILE_VERSION

    def __post_init__(self) -> None:
        cells = self._transparent
        if len(cells) and (cells[0] < 0 or np.any(np.diff(cells) <= 0)):
            raise ValueError("a profile's transparent cells must be rising cell indices")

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

    def worse_share(self, name: str, value: float) -> float:
        """About what share of the map's own scans measure ``name`` better than ``value``."""
        q: Quantiles = getattr(self, name)
        below = q.share_below(value)
        return 1.0 - below if name == "inliers" else below

    @property
    def watched(self) -> tuple[tuple[str, bool], ...]:
        """The measures the watchdog sums (`SCORED`, with the inlier share over the beams that
        reached something when the profile kept it), and whether more is worse.
        """
        return (*SCORED[:2], ("inliers_seen" if self.inliers_seen is not None else "inliers", False))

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
            f"(median NEES {self.nees.at(0.5):.2f}, {self.in95:.0%} inside the 95% ellipsoid)" if not self.tracked
            else "covariance: κ × 1.00: the poses were tracked on this map, so their errors say nothing of κ",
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
    if not text:
        raise ValueError("transparent cells are empty text (no cells is the packing of none)")
    try:
        packed = base64.b64decode(text.encode("ascii"), validate=True)
        inflate = zlib.decompressobj()
        raw = inflate.decompress(packed, 4 * MAX_TRANSPARENT)
    except (ValueError, zlib.error, UnicodeEncodeError):
        raise ValueError("transparent cells are not base64 zlib text") from None
    if inflate.unconsumed_tail or inflate.unused_data or not inflate.eof or len(raw) % 4:
        raise ValueError(f"transparent cells: more than {MAX_TRANSPARENT} or truncated")
    gaps = np.frombuffer(raw, "<u4").astype(np.int64)
    if len(gaps) > 1 and not np.all(gaps[1:] > 0):
        raise ValueError("transparent cells must rise strictly")
    return tuple(int(c) for c in np.cumsum(gaps))


def hit_inliers(candidate: Candidate, inliers: float) -> float:
    """The inlier share over the beams that reached something: returns that end in the
    map's free space, far from any wall (people, carts in front of the lidar), left out.
    A crowd then does not make a right pose look wrong; a wrong pose still shows beams
    through walls and a loose fit.
    """
    beams = candidate.beams
    if beams is None or sum(beams) <= beams[2]:
        return inliers
    total = sum(beams)
    return min(1.0, inliers * total / (total - beams[2]))


def seen_fit(candidate: Candidate, transparent: IntArray) -> tuple[float, float, float]:
    """``(misfit, see_through, inliers)`` of ``candidate``, its beams through the walls in
    ``transparent`` (sorted flat cell indices) counted as not seeing through.
    """
    beams, cells = candidate.beams, candidate.through_cells
    if beams is None or not sum(beams) or cells is None or not len(transparent) or not len(cells):
        return candidate.misfit, candidate.see_through, candidate.inlier_fraction
    known = int(np.count_nonzero(np.isin(cells, transparent)))
    through = max(beams[1] - known, 0) / sum(beams)
    return misfit_of(candidate.inlier_rms, through), through, candidate.inlier_fraction
