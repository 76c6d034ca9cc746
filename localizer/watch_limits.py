"""The watchdog's CUSUM limits from a map's profile: k, h and the false-alarm rate they promise.

`localizer.watch` says how they are used; `thresholds` how they are set (a bound, from
the profile's quantiles of the map's own scans, on the moment generating function of one
scan's evidence at a right pose, and Lundberg's inequality).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .errors import ConfigError
from .profile import MapProfile

if TYPE_CHECKING:
    from .watch import WatchConfig

#: The least CUSUM threshold [spreads]: a profile of a few clean scans (a simulated map)
#: promises a thin tail it never saw; one scan must then still be far off to alarm alone.
MIN_THRESHOLD = 8.0
#: The share of the unknown tail beyond the profile's last kept quantile (its level, 99.5 %).
TAIL = 0.005


#: The weights `thresholds` tries for each measure (a share of the sum), in steps of this.
WEIGHT_STEP = 0.05


@dataclass(frozen=True)
class Thresholds:
    """The CUSUM's k and h, and the false-alarm rate they promise (`thresholds`)."""

    drift: float
    threshold: float
    theta: float
    rate_hz: float

    @property
    def false_alarms_per_hour(self) -> float:
        """Lundberg's bound: ``rate · 3600 · exp(−θh)`` (independent scans, stack within tolerance)."""
        return self.rate_hz * 3600.0 * math.exp(-self.theta * self.threshold)

    def promise(self) -> str:
        """The bound in words: "at most 0.01 false alarms per hour at 3 Hz" (a bound far below
        what any log could show is said as "fewer than 0.001").
        """
        return promise(self.false_alarms_per_hour, self.rate_hz)

    def to_dict(self) -> dict[str, float]:
        """For ``--json``."""
        return {"drift": self.drift, "threshold": self.threshold, "theta": self.theta, "rate_hz": self.rate_hz,
                "false_alarms_per_hour": self.false_alarms_per_hour}


def promise(per_hour: float, rate_hz: float) -> str:
    """`Thresholds.promise` of a rate per hour at ``rate_hz`` scored scans a second."""
    amount = "fewer than 0.001" if per_hour < 1e-3 else f"at most {per_hour:.2g}"
    return f"{amount} false alarms per hour at {rate_hz:g} Hz"


def excess_survival(profile: MapProfile, name: str, worse_up: bool, x: np.ndarray) -> np.ndarray:
    """P(one measure's excess > x) of a scan at its right pose, from the profile's quantiles.

    Beyond the last kept quantile (`TAIL` of the scans beyond it) the tail is taken as
    exponential, with the decay of the last two kept levels (peaks over a threshold): the
    profile keeps nothing further out, so this is an assumption, and the bench checks it.
    """
    q = getattr(profile, name)
    spread, mid = profile.spread(name, worse_up), q.at(0.5)
    sign = 1.0 if worse_up else -1.0
    levels = list(q.levels) if worse_up else [1.0 - v for v in q.levels]
    values = [(v - mid) * sign / spread for v in q.values]
    pairs = sorted((e, 1.0 - lv) for e, lv in zip(values, levels, strict=True) if math.isfinite(e))
    if len(pairs) < 2:
        return np.where(x <= 0.0, 1.0, TAIL)
    e_hi, p_hi = pairs[-1]
    e_lo, p_lo = pairs[-2]
    beta = max((e_hi - e_lo) / max(math.log(p_lo / p_hi), 1e-9), 0.05)
    inside = np.interp(x, [e for e, _ in pairs], [p for _, p in pairs], left=1.0)
    out: np.ndarray = np.where(x > e_hi, p_hi * np.exp(-(x - e_hi) / beta), np.minimum(inside, 1.0))
    return np.where(x < 0.0, 1.0, out)


def thresholds(profile: MapProfile | None, config: WatchConfig) -> Thresholds:
    """K and h for ``profile`` (see the module docstring); without a profile, h from the config or 12.

    The fit excess is a sum of three measures' excesses, not independent; Jensen's inequality
    bounds its moment generating function whatever their dependence, for any weights wᵢ
    summing to 1: ``E exp(θ min(Σᵢ eᵢ, cap)) ≤ Σᵢ wᵢ E exp(θ min(eᵢ/wᵢ, cap))``, each from
    that measure's survival (`excess_survival`). The weights (a grid of `WEIGHT_STEP`) that
    allow the largest θ are kept: a measure with a long tail gets more of the sum.
    """
    k = config.drift
    if profile is None:
        return Thresholds(k, config.threshold or 12.0, math.nan, config.rate_hz)
    y = np.linspace(0.0, config.cap, 401)
    dy = y[1] - y[0]
    steps = round(1.0 / WEIGHT_STEP)
    surv = [{j: excess_survival(profile, name, up, j * WEIGHT_STEP * y) for j in range(1, steps)}
            for name, up in profile.watched]

    def mgf(theta: float, weights: tuple[int, ...]) -> float:  # E exp(θ(min(e, cap) − k)), bounded as above
        grow = theta * np.exp(theta * y) * dy
        each = [j * WEIGHT_STEP * (1.0 + float(np.sum(grow * s[j]))) for j, s in zip(weights, surv, strict=True)]
        return math.exp(-theta * k) * sum(each)

    def largest(weights: tuple[int, ...]) -> float:
        lo, hi = 0.0, 10.0
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if mgf(mid, weights) <= 1.0 else (lo, mid)
        return lo

    grid = [(a, b, steps - a - b) for a in range(1, steps) for b in range(1, steps - a)]
    theta = max(largest(w) for w in grid)
    if config.threshold is not None:
        h = config.threshold
    elif theta <= 1e-6:
        raise ConfigError(f"the map's own scans fit it too loosely for a drift of {k:g} spreads: raise watch_drift")
    else:
        h = max(math.log(config.rate_hz * 3600.0 / config.false_alarms_per_hour) / theta, MIN_THRESHOLD)
    return Thresholds(k, h, theta, config.rate_hz)
