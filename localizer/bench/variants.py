"""Bench variants: the real scans corrupted as real robots see them, and the verdicts scored.

For each shared log, the map is built from the even scans (as `core.bench_log` does) and
a seeded sample of odd scans is taken. Every picked scan is localized:

- ``clean``: as logged;
- ``clutter``: 30 % of its valid beams replaced by short random returns (people, boxes);
- ``fov90``: only the central 90° of its beams kept;
- ``mount_x`` / ``mount_yaw``: given with a lidar mount that misses 0.3 m forward / 5° of
  yaw (a forgotten mount). No scan can reveal a forgotten mount: the answer is the pose
  the given mount implies (the lidar's pose composed with the inverse of that mount),
  and that is what is scored; the base is then off by the mount, which docs/benchmark.md says;
- ``stationary``: three copies with fresh range noise (1 cm) and dropouts (3 %), as a
  robot standing still takes them; expected: not ``moved``, and right;
- ``moving``: three consecutive scans of the log over which the logged pose moved more
  than 0.3 m or 5°, their odometry removed (with it they are a drive, `globloc bench
  --drives`); expected: ``moved``;
- ``cross``: a scan from another building's log; expected: ``consistent: false``.

A case is *right* when its top-1 lies within 0.25 m and 3° of the truth, *flagged* when
the result is ambiguous, not consistent or moved, and *confidently wrong* when it is
neither right nor flagged (for ``cross`` and ``moving``, every unflagged answer is).
Picks whose clean scan is label noise (`core`) are left out of the rates.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from ..api import localize
from ..errors import LocalizerError
from ..geometry import Pose, compose, invert
from ..hypotheses import Hypotheses, angle_diff
from ..model import scan_points
from ..prepared import PreparedMap, prepare
from ..scans import LaserScan
from ..search import local_refine
from ..settings import Settings
from .core import LABEL_NOISE_M, LABEL_NOISE_YAW, SUCCESS_M, SUCCESS_YAW, building_name, log_scans_and_map

VARIANTS = ("clean", "clutter", "fov90", "mount_x", "mount_yaw", "stationary", "moving", "cross")
CLUTTER_SHARE = 0.3
FOV_KEPT = math.radians(90.0)
MOUNT_X_M = 0.3
MOUNT_YAW = math.radians(5.0)
STACK = 3
MOVING_M = 0.3
MOVING_YAW = math.radians(5.0)
STANDING_NOISE_M = 0.01
STANDING_DROPOUT = 0.03
#: The SLAM poses' own error assumed when the covariance is checked against them [m, rad].
LABEL_SIGMA = (0.02, 0.02, math.radians(0.2))
CHI2_3_95 = 7.814727903251178

#: Settings that reproduce the pipeline before the ray model, the verdicts and the stack
#: check (issue 8): J alone ranks, H⁻¹ is the covariance, only a runner-up flags.
BEFORE = {
    "rank_pool": 0,
    "stack_enabled": False,
    "calibration": "none",
    "max_sigma_xy": 1e9,
    "max_sigma_yaw": 1e9,
    "min_inliers": 0.0,
    "max_see_through": 1.0,
}


@dataclass
class VariantCase:
    """One localized case of one variant."""

    building: str
    variant: str
    index: int
    expect: str  # "pose", "moved" or "inconsistent"
    truth: Pose
    label_noise: bool
    right: bool
    top5: bool
    ambiguous: bool
    consistent: bool
    moved: bool
    reasons: list[str]
    search_s: float
    total_s: float
    error: tuple[float, float, float]
    covariance: list[list[float]] | None
    inliers: float
    see_through: float

    @property
    def flagged(self) -> bool:
        """Ambiguous, not consistent or moved."""
        return self.ambiguous or self.moved or not self.consistent

    @property
    def confidently_wrong(self) -> bool:
        """Neither right (where a pose is expected) nor flagged."""
        wrong = self.expect != "pose" or not self.right
        return wrong and not self.flagged

    @property
    def nees(self) -> float:
        """eᵀ(Σ + Σ_label)⁻¹e of the top-1 error, NaN without a covariance."""
        if self.covariance is None:
            return math.nan
        cov = np.asarray(self.covariance) + np.diag(np.square(LABEL_SIGMA))
        e = np.asarray(self.error)
        return float(e @ np.linalg.solve(cov, e))

    def to_dict(self) -> dict[str, Any]:
        """For ``--json``."""
        out = dict(vars(self))
        out.update(flagged=self.flagged, confidently_wrong=self.confidently_wrong, nees=self.nees)
        return out


@dataclass
class VariantBench:
    """Every case of every variant, per building."""

    cases: list[VariantCase] = field(default_factory=list)


def _score(
    building: str, variant: str, index: int, expect: str, truth: Pose, noise: bool, hyps: Hypotheses
) -> VariantCase:
    best = hyps.best
    err = (best.pose[0] - truth[0], best.pose[1] - truth[1], float(angle_diff(best.pose[2], truth[2])))

    def close(p: Pose) -> bool:
        return math.hypot(p[0] - truth[0], p[1] - truth[1]) <= SUCCESS_M and abs(
            float(angle_diff(p[2], truth[2]))) <= SUCCESS_YAW

    reasons = [r.code for r in hyps.ambiguity_reasons] + [r.code for r in hyps.consistency_reasons]
    if hyps.moved:
        reasons.append("moved")
    top5 = any(close(c.pose) for c in hyps.candidates[:5])
    return VariantCase(
        building, variant, index, expect, truth, noise, close(best.pose), top5,
        hyps.ambiguous, hyps.consistent, hyps.moved, reasons, hyps.timing.get("search_s", math.nan),
        hyps.timing.get("total_s", math.nan), err,
        None if best.covariance is None else np.asarray(best.covariance).tolist(), best.inlier_fraction,
        best.see_through,
    )


def _logged(scan: LaserScan) -> Pose:
    """The pose the log recorded with a scan (the bench reads only logs that have one)."""
    if scan.reference_pose is None:
        raise LocalizerError(f"{scan.source}: the bench needs a logged pose with every scan")
    return scan.reference_pose


def clutter(scan: LaserScan, rng: np.random.Generator) -> LaserScan:
    """30 % of the valid beams replaced by returns uniformly between 0.3 m and their range."""
    ranges = scan.ranges.copy()
    valid = np.flatnonzero(scan.valid & (scan.ranges > 0.35))
    pick = rng.choice(valid, size=int(round(CLUTTER_SHARE * len(valid))), replace=False)
    ranges[pick] = rng.uniform(0.3, ranges[pick])
    return replace(scan, ranges=ranges)


def narrow(scan: LaserScan) -> LaserScan:
    """Only the beams within ±45° of the lidar's x axis."""
    ranges = scan.ranges.copy()
    ranges[np.abs(angle_diff(scan.angles, 0.0)) > FOV_KEPT / 2] = np.inf
    return replace(scan, ranges=ranges)


