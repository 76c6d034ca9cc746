"""``globloc bench --kidnap``: the lost-robot watchdog (`localizer.watch`) on the shared logs.

For each log, the map is built from its even scans and calibrated from them (as
``globloc bench --calibrated`` does); the odd scans are replayed, with the log's corrected
pose as the navigation stack's pose:

- **clean**: the whole log, no kidnap: every turn to ``lost`` is a false alarm (and every
  proposal a false proposal), counted per hour of log time;
- **kidnaps**: seeded trials, half of each kind, each a short replay (`WARM_UP` scans, then
  up to `HORIZON_S` of log time after the kidnap, at least `HORIZON_SCANS` scans):
  ``shifted``: from a random odd scan on, the stack's pose is off by 1-20 m and a random
  heading (the stack is lost); ``carried``: from that scan on, the scans (and the motion
  their odometry shows) come from another place of the log at least `CARRIED_M` away,
  while the stack's pose goes on along the old path (the robot was carried).

A trial's detection is its first ``lost`` at or after the kidnap: its delay in log seconds,
in metres the robot drove, and in scans (the first scan after the kidnap is delay 0). A
proposal is right within 0.25 m and 3° of the true pose at its scan; any other is wrong
(every proposal is trusted by construction). The CSAIL log's stamps are quantised to
10 000 s; its replay clock is made up (`localizer.watch.replay_clock`), and said so.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..calibrate import DEFAULT_GLOBAL, calibrate_map
from ..geometry import Pose, compose, invert, wrap_angle
from ..prepared import PreparedMap, prepare
from ..profile import MapProfile
from ..scans import LaserScan
from ..settings import Settings
from ..watch import WatchConfig, Watchdog, WatchStep, replay_clock, times_lost
from .calibrated import _pct
from .core import _close, building_name, log_scans_and_map

WARM_UP = 4
HORIZON_S = 20.0
HORIZON_SCANS = 6
SHIFT_M = (1.0, 20.0)
CARRIED_M = 10.0
WITHIN_S = 3.0


@dataclass
class Site:
    """One building: its map and profile from the even scans, the odd scans with their replay clock."""

    name: str
    prepared: PreparedMap
    profile: MapProfile
    scans: list[LaserScan]
    stamps: np.ndarray
    clock: str

    @property
    def truth(self) -> list[Pose]:
        """The odd scans' corrected poses."""
        return [s.reference_pose for s in self.scans]  # type: ignore[misc]


def odometry_continued(before: Pose, src_first: Pose, src_now: Pose) -> Pose:
    """``src_now``'s motion since ``src_first``, continued from ``before`` (a robot carried: its
    odometry goes on smoothly while its scans come from elsewhere).
    """
    return compose(before, compose(invert(src_first), src_now))


