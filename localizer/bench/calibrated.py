"""``globloc bench --calibrated``: the verdicts before and after each map's own calibration.

For each log, the map is built from the even scans (as `globloc bench` does) and
calibrated from the same even scans (the ones that built it, as a user has them); the
odd scans are the queries, never seen by the calibration. Each query is searched once;
"before" is the answer with the global defaults, "after" the same answer re-judged with
the map's profile (`localizer.calibrate.rescore`: the search does not read the profile,
so top-1 is the same by construction). Cross-building pairs are scans of one log against
another log's map; they should come out ``consistent: false``.

Per building: top-1, right answers flagged, confidently wrong, cross pairs flagged, the
share of the right answers' errors inside the 95% ellipsoid, and a pooled reliability
table (p1 in bins against the share right). The constants still global, the margin
(`localizer.profile.MARGIN`) and the p1 floor (`localizer.profile.MIN_P1`), are also
chosen leave-one-building-out: for each building, the value that the other buildings
pick, scored on it.

Held-out drives: spans of 2-5 m of consecutive odd scans (`localizer.bench.drives`),
localized as a drive with the log's odometry and with it perturbed (2 % scale, 1°/m),
before and after the profile: right, right but flagged not consistent (the map's own
noise), confidently wrong.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..api import localize
from ..calibrate import CHI2_3_95, DEFAULT_GLOBAL, LABEL_SIGMA, calibrate_map, rescore
from ..drive import DriveError
from ..hypotheses import Hypotheses, angle_diff
from ..model import scan_points
from ..prepared import PreparedMap, prepare
from ..profile import MARGIN, MIN_P1, MapProfile
from ..scans import LaserScan
from ..search import local_refine
from ..settings import Settings
from .core import LABEL_NOISE_M, LABEL_NOISE_YAW, _close, building_name, log_scans_and_map
from .drives import NOISE, _spans, perturb_odometry

#: p1 bins of the reliability table.
BINS = (0.0, 0.5, 0.8, 0.9, 0.95, 0.99, 1.0000001)
#: Margins the leave-one-building-out check chooses from.
MARGINS = (2.0, 2.4, 2.6, 2.8, 3.0, 3.2, 3.5, 4.0)
#: p1 floors the leave-one-building-out check chooses from.
MIN_P1S = (0.5, 0.8, 0.9, 0.95, 0.99)
#: The most right answers a margin may flag (the issue's target).
MAX_RIGHT_FLAGGED = 0.04


@dataclass
class Query:
    """One searched query: the answer without a profile, and what it should be."""

    building: str
    kind: str  # "own" (an odd scan of the map's log) or "cross" (another log's scan)
    index: int
    truth: tuple[float, float, float]
    label_noise: bool
    hyps: Hypotheses
    scan_from: str = ""  # the log a cross pair's scan came from

    def to_dict(self, before: Hypotheses, after: Hypotheses) -> dict[str, Any]:
        """For ``--json``: what the query is, its best pose's measures, and both judgements."""
        best = before.best
        cov = after.best.covariance
        return {
            "building": self.building, "kind": self.kind, "scan_from": self.scan_from or self.building,
            "index": self.index, "label_noise": self.label_noise,
            "right": self.right(before), "misfit": best.misfit, "inliers": best.inlier_fraction,
            "see_through": best.see_through, "beams": best.beams, "n_points": before.n_points,
            "p1_before": best.probability, "p1_after": after.best.probability,
            "sigma_xy": None if cov is None else math.sqrt(float(np.linalg.eigvalsh(np.asarray(cov)[:2, :2])[-1])),
            "nees_before": _nees(self, before), "nees_after": _nees(self, after),
            "reasons_before": [r.code for r in (*before.ambiguity_reasons, *before.consistency_reasons)],
            "reasons_after": [r.code for r in (*after.ambiguity_reasons, *after.consistency_reasons)],
        }

    def right(self, h: Hypotheses) -> bool:
        """Whether ``h``'s best pose is this query's true pose (a cross pair never is)."""
        return self.kind == "own" and _close(h.best.pose, self.truth)


def _place(name: str) -> str:
    """The building a log was taken in (``csail`` for both CSAIL logs)."""
    return name.split("-")[0]


def _flagged(h: Hypotheses) -> bool:
    return h.ambiguous or h.moved or not h.consistent


def _nees(q: Query, h: Hypotheses) -> float:
    best = h.best
    if best.covariance is None:
        return math.nan
    e = np.array([best.pose[0] - q.truth[0], best.pose[1] - q.truth[1], float(angle_diff(best.pose[2], q.truth[2]))])
    return float(e @ np.linalg.solve(np.asarray(best.covariance) + np.diag(np.square(LABEL_SIGMA)), e))