def standing(scan: LaserScan, rng: np.random.Generator) -> list[LaserScan]:
    """``STACK`` copies of a scan with fresh range noise and dropouts: a robot standing still."""
    out = []
    for _ in range(STACK):
        r = scan.ranges + STANDING_NOISE_M * rng.standard_normal(len(scan.ranges))
        r[rng.random(len(r)) < STANDING_DROPOUT] = np.inf
        out.append(replace(scan, ranges=r))
    return out


def moving_windows(scans: Sequence[LaserScan]) -> list[int]:
    """Starts of ``STACK`` consecutive scans over which the logged pose moved enough."""
    starts = []
    for i in range(len(scans) - STACK + 1):
        first = scans[i].reference_pose
        assert first is not None
        for s in scans[i + 1 : i + STACK]:
            p = s.reference_pose
            assert p is not None
            if math.hypot(p[0] - first[0], p[1] - first[1]) > MOVING_M or abs(
                    float(angle_diff(p[2], first[2]))) > MOVING_YAW:
                starts.append(i)
                break
    return starts


@dataclass(frozen=True)
class _Site:
    """One building: its prepared map and its scans."""

    name: str
    prepared: PreparedMap
    scans: list[LaserScan]

    @property
    def odd(self) -> list[LaserScan]:
        return self.scans[1::2]


