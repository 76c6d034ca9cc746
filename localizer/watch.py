"""The lost-robot watchdog: does the navigation stack's pose still fit the map?

A `Watchdog` takes the scans one at a time with the pose the navigation stack gives the
robot (AMCL's, or a log's corrected pose on replay), its odometry and its stamp. At a
bounded rate (`WatchConfig.rate_hz` of scan time) it refines the stack's pose locally
(`api.measure_at`, the refinement a clicked pose gets) and turns the fit into one number of
evidence against the pose (`evidence`):

- the fit's excess over the map's own scans, in the map's own spreads
  (`MapProfile.score`, summed: the quantity the consistency verdict reads), and
- how far the refinement had to move the pose beyond a tolerance (the stack's pose may be
  a little off; a pose the map moves by metres is not the robot's).

One scan is noisy (a robot in a crowd, a spot the map fits badly), so the evidence is
accumulated by a CUSUM, ``S ← clip(S + min(e, cap, h) − k, 0, 2h)``: ``doubtful`` once ``S``
passes ``doubtful_share · h``, ``lost`` at ``h``. One scan adds at most ``h − k``, so it
takes two scans at least (a single glitched scan, rare as it is, stays a doubt), or a
trusted answer elsewhere (below). A robot standing still at a right pose
adds about ``−k`` a scan and never drifts up; a person in view cuts a few beams short, in
the map's free space: the truncated loss bounds their cost, and the inlier share is taken
over the other beams (a wrong pose shows beams through walls and a loose fit instead).

**How k and h are set** (`localizer.watch_limits.thresholds`): from the profile alone. Each scored measure's
excess over the median of the map's own scans has a survival function read off the
profile's quantiles; beyond the last kept quantile (0.5 %) its tail is extrapolated as
exponential (`localizer.watch_limits.excess_survival`). Jensen's inequality bounds the moment generating function
of their sum, whatever their dependence; so the CUSUM's increments have an adjustment
coefficient θ (``E exp(θ(min(e, cap) − k)) ≤ 1``), and Lundberg's inequality bounds the
chance that ``S`` is past ``h`` at any one scored scan by ``exp(−θh)``:
``h = ln(rate · 3600 / target) / θ`` for ``target`` false alarms per hour at ``rate``
scans scored per second (never below `localizer.watch_limits.MIN_THRESHOLD`); `Thresholds.false_alarms_per_hour`
states it. It assumes independent scans and a stack within the tolerance; the kidnap bench
(`localizer.bench.kidnap`) measures what the real logs give.

A doubt is checked at once: while ``doubtful`` or ``lost``, `Watchdog` runs `api.localize`
over the doubt's scans (those since the statistic began to climb, at most
`WatchConfig.recover_s` back; a drive when their odometry moves, `localizer.drive`). A
trusted answer (neither ambiguous nor inconsistent nor moved) distinct from the stack's
pose (`WatchConfig.distinct`) is a second, independent piece of evidence: the pose is
called ``lost`` then, and the answer proposed. An answer at the stack's own pose clears the
doubt instead. After a proposal, none for `WatchConfig.hold_off_s`. A live node runs the
search in a worker thread (``step(..., search=False)``, `Watchdog.search`,
`Watchdog.resolve`) so that scoring keeps up with the scans meanwhile.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

import numpy as np

from ._validate import check_int_range, check_positive, check_range
from .errors import ConfigError, LocalizerError
from .geometry import Pose, wrap_angle
from .profile import MapProfile, hit_inliers
from .scans import LaserScan
from .settings import Settings
from .watch_limits import thresholds
from .watch_types import Proposal, SearchRequest, State, WatchStep

if TYPE_CHECKING:
    from .hypotheses import Candidate, Hypotheses
    from .prepared import PreparedMap

__all__ = ["Evidence", "Proposal", "SearchRequest", "State", "WatchConfig", "WatchStep", "Watchdog", "evidence",
           "replay_clock", "times_lost"]


@dataclass(frozen=True)
class WatchConfig:
    """How the watchdog scores, accumulates and recovers.

    Attributes
    ----------
    rate_hz : most scans scored per second of scan time (the others are skipped).
    false_alarms_per_hour : the target the threshold is set for (`thresholds`).
    drift : the CUSUM's k, per scored scan, in spreads of the map's own fit.
    threshold : the CUSUM's h; ``None``: from the profile for ``false_alarms_per_hour``.
    cap : one scan adds at most this much evidence (the tail the profile cannot see).
    doubtful_share : ``doubtful`` once the statistic passes this share of ``threshold``.
    tolerance_m, tolerance_yaw : the refinement may move the stack's pose this much
        [m, rad] for free (AMCL's own jitter); beyond, each tolerance more is one spread.
    recover_s, recover_min_scans : the scans a search takes (a drive when they move): those
        since the doubt began, at most ``recover_s`` seconds back, at least
        ``recover_min_scans`` of them.
    distinct_m, distinct_yaw : an answer is a proposal only this far from the stack's pose.
    hold_off_s : after a proposal, no other for this long.
    retry_s : while lost without a proposal, a new search at most this often [s].
    """

    rate_hz: float = 3.0
    false_alarms_per_hour: float = 0.01
    drift: float = 2.0
    threshold: float | None = None
    cap: float = 30.0
    doubtful_share: float = 0.35
    tolerance_m: float = 0.3
    tolerance_yaw: float = math.radians(5.0)
    recover_s: float = 6.0
    recover_min_scans: int = 1
    distinct_m: float = 0.5
    distinct_yaw: float = math.radians(10.0)
    hold_off_s: float = 30.0
    retry_s: float = 1.0

    def __post_init__(self) -> None:
        for name in ("rate_hz", "false_alarms_per_hour", "drift", "cap", "tolerance_m", "tolerance_yaw",
                     "recover_s", "distinct_m", "distinct_yaw"):
            check_positive(f"watch_{name}", getattr(self, name))
        if self.threshold is not None:
            check_positive("watch_threshold", self.threshold)
        check_range("watch_doubtful_share", self.doubtful_share, 0.0, 1.0, low_open=True)
        check_range("watch_hold_off_s", self.hold_off_s, 0.0, 1e6)
        check_range("watch_retry_s", self.retry_s, 0.0, 1e6)
        check_int_range("watch_recover_min_scans", self.recover_min_scans, 1, 100)
        if self.cap <= self.drift:
            raise ConfigError(f"watch_cap ({self.cap:g}) must exceed watch_drift ({self.drift:g})")

    def distinct(self, a: Pose, b: Pose) -> bool:
        """Whether ``a`` and ``b`` are different places for a proposal (either rule)."""
        return math.hypot(a[0] - b[0], a[1] - b[1]) > self.distinct_m or \
            abs(wrap_angle(a[2] - b[2])) > self.distinct_yaw


@dataclass(frozen=True)
class Evidence:
    """One scored scan: the fit at the refined pose and how far the refinement moved."""

    fit: float
    moved_m: float
    moved_yaw: float
    moved: float
    refined: Pose

    @property
    def total(self) -> float:
        """Fit excess plus moved excess, in spreads."""
        return self.fit + self.moved


def evidence(candidate: Candidate, stack_pose: Pose, profile: MapProfile | None, config: WatchConfig,
             settings: Settings) -> Evidence:
    """The evidence of one refined scan against the stack's pose (the module docstring)."""
    from . import verdicts

    if profile is not None:
        misfit, through, inliers = profile.fit(candidate)
        values = {"misfit": misfit, "see_through": through, "inliers": inliers,
                  "inliers_seen": hit_inliers(candidate, inliers)}
        fit = sum(profile.excess(name, values[name], up) for name, up in profile.watched)
    else:  # uncalibrated: the global consistency rule, one spread a reason
        fit = 3.0 * len(verdicts.consistency_reasons(candidate, settings.hypotheses))
    if not math.isfinite(fit):
        fit = config.cap
    p = candidate.pose
    d = math.hypot(p[0] - stack_pose[0], p[1] - stack_pose[1])
    dyaw = abs(wrap_angle(p[2] - stack_pose[2]))
    moved = max(d / config.tolerance_m - 1.0, 0.0) + max(dyaw / config.tolerance_yaw - 1.0, 0.0)
    return Evidence(float(fit), d, dyaw, moved, p)


@dataclass
class _Kept:
    scan: LaserScan
    stamp: float


@dataclass
class Watchdog:
    """The watchdog's state over one run (see the module docstring); `step` takes each scan."""

    prepared: PreparedMap
    profile: MapProfile | None
    config: WatchConfig = field(default_factory=WatchConfig)
    settings: Settings = field(default_factory=Settings)
    T_base_lidar: Pose | None = None

    def __post_init__(self) -> None:
        self.limits = thresholds(self.profile, self.config)
        self.statistic = 0.0
        self.state: State = "tracking"
        self._last_scored = -math.inf
        self._last_proposal = -math.inf
        self._last_search = -math.inf
        self._onset = math.inf  # the first scored scan of the statistic's current climb from 0
        self._now: tuple[Pose, Pose | None] = ((0.0, 0.0, 0.0), None)  # the last scored scan's stack and odometry
        self._recent: deque[_Kept] = deque(maxlen=200)
        self.settings = self.settings.with_profile(self.profile)

    @property
    def doubtful_level(self) -> float:
        """The statistic past which the state is ``doubtful`` (and a search checks the pose)."""
        return self.config.doubtful_share * self.limits.threshold

    def step(self, scan: LaserScan, stack_pose: Pose, odom_pose: Pose | None, stamp: float, *,
             search: bool = True, in_flight: bool = False) -> WatchStep:
        """Take one scan with the stack's pose and odometry at ``stamp`` [s]; say the state.

        When a search is due (`request`), ``search=True`` runs it here; ``search=False``
        returns it in `WatchStep.request` for the caller to run (`search`, `resolve`);
        ``in_flight``: the caller's search is still running, so none is asked for.
        """
        from .api import measure_at

        if not all(math.isfinite(v) for v in stack_pose):
            raise LocalizerError(f"the stack's pose at {stamp:.3f} s is not finite: {stack_pose}")
        scan = replace(scan, odom_pose=odom_pose, stamp=stamp)
        if stamp < self._last_scored:  # a clock that went back (a replay restarted): start over in time
            self._last_scored = self._last_proposal = self._last_search = -math.inf
            self._recent.clear()  # scans of the old timeline are no drive with this one
            self._onset = stamp if self.statistic > 0.0 else math.inf
        keep_s = max(self.config.recover_s, 1.0)
        self._recent.append(_Kept(scan, stamp))
        while len(self._recent) > self.config.recover_min_scans and stamp - self._recent[0].stamp > keep_s:
            self._recent.popleft()
        if stamp - self._last_scored < 1.0 / self.config.rate_hz:
            return WatchStep(stamp, self.state, "not scored (rate bound)", False, math.nan, self.statistic,
                             stack_pose)
        self._last_scored = stamp
        self._now = (stack_pose, odom_pose)
        try:
            cand = measure_at(self.prepared, [scan], stack_pose, self.settings,
                              T_base_lidar=self.T_base_lidar or scan.T_base_lidar)
            ev = evidence(cand, stack_pose, self.profile, self.config, self.settings)
        except LocalizerError as err:  # a scan with no valid beam says nothing
            return WatchStep(stamp, self.state, f"not scored: {err}", False, math.nan, self.statistic, stack_pose)
        lim = self.limits
        if self.statistic <= 0.0:
            self._onset = stamp
        # one scan adds at most h − k: lost takes two scans at least (or a trusted answer elsewhere)
        gain = min(ev.total, self.config.cap, lim.threshold)
        self.statistic = min(max(self.statistic + gain - lim.drift, 0.0), 2.0 * lim.threshold)
        self._settle()
        reason = self._reason(ev)
        out = WatchStep(stamp, self.state, reason, True, ev.total, self.statistic, stack_pose, ev.refined,
                        ev.fit, ev.moved_m)
        request, why = (None, "a search is running") if in_flight and self.state != "tracking" \
            else self.request(stack_pose, stamp, odom_pose)
        if request is None:
            return replace(out, reason=f"{reason}; {why}" if why else reason)
        if not search:
            return replace(out, reason=f"{reason}; {why}", request=request)
        proposal, what = self.resolve(request, self.search(request))
        return replace(out, state=self.state, statistic=self.statistic, reason=f"{reason}; {what}",
                       proposal=proposal, searched=True)

    def _settle(self) -> None:
        """The state the statistic says: ``lost`` at h, and it holds until the statistic falls
        under the doubtful level (the stack's pose fits again: someone set it).
        """
        if self.statistic <= 0.0:
            self._onset = math.inf
        if self.state == "lost" and self.statistic < self.doubtful_level:
            self.state = "tracking"
        elif self.statistic >= self.limits.threshold:
            self.state = "lost"
        elif self.state != "lost":
            self.state = "doubtful" if self.statistic >= self.doubtful_level else "tracking"

    def _reason(self, ev: Evidence) -> str:
        fit = f"fit {ev.fit:.1f} spreads beyond the map's own scans" if self.profile is not None \
            else f"fit {ev.fit:.1f} (uncalibrated: the global rule)"
        moved = f"the map moves the pose {ev.moved_m:.2f} m, {math.degrees(ev.moved_yaw):.0f}°"
        return f"{fit}, {moved}; evidence {self.statistic:.1f} of {self.limits.threshold:.1f}"

    def request(self, stack_pose: Pose, stamp: float, odom_pose: Pose | None) -> tuple[SearchRequest | None, str]:
        """The search due now, if any, and why (or why not).

        ``doubtful`` asks the global search whether another place explains the doubt's
        scans (those since the statistic's climb began, at most `WatchConfig.recover_s`
        back): a trusted answer elsewhere is evidence enough to call the pose lost at once,
        one at the stack's pose clears the doubt. ``lost`` keeps asking, at most every
        `WatchConfig.retry_s`, until a proposal (then none for `WatchConfig.hold_off_s`).
        """
        if self.state == "tracking":
            return None, ""
        if stamp - self._last_proposal < self.config.hold_off_s:
            return None, (f"proposed a pose {stamp - self._last_proposal:.0f} s ago: held off, no other search for "
                          f"{self.config.hold_off_s:g} s")
        if stamp - self._last_search < self.config.retry_s:
            return None, f"searched {stamp - self._last_search:.1f} s ago"
        since = max(min(self._onset, stamp), stamp - self.config.recover_s)
        scans = [k.scan for k in self._recent if k.stamp >= since]
        if len(scans) < self.config.recover_min_scans:
            scans = [k.scan for k in self._recent][-self.config.recover_min_scans:]
        self._last_search = stamp
        why = "checking the doubt by a global search" if self.state == "doubtful" else "searching where the robot is"
        return SearchRequest(tuple(scans), stack_pose, stamp, odom_pose, why, self.statistic), why

    def search(self, request: SearchRequest) -> Hypotheses | LocalizerError:
        """The global search of ``request`` (no state touched: safe in a worker thread)."""
        from .api import localize

        try:
            return localize(self.prepared, request.scans, self.settings, T_base_lidar=self.T_base_lidar,
                            profile=self.profile)
        except LocalizerError as err:
            return err

    def resolve(self, request: SearchRequest, answer: Hypotheses | LocalizerError) -> tuple[Proposal | None, str]:
        """Take a search's answer: propose a trusted one distinct from the stack's pose (and call
        the pose ``lost``), clear the doubt when it confirms the stack's pose; say what happened.

        A live node resolves a search after later scans were scored: a confirmation takes back
        only the evidence that the search covered (``request.statistic``), and a proposal is
        judged against the stack's pose now (its own, carried to now by the odometry), none
        when the stack's pose fits again since the search began.
        """
        n = len(request.scans)
        if isinstance(answer, LocalizerError):
            return None, f"the search over the last {n} scans gave nothing: {answer}"
        if not answer.candidates:
            return None, "the search found no pose"
        best = answer.best.pose
        if not answer.trusted:
            return None, f"the search's answer is not trusted ({_why(answer)}): no proposal"
        if not self.config.distinct(best, request.stack_pose):
            self.statistic = max(self.statistic - request.statistic, 0.0)
            self._settle()
            return None, f"the search over the last {n} scans confirms the stack's pose"
        away = math.hypot(best[0] - request.stack_pose[0], best[1] - request.stack_pose[1])
        proposal = Proposal(best, request.stamp, n, answer.best.probability,
                            f"a trusted answer over {n} scans, {away:.1f} m from the stack's pose", request.odom_pose)
        if self._last_scored > request.stamp:  # scans were scored while the search ran: judge it against now
            if self.state == "tracking":
                return None, "the stack's pose fits again since the search began: no proposal"
            stack_now, odom_now = self._now
            if not self.config.distinct(proposal.carried_to(odom_now), stack_now):
                return None, "the stack's pose came to the search's answer meanwhile: no proposal"
        if request.stamp - self._last_proposal < self.config.hold_off_s:
            return None, f"held off ({self.config.hold_off_s:g} s after the last proposal)"
        self._last_proposal = request.stamp
        self.state = "lost"
        self.statistic = max(self.statistic, self.limits.threshold)
        return proposal, "proposed a pose"


def times_lost(steps: Sequence[WatchStep]) -> int:
    """How often ``steps`` turn ``lost`` (a first step already lost counts once)."""
    before: list[WatchStep | None] = [None, *steps[:-1]]
    return sum(b.state == "lost" and (a is None or a.state != "lost") for a, b in zip(before, steps, strict=True))


def _why(hyps: Hypotheses) -> str:
    codes = [r.code for r in (*hyps.ambiguity_reasons, *hyps.consistency_reasons)]
    return ", ".join(codes) or ("moved" if hyps.moved else "flagged")


#: Seconds a scan the replay clock makes up (`replay_clock`) when a log's stamps do not advance.
MADE_UP_DT = 2.0


def replay_clock(scans: Sequence[LaserScan]) -> tuple[np.ndarray, str]:
    """The scans' stamps from the first, never going back, and what they are; made up at
    `MADE_UP_DT` a scan when they do not advance (a log with stamps quantised to 10 000 s).
    """
    t = np.array([s.stamp for s in scans], dtype=np.float64)
    if len(t) < 2 or float(np.median(np.diff(t))) <= 0.0:
        return np.arange(len(t)) * MADE_UP_DT, f"the log's stamps do not advance: made up at {MADE_UP_DT:g} s a scan"
    return np.maximum.accumulate(t - t[0]), "the log's stamps"