def load_site(log: Path, settings: Settings, n_calibrate: int = 200) -> Site:
    """The map and profile of a log's even scans, and its odd scans to replay."""
    scans, grid = log_scans_and_map(log)
    prepared = prepare(grid)
    name = building_name(log)
    profile = calibrate_map(prepared, scans[0::2], settings, source=f"{name} even scans", n_scans=n_calibrate,
                            n_global=min(DEFAULT_GLOBAL, n_calibrate // 6))
    odd = scans[1::2]
    stamps, clock = replay_clock(odd)
    return Site(name, prepared, profile, odd, stamps, clock)


def _watchdog(site: Site, config: WatchConfig, settings: Settings) -> Watchdog:
    return Watchdog(site.prepared, site.profile, config, settings)


def replay_clean(site: Site, config: WatchConfig, settings: Settings) -> list[WatchStep]:
    """The whole odd log with the stack's pose right: every step."""
    dog = _watchdog(site, config, settings)
    return [dog.step(s, p, s.odom_pose, float(t)) for s, p, t in zip(site.scans, site.truth, site.stamps, strict=True)]


@dataclass
class Trial:
    """One kidnap: from odd scan ``at`` on, ``shifted`` (the stack's pose by ``shift``) or ``carried``
    (the scans from odd scan ``source`` on).
    """

    building: str
    kind: str
    at: int
    shift: Pose = (0.0, 0.0, 0.0)
    source: int = -1
    steps: list[dict[str, Any]] = field(default_factory=list)
    detected_scan: int = -1
    delay_s: float = math.nan
    delay_m: float = math.nan
    proposal_right: bool | None = None
    propose_s: float = math.nan

    def to_dict(self) -> dict[str, Any]:
        """For ``--json``."""
        return {"building": self.building, "kind": self.kind, "at": self.at, "shift": list(self.shift),
                "source": self.source, "detected_scan": self.detected_scan, "delay_s": self.delay_s,
                "delay_m": self.delay_m, "proposal_right": self.proposal_right, "propose_s": self.propose_s,
                "steps": self.steps}


def make_trials(site: Site, n: int, rng: np.random.Generator) -> list[Trial]:
    """``n`` seeded kidnaps of the site, alternating shifted and carried."""
    truth = np.array(site.truth)
    out = []
    last = len(site.scans) - HORIZON_SCANS - 1
    for k in range(n):
        at = int(rng.integers(WARM_UP, max(last, WARM_UP + 1)))
        if k % 2 == 0:
            r, a = rng.uniform(*SHIFT_M), rng.uniform(-math.pi, math.pi)
            shift = (r * math.cos(a), r * math.sin(a), rng.uniform(-math.pi, math.pi))
            out.append(Trial(site.name, "shifted", at, shift))
            continue
        far = np.flatnonzero(np.hypot(*(truth[:last, :2] - truth[at, :2]).T) >= CARRIED_M)
        source = int(rng.choice(far)) if len(far) else (at + len(site.scans) // 2) % max(last, 1)
        out.append(Trial(site.name, "carried", at, source=source))
    return out


def run_trial(site: Site, trial: Trial, config: WatchConfig, settings: Settings) -> Trial:
    """Replay one kidnap (see the module docstring) and fill in its outcome."""
    dog = _watchdog(site, config, settings)
    truth, t = site.truth, site.stamps
    start = trial.at - WARM_UP
    t0, driven = float(t[trial.at]), 0.0
    for j in range(start, len(site.scans)):
        after = j - trial.at
        if after >= HORIZON_SCANS and float(t[j]) - t0 > HORIZON_S:
            break
        if after < 0:
            scan, stack, real, odom = site.scans[j], truth[j], truth[j], site.scans[j].odom_pose
        elif trial.kind == "shifted":
            scan, real, odom = site.scans[j], truth[j], site.scans[j].odom_pose
            sx, sy, syaw = trial.shift
            stack = (real[0] + sx, real[1] + sy, wrap_angle(real[2] + syaw))
        else:
            src = trial.source + after
            if src >= len(site.scans):
                break
            scan, real, stack = site.scans[src], truth[src], truth[j]
            before = site.scans[trial.at - 1].odom_pose
            odom = None if before is None or scan.odom_pose is None or site.scans[trial.source].odom_pose is None \
                else odometry_continued(before, site.scans[trial.source].odom_pose, scan.odom_pose)  # type: ignore[arg-type]
        if after > 0:
            prev = truth[trial.source + after - 1] if trial.kind == "carried" else truth[j - 1]
            driven += math.hypot(real[0] - prev[0], real[1] - prev[1])
        step = dog.step(scan, stack, odom, float(t[j]))
        trial.steps.append({"after": after, "truth": list(real), **step.to_dict()})
        if after >= 0 and step.state == "lost" and trial.detected_scan < 0:
            trial.detected_scan, trial.delay_s, trial.delay_m = after, float(t[j]) - t0, driven
        if after >= 0 and step.proposal is not None:
            trial.proposal_right = _close(step.proposal.pose, real)
            trial.propose_s = float(t[j]) - t0
            break
    return trial


def _clean_row(site: Site, steps: Sequence[WatchStep]) -> dict[str, Any]:
    hours = max(float(site.stamps[-1] - site.stamps[0]), 1e-9) / 3600.0
    alarms = times_lost(steps)
    scored = [s for s in steps if s.scored]
    return {"building": site.name, "scans": len(steps), "scored": len(scored), "hours": hours, "clock": site.clock,
            "false_alarms": alarms, "false_alarms_per_hour": alarms / hours,
            "false_proposals": sum(s.proposal is not None for s in steps),
            "doubtful": sum(s.state == "doubtful" for s in steps),
            "score_p99": float(np.percentile([s.score for s in scored], 99)) if scored else math.nan,
            "score_max": max((s.score for s in scored), default=math.nan)}


def _kidnap_row(name: str, trials: Sequence[Trial]) -> dict[str, Any]:
    det = [t for t in trials if t.detected_scan >= 0]
    proposed = [t for t in trials if t.proposal_right is not None]
    return {"building": name, "kidnaps": len(trials), "detected": len(det),
            "within_3s": sum(t.delay_s <= WITHIN_S for t in det),
            "first_scan": sum(t.detected_scan == 0 for t in det),
            "delay_s_median": float(np.median([t.delay_s for t in det])) if det else math.nan,
            "delay_m_median": float(np.median([t.delay_m for t in det])) if det else math.nan,
            "proposed": len(proposed), "right": sum(bool(t.proposal_right) for t in proposed),
            "wrong": sum(not t.proposal_right for t in proposed),
            "propose_s_median": float(np.median([t.propose_s for t in proposed])) if proposed else math.nan}


def run_kidnap(
    logs: Sequence[Path], n_kidnaps: int = 10, seed: int = 0, settings: Settings | None = None,
    config: WatchConfig | None = None, echo: Callable[[str], object] | None = print, n_calibrate: int = 200,
) -> tuple[str, dict[str, Any]]:
    """The clean replays and the kidnap trials of every log: the tables as text, and every trial."""
    settings = settings or Settings()
    config = config or WatchConfig()
    rng = np.random.default_rng(seed)
    clean_rows, kidnap_rows, trials, limits = [], [], [], {}
    for log in logs:
        site = load_site(Path(log), settings, n_calibrate)
        dog = _watchdog(site, config, settings)
        limits[site.name] = dog.limits.to_dict()
        clean_rows.append(_clean_row(site, replay_clean(site, config, settings)))
        mine = [run_trial(site, t, config, settings) for t in make_trials(site, n_kidnaps, rng)]
        trials += mine
        for kind in ("shifted", "carried"):
            kidnap_rows.append({**_kidnap_row(site.name, [t for t in mine if t.kind == kind]), "kind": kind})
        if echo:
            echo(f"{site.name}: {clean_rows[-1]['false_alarms']} false alarms, "
                 f"{sum(t.detected_scan >= 0 for t in mine)}/{len(mine)} kidnaps detected, "
                 f"k {dog.limits.drift:.2f} h {dog.limits.threshold:.2f} "
                 f"(≤ {dog.limits.false_alarms_per_hour:.2g} false alarms/h promised)")
    for kind in ("shifted", "carried"):
        kidnap_rows.append({**_kidnap_row("all", [t for t in trials if t.kind == kind]), "kind": kind})
    text = "\n\n".join([format_clean(clean_rows), format_kidnaps(kidnap_rows)])
    return text, {"clean": clean_rows, "kidnaps": kidnap_rows, "thresholds": limits,
                  "trials": [t.to_dict() for t in trials]}


def format_clean(rows: Sequence[dict[str, Any]]) -> str:
    """No kidnap: the false alarms over each whole log."""
    lines = ["| building | odd scans | log hours | clock | false alarms (lost) | per hour | false proposals "
             "| doubtful steps | score p99 | score max |", "|---|---:|---:|---|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        lines.append(f"| {r['building']} | {r['scans']} | {r['hours']:.2f} | {r['clock']} | {r['false_alarms']} | "
                     f"{r['false_alarms_per_hour']:.2f} | {r['false_proposals']} | {r['doubtful']} | "
                     f"{r['score_p99']:.1f} | {r['score_max']:.1f} |")
    return "\n".join(lines)


def format_kidnaps(rows: Sequence[dict[str, Any]]) -> str:
    """The kidnap trials: detection and recovery."""
    lines = ["| building | kind | kidnaps | detected | within 3 s | on the first scan | median delay s | "
             "median delay m | proposed | right (0.25 m, 3°) | wrong (trusted) | median time to propose s |",
             "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        lines.append(
            f"| {r['building']} | {r['kind']} | {r['kidnaps']} | {_pct(r['detected'], r['kidnaps'])} | "
            f"{_pct(r['within_3s'], r['detected'])} | {_pct(r['first_scan'], r['detected'])} | "
            f"{r['delay_s_median']:.1f} | {r['delay_m_median']:.1f} | {_pct(r['proposed'], r['detected'])} | "
            f"{_pct(r['right'], r['proposed'])} | {r['wrong']} | {r['propose_s_median']:.1f} |")
    return "\n".join(lines)