def score(queries: Sequence[Query], judged: Sequence[Hypotheses]) -> dict[str, Any]:
    """The row of a set of queries, each with its judged answer."""
    own = [(q, h) for q, h in zip(queries, judged, strict=True) if q.kind == "own" and not q.label_noise]
    cross = [(q, h) for q, h in zip(queries, judged, strict=True) if q.kind == "cross"]
    right = [(q, h) for q, h in own if q.right(h)]
    nees = [_nees(q, h) for q, h in right]
    nees = [v for v in nees if math.isfinite(v)]
    return {
        "cases": len(own),
        "top1": len(right),
        "right_flagged": sum(_flagged(h) for _, h in right),
        "confidently_wrong": sum(not q.right(h) and not _flagged(h) for q, h in own)
        + sum(not _flagged(h) for _, h in cross),
        "cross": len(cross),
        "cross_inconsistent": sum(not h.consistent for _, h in cross),
        "cross_flagged": sum(_flagged(h) for _, h in cross),
        "in95": float(np.mean([v <= CHI2_3_95 for v in nees])) if nees else math.nan,
        "n_nees": len(nees),
        "unflagged_p95": sum(h.best.probability >= 0.95 and not _flagged(h) for _, h in own),
        "unflagged_p95_right": sum(h.best.probability >= 0.95 and not _flagged(h) and q.right(h) for q, h in own),
    }


def reliability(queries: Sequence[Query], judged: Sequence[Hypotheses]) -> list[dict[str, Any]]:
    """p1 in `BINS` against the share right, over the own queries (label noise left out)."""
    pairs = [(q, h) for q, h in zip(queries, judged, strict=True) if q.kind == "own" and not q.label_noise]
    rows = []
    for lo, hi in itertools.pairwise(BINS):
        inside = [(q, h) for q, h in pairs if lo <= h.best.probability < hi]
        rows.append({"p1": f"{lo:.2f}-{min(hi, 1.0):.2f}", "n": len(inside),
                     "right": sum(q.right(h) for q, h in inside),
                     "mean_p1": float(np.mean([h.best.probability for _, h in inside])) if inside else math.nan})
    return rows


@dataclass
class DriveQuery:
    """One held-out drive (``way``: ``drive`` with the log's odometry, ``noisy`` perturbed)."""

    building: str
    way: str
    first_index: int
    truth: tuple[float, float, float]
    hyps: Hypotheses | None  # None: refused

    def outcome(self, h: Hypotheses | None) -> str:
        """``right``, ``right-noise`` (flagged not consistent), ``right-flagged``, ``wrong`` (trusted),
        ``wrong-flagged`` or ``refused``.
        """
        if h is None:
            return "refused"
        if _close(h.best.pose, self.truth):
            return "right" if h.trusted else ("right-noise" if not h.consistent else "right-flagged")
        return "wrong" if h.trusted else "wrong-flagged"


def drive_queries(site: Site, n_drives: int, rng: np.random.Generator, settings: Settings) -> list[DriveQuery]:
    """``n_drives`` spans of the site's odd scans, each as a drive and with perturbed odometry."""
    odd = site.scans[1::2]
    out = []
    for first, last, _ in _spans(odd, n_drives, rng):
        span = odd[first:last + 1]
        truth = span[-1].reference_pose
        assert truth is not None
        for way, these in (("drive", span), ("noisy", perturb_odometry(span, *NOISE))):
            try:
                hyps: Hypotheses | None = localize(site.prepared, these, settings, T_base_lidar=these[-1].T_base_lidar,
                                                   profile=None)
            except DriveError:
                hyps = None
            out.append(DriveQuery(site.name, way, 2 * first + 1, truth, hyps))
    return out


def drive_rows(drives: Sequence[DriveQuery], profiles: dict[str, MapProfile],
               settings: Settings) -> list[dict[str, Any]]:
    """Per building (and all), before and after: the drives' outcomes counted."""
    rows = []
    for name in [*dict.fromkeys(d.building for d in drives), "all"]:
        mine = [d for d in drives if name in ("all", d.building)]
        for label in ("before", "after"):
            counts = {"drives": len(mine), "right": 0, "right-noise": 0, "right-flagged": 0, "wrong": 0,
                      "wrong-flagged": 0, "refused": 0}
            for d in mine:
                h = d.hyps if label == "before" or d.hyps is None else rescore(d.hyps, profiles[d.building], settings)
                counts[d.outcome(h)] += 1
            rows.append({"building": name, "when": label, **counts})
    return rows