def _site(log: Path) -> _Site:
    scans, grid = log_scans_and_map(log)
    return _Site(building_name(log), prepare(grid), scans)


def _mount_variant(scan: LaserScan, offset: Pose) -> tuple[LaserScan, Pose]:
    """The scan with a mount that misses ``offset``, and the base pose that mount implies."""
    T_log = scan.T_base_lidar or (0.0, 0.0, 0.0)
    truth = scan.reference_pose
    assert truth is not None
    T_given = compose(T_log, invert(offset))
    lidar = compose(truth, T_log)
    return replace(scan, T_base_lidar=T_given), compose(lidar, invert(T_given))


def run_variants(
    logs: Sequence[Path],
    n_cases: int = 40,
    seed: int = 0,
    settings: Settings | None = None,
    variants: Sequence[str] = VARIANTS,
    before: bool = False,
    echo: Callable[[VariantCase], None] | None = None,
) -> tuple[VariantBench, VariantBench | None]:
    """Every variant on every log; with ``before``, each case also with `BEFORE` settings.

    Returns ``(after, before)`` benches (``before`` is None without it); both run the same
    cases, case by case, in the same process, so their times compare.
    """
    settings = settings or Settings()
    old = settings.replace(**BEFORE) if before else None
    sites = [_site(Path(log)) for log in logs]
    out, out_old = VariantBench(), (VariantBench() if before else None)
    rng_cross = np.random.default_rng(seed + 1)

    def run(site: _Site, variant: str, index: int, expect: str, truth: Pose, noise: bool,
            scans: list[LaserScan], mount: Pose | None) -> None:
        for bench, s in ((out, settings), (out_old, old)):
            if bench is None or s is None:
                continue
            hyps = localize(site.prepared, scans, s, T_base_lidar=mount, profile=None)
            case = _score(site.name, variant, index, expect, truth, noise, hyps)
            bench.cases.append(case)
            if echo is not None and bench is out:
                echo(case)

    for site in sites:
        rng = np.random.default_rng(seed)
        odd = site.odd
        picks = np.sort(rng.choice(len(odd), size=min(n_cases, len(odd)), replace=False))
        for i in picks:
            scan = odd[int(i)]
            index = 2 * int(i) + 1
            truth = scan.reference_pose
            assert truth is not None
            mount = scan.T_base_lidar
            pts = scan_points([scan], settings.model, mount).decimate(settings.search.fine_points)
            settled, _ = local_refine(site.prepared.field, pts, settings.model, truth)
            noise = not (math.hypot(settled[0] - truth[0], settled[1] - truth[1]) <= LABEL_NOISE_M
                         and abs(float(angle_diff(settled[2], truth[2]))) <= LABEL_NOISE_YAW)
            if "clean" in variants:
                run(site, "clean", index, "pose", truth, noise, [scan], mount)
            if "clutter" in variants:
                run(site, "clutter", index, "pose", truth, noise, [clutter(scan, rng)], mount)
            if "fov90" in variants:
                run(site, "fov90", index, "pose", truth, noise, [narrow(scan)], mount)
            for variant, offset in (("mount_x", (MOUNT_X_M, 0.0, 0.0)), ("mount_yaw", (0.0, 0.0, MOUNT_YAW))):
                if variant in variants:
                    wrong, implied = _mount_variant(scan, offset)
                    run(site, variant, index, "pose", implied, noise, [wrong], wrong.T_base_lidar)
            if "stationary" in variants:
                run(site, "stationary", index, "pose", truth, noise, standing(scan, rng), mount)
        if "moving" in variants:
            starts = moving_windows(site.scans)
            for s in rng.choice(starts, size=min(n_cases, len(starts)), replace=False):
                # without their odometry (with it they would be a drive, `localizer.drive`)
                stack = [replace(x, odom_pose=None, odom_source="") for x in site.scans[int(s) : int(s) + STACK]]
                first = stack[0].reference_pose
                assert first is not None
                run(site, "moving", int(s), "moved", first, False, stack, stack[0].T_base_lidar)
        if "cross" in variants:
            others = [o for o in sites if o is not site]
            for k in range(n_cases if others else 0):
                other = others[k % len(others)]
                scan = other.odd[int(rng_cross.integers(len(other.odd)))]
                truth = scan.reference_pose or (0.0, 0.0, 0.0)
                run(site, "cross", k, "inconsistent", truth, False, [scan], scan.T_base_lidar)
    return out, out_old