def format_drive_rows(rows: Sequence[dict[str, Any]]) -> str:
    """The held-out drives' table."""
    lines = ["| building | when | drives | right | right, flagged not consistent | right, flagged otherwise "
             "| confidently wrong | wrong, flagged | refused |", "|---|---|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        lines.append(f"| {r['building']} | {r['when']} | {r['drives']} | {r['right']} | {r['right-noise']} | "
                     f"{r['right-flagged']} | {r['wrong']} | {r['wrong-flagged']} | {r['refused']} |")
    return "\n".join(lines)


@dataclass
class Site:
    """One building: its map, its profile, its queries."""

    name: str
    prepared: PreparedMap
    scans: list[LaserScan]
    profile: MapProfile


def run_calibrated(
    logs: Sequence[Path], n_cases: int = 20, n_cross: int = 10, seed: int = 0, settings: Settings | None = None,
    n_calibrate: int = 200, echo: Callable[[str], object] | None = print, n_drives: int = 0,
) -> tuple[str, dict[str, Any]]:
    """The before/after tables of every log (see the module docstring)."""
    settings = settings or Settings()
    sites: list[Site] = []
    for log in logs:
        scans, grid = log_scans_and_map(Path(log))
        prepared = prepare(grid)
        name = building_name(Path(log))
        if any(o.name == name for o in sites):  # the two CSAIL logs
            name = f"{name}-{Path(log).parent.name.split('_')[1] if '_' in Path(log).parent.name else len(sites)}"
        profile = calibrate_map(prepared, scans[0::2], settings, source=f"{name} even scans", n_scans=n_calibrate,
                                n_global=min(DEFAULT_GLOBAL, n_calibrate // 6))
        sites.append(Site(name, prepared, scans, profile))
        if echo:
            echo(f"{name}:\n  " + profile.summary().replace("\n", "\n  "))
    rng = np.random.default_rng(seed)
    queries: list[Query] = []
    for site in sites:
        odd = site.scans[1::2]
        for i in np.sort(rng.choice(len(odd), size=min(n_cases, len(odd)), replace=False)):
            scan = odd[int(i)]
            truth = scan.reference_pose
            assert truth is not None
            pts = scan_points([scan], settings.model, scan.T_base_lidar).decimate(settings.search.fine_points)
            settled, _ = local_refine(site.prepared.field, pts, settings.model, truth)
            noise = not _close(settled, truth, LABEL_NOISE_M, LABEL_NOISE_YAW)
            hyps = localize(site.prepared, [scan], settings, T_base_lidar=scan.T_base_lidar, profile=None)
            queries.append(Query(site.name, "own", 2 * int(i) + 1, truth, noise, hyps))
        others = [o for o in sites if _place(o.name) != _place(site.name)]  # the two CSAIL logs: one building
        for k in range(n_cross if others else 0):
            other = others[k % len(others)]
            scan = other.scans[1::2][int(rng.integers(len(other.scans) // 2))]
            hyps = localize(site.prepared, [scan], settings, T_base_lidar=scan.T_base_lidar, profile=None)
            queries.append(Query(site.name, "cross", k, (0.0, 0.0, 0.0), False, hyps, other.name))
    drives = [d for site in sites for d in drive_queries(site, n_drives, rng, settings)] if n_drives else []
    profiles = {s.name: s.profile for s in sites}
    before = [q.hyps for q in queries]
    after = [rescore(q.hyps, profiles[q.building], settings) for q in queries]
    rows = []
    for site in sites:
        mine = [k for k, q in enumerate(queries) if q.building == site.name]
        for label, judged in (("before", before), ("after", after)):
            row = score([queries[k] for k in mine], [judged[k] for k in mine])
            rows.append({"building": site.name, "when": label, **row})
    for label, judged in (("before", before), ("after", after)):
        rows.append({"building": "all", "when": label, **score(queries, judged)})
    tables = {"before": reliability(queries, before), "after": reliability(queries, after)}
    lobo = leave_one_out(sites, queries, settings)
    lobo_p1 = leave_one_out_p1(sites, queries, settings)
    parts = [format_rows(rows), "reliability (p1 bins, own queries):\n" + format_reliability(tables),
             "leave-one-building-out margin:\n" + format_lobo(lobo),
             "leave-one-building-out p1 floor:\n" + format_lobo(lobo_p1, "min_p1")]
    d_rows = drive_rows(drives, profiles, settings)
    if drives:
        parts.append("held-out drives (log odometry and perturbed):\n" + format_drive_rows(d_rows))
    text = "\n\n".join(parts)
    doc = {"rows": rows, "reliability": tables, "lobo": lobo, "lobo_p1": lobo_p1, "drives": d_rows,
           "profiles": {s.name: s.profile.to_dict() for s in sites},
           "queries": [q.to_dict(b, a) for q, b, a in zip(queries, before, after, strict=True)]}
    return text, doc


def _with_margin(queries: Sequence[Query], profiles: dict[str, MapProfile], margin: float,
                 settings: Settings, min_p1: float = MIN_P1) -> list[Hypotheses]:
    return [rescore(q.hyps, dataclasses.replace(profiles[q.building], margin=margin, min_p1=min_p1), settings)
            for q in queries]


def _leave_one_out(
    sites: Sequence[Site], queries: Sequence[Query], name: str, options: Sequence[float],
    judged: dict[float, list[Hypotheses]], gain: Callable[[dict[str, Any]], float],
) -> list[dict[str, Any]]:
    """For each building, the option the others choose, scored on it: the most ``gain`` of a
    score row with at most `MAX_RIGHT_FLAGGED` right answers flagged, then the fewest flagged.
    """
    out = []
    for site in sites:
        rest = [k for k, q in enumerate(queries) if q.building != site.name]
        mine = [k for k, q in enumerate(queries) if q.building == site.name]

        def rank(option: float, rest: list[int] = rest) -> tuple[bool, float, float]:
            r = score([queries[k] for k in rest], [judged[option][k] for k in rest])
            share = r["right_flagged"] / max(r["top1"], 1)
            return (share <= MAX_RIGHT_FLAGGED, gain(r), -share)

        chosen = max(options, key=rank)
        r = score([queries[k] for k in mine], [judged[chosen][k] for k in mine])
        out.append({"building": site.name, name: chosen, **r})
    return out


def leave_one_out(sites: Sequence[Site], queries: Sequence[Query], settings: Settings) -> list[dict[str, Any]]:
    """The margin each building gets from the others: the most cross pairs `consistent: false`."""
    profiles = {s.name: s.profile for s in sites}
    judged = {m: _with_margin(queries, profiles, m, settings) for m in MARGINS}
    return _leave_one_out(sites, queries, "margin", MARGINS, judged,
                          lambda r: r["cross_inconsistent"] / max(r["cross"], 1))


def leave_one_out_p1(sites: Sequence[Site], queries: Sequence[Query], settings: Settings) -> list[dict[str, Any]]:
    """The p1 floor each building gets from the others: the fewest confidently wrong."""
    profiles = {s.name: s.profile for s in sites}
    judged = {p: _with_margin(queries, profiles, MARGIN, settings, p) for p in MIN_P1S}
    return _leave_one_out(sites, queries, "min_p1", MIN_P1S, judged, lambda r: -r["confidently_wrong"])


def _pct(n: float, d: float) -> str:
    return "-" if not d else f"{n}/{d} ({n / d:.0%})"


def format_rows(rows: Sequence[dict[str, Any]]) -> str:
    """The before/after table."""
    lines = ["| building | when | top-1 | right flagged | confidently wrong | cross consistent:false | "
             "cross flagged | in 95% ellipsoid | unflagged p1>=0.95 right |",
             "|---|---|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        in95 = "-" if math.isnan(r["in95"]) else f"{r['in95']:.0%} of {r['n_nees']}"
        lines.append(
            f"| {r['building']} | {r['when']} | {_pct(r['top1'], r['cases'])} | {_pct(r['right_flagged'], r['top1'])} "
            f"| {r['confidently_wrong']} | {_pct(r['cross_inconsistent'], r['cross'])} | "
            f"{_pct(r['cross_flagged'], r['cross'])} | {in95} | "
            f"{_pct(r['unflagged_p95_right'], r['unflagged_p95'])} |")
    return "\n".join(lines)


def format_reliability(tables: dict[str, list[dict[str, Any]]]) -> str:
    """The reliability tables side by side."""
    lines = ["| p1 | before n | before right | after n | after right | after mean p1 |",
             "|---|---:|---:|---:|---:|---:|"]
    for b, a in zip(tables["before"], tables["after"], strict=True):
        mean = "-" if math.isnan(a["mean_p1"]) else f"{a['mean_p1']:.3f}"
        lines.append(f"| {b['p1']} | {b['n']} | {_pct(b['right'], b['n'])} | {a['n']} | {_pct(a['right'], a['n'])} "
                     f"| {mean} |")
    return "\n".join(lines)


def format_lobo(rows: Sequence[dict[str, Any]], name: str = "margin") -> str:
    """A leave-one-building-out table: of the margin, or (``name="min_p1"``) of the p1 floor."""
    chosen, last = ("margin", "cross consistent:false") if name == "margin" else ("p1 floor", "confidently wrong")
    lines = [f"| held-out building | {chosen} chosen by the others | right flagged | {last} |", "|---|---:|---:|---:|"]
    for r in rows:
        tail = _pct(r["cross_inconsistent"], r["cross"]) if name == "margin" else r["confidently_wrong"]
        lines.append(f"| {r['building']} | {r[name]:g} | {_pct(r['right_flagged'], r['top1'])} | {tail} |")
    return "\n".join(lines)