def variant_rows(bench: VariantBench) -> list[dict[str, Any]]:
    """One row per building and variant: rates over cases that are not label noise."""
    rows = []
    keys = sorted({(c.building, c.variant) for c in bench.cases}, key=lambda k: (k[0], VARIANTS.index(k[1])))
    for building, variant in keys:
        cases = [c for c in bench.cases if c.building == building and c.variant == variant and not c.label_noise]
        n = max(len(cases), 1)
        right = [c for c in cases if c.expect == "pose" and c.right]
        nees = [c.nees for c in right if math.isfinite(c.nees)]
        rows.append({
            "building": building,
            "variant": variant,
            "cases": len(cases),
            "top1": sum(c.right for c in cases) / n if cases and cases[0].expect == "pose" else math.nan,
            "top5": sum(c.top5 for c in cases) / n if cases and cases[0].expect == "pose" else math.nan,
            "confidently_wrong": sum(c.confidently_wrong for c in cases),
            "right_flagged": sum(c.flagged for c in right) / len(right) if right else math.nan,
            "flagged": sum(c.flagged for c in cases) / n,
            "moved": sum(c.moved for c in cases) / n,
            "inconsistent": sum(not c.consistent for c in cases) / n,
            "nees_median": float(np.median(nees)) if nees else math.nan,
            "in95": float(np.mean([v <= CHI2_3_95 for v in nees])) if nees else math.nan,
            "median_s": float(np.median([c.search_s for c in cases])) if cases else math.nan,
        })
    return rows


def format_variants(rows: list[dict[str, Any]]) -> str:
    """A Markdown table of `variant_rows`."""
    head = (
        "| building | variant | cases | top-1 | top-5 | confidently wrong | right but flagged | flagged "
        "| moved | not consistent | NEES median | in 95 % | median search s |\n"
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"
    )

    def pct(v: float) -> str:
        return "-" if math.isnan(v) else f"{v:.0%}"

    lines = [head]
    for r in rows:
        nees = "-" if math.isnan(r["nees_median"]) else f"{r['nees_median']:.2f}"
        lines.append(
            f"| {r['building']} | {r['variant']} | {r['cases']} | {pct(r['top1'])} | {pct(r['top5'])} | "
            f"{r['confidently_wrong']} | {pct(r['right_flagged'])} | {pct(r['flagged'])} | {pct(r['moved'])} | "
            f"{pct(r['inconsistent'])} | {nees} | {pct(r['in95'])} | {r['median_s']:.3f} |"
        )
    return "\n".join(lines)


def echo_case(case: VariantCase) -> None:
    """One line per case, as the bench runs."""
    mark = "label-noise" if case.label_noise else (
        "WRONG!" if case.confidently_wrong else ("ok" if (case.right or case.expect != "pose") else "flagged"))
    print(f"  {case.building:13s} {case.variant:10s} {case.index:5d}: {mark:11s} "
          f"{','.join(case.reasons) or '-':40s} {case.search_s:.2f}s", flush=True)


def timed(fn: Callable[[], Any]) -> tuple[Any, float]:
    """``(fn(), seconds)``."""
    t0 = time.perf_counter()
    return fn(), time.perf_counter() - t0
