"""``globloc bench --drives``: one scan against a short drive, on the shared logs.

For each log the map is built from the even scans (as in `localizer.bench.core`); a span
is a run of consecutive **odd** scans (none of them in the map) along which the logged
pose travels 2-5 m. Each span is localized four ways on the same prepared map:

* ``first``: its first scan alone (the scan that may be ambiguous);
* ``single``: its last scan alone (the single-scan answer to the same question);
* ``drive``: the whole span as a drive, with the log's odometry;
* ``noisy``: the drive with the odometry given a scale error and a heading drift
  (`perturb_odometry`, 2 % and 1°/m by default);
* ``drift``: the drive with odometry far beyond the limits (15 % and 6°/m), which must be
  refused or right, never confidently wrong.

Success is the last scan's logged pose within 0.25 m and 3°.
"""

from __future__ import annotations

import dataclasses
import math
import statistics
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..api import localize
from ..drive import DriveError
from ..geometry import Pose, compose, wrap_angle
from ..hypotheses import Hypotheses
from ..maps import load_map, save_map
from ..prepared import PreparedMap, prepare
from ..scans import LaserScan
from ..settings import Settings
from .core import _close, building_name, log_scans_and_map

SPAN_M = (2.0, 5.0)
NOISE = (0.02, math.radians(1.0))
DRIFT = (0.15, math.radians(6.0))


def perturb_odometry(scans: Sequence[LaserScan], scale: float, drift_per_m: float) -> list[LaserScan]:
    """``scans`` with odometry re-integrated from its steps, each step's length scaled by
    ``1 + scale`` and the heading drifting by ``drift_per_m`` per metre driven.
    """
    out: list[LaserScan] = []
    pose: Pose | None = None
    prev: Pose | None = None
    for scan in scans:
        odom = scan.odom_pose
        if odom is None:
            raise DriveError(f"{scan.source}: no odometry to perturb")
        if pose is None or prev is None:
            pose = odom
        else:
            c, s = math.cos(prev[2]), math.sin(prev[2])
            dx, dy = odom[0] - prev[0], odom[1] - prev[1]
            step: Pose = (c * dx + s * dy, -s * dx + c * dy, wrap_angle(odom[2] - prev[2]))
            length = math.hypot(step[0], step[1])
            step = (step[0] * (1 + scale), step[1] * (1 + scale), step[2] + drift_per_m * length)
            pose = compose(pose, step)
        prev = odom
        out.append(dataclasses.replace(scan, odom_pose=(pose[0], pose[1], wrap_angle(pose[2]))))
    return out


@dataclass
class SpanResult:
    """One span: the outcome of each way of localizing it (see the module)."""

    first_index: int
    scans: int
    distance_m: float
    outcome: dict[str, str] = field(default_factory=dict)
    search_s: dict[str, float] = field(default_factory=dict)
    total_s: dict[str, float] = field(default_factory=dict)


def _outcome(hyps: Hypotheses | None, truth: Pose) -> str:
    """``right``, ``right-flagged``, ``wrong-flagged``, ``wrong`` (confidently) or ``refused``."""
    if hyps is None:
        return "refused"
    right = _close(hyps.best.pose, truth)
    return ("right" if right else "wrong") + ("" if hyps.trusted else "-flagged")


def _spans(odd: Sequence[LaserScan], n: int, rng: np.random.Generator) -> list[tuple[int, int, float]]:
    """``n`` spans ``(first, last, metres)`` of consecutive scans over 2-5 m of logged path."""
    xy = np.array([s.reference_pose[:2] for s in odd])  # type: ignore[index]
    path = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(xy, axis=0).T))])
    spans: list[tuple[int, int, float]] = []
    for _ in range(50 * n):
        if len(spans) == n:
            break
        last = int(rng.integers(1, len(odd)))
        want = rng.uniform(*SPAN_M)
        first = int(np.searchsorted(path, path[last] - want, side="right")) - 1
        if first < 0:
            continue
        metres = float(path[last] - path[first])
        if SPAN_M[0] <= metres <= SPAN_M[1] and last - first >= 1:
            spans.append((first, last, metres))
    return spans


def _run(
    prepared: PreparedMap, scans: Sequence[LaserScan], settings: Settings
) -> tuple[Hypotheses | None, float, float]:
    """The result (``None``: refused), the search's seconds and the whole call's."""
    t0 = time.perf_counter()
    try:
        hyps = localize(prepared, scans, settings, T_base_lidar=scans[-1].T_base_lidar, profile=None)
    except DriveError:
        return None, math.nan, time.perf_counter() - t0
    return hyps, hyps.timing["search_s"], time.perf_counter() - t0


def bench_drives(
    log_path: Path, out_dir: Path, n_spans: int = 40, seed: int = 0, settings: Settings | None = None,
    echo: Callable[[str], object] | None = print, progress: Callable[[int], object] | None = None,
) -> tuple[dict[str, Any], list[SpanResult]]:
    """The drive bench of one log: its row and every span."""
    settings = settings or Settings()
    scans, grid = log_scans_and_map(log_path)
    name = building_name(log_path)
    grid = load_map(save_map(grid, out_dir / f"{name}.yaml"))
    prepared = prepare(grid)
    odd = scans[1::2]
    rng = np.random.default_rng(seed)
    results = []
    for first, last, metres in _spans(odd, n_spans, rng):
        span = odd[first:last + 1]
        truth: Pose = span[-1].reference_pose  # type: ignore[assignment]
        res = SpanResult(2 * first + 1, len(span), metres)
        runs = {"first": [span[0]], "single": [span[-1]], "drive": span,
                "noisy": perturb_odometry(span, *NOISE), "drift": perturb_odometry(span, *DRIFT)}
        for way, these in runs.items():
            hyps, res.search_s[way], res.total_s[way] = _run(prepared, these, settings)
            res.outcome[way] = _outcome(hyps, span[0].reference_pose if way == "first" else truth)  # type: ignore[arg-type]
        results.append(res)
        if echo is not None:
            echo(f"  {name} span {res.first_index:5d} ({res.scans} scans, {metres:.1f} m): "
                 + ", ".join(f"{k} {v}" for k, v in res.outcome.items()))
        if progress is not None:
            progress(1)
    return drive_row(name, results), results


def drive_row(name: str, spans: Sequence[SpanResult]) -> dict[str, Any]:
    """The table row of one building."""
    n = len(spans)

    def share(way: str, good: Callable[[str], bool]) -> float:
        return sum(good(s.outcome[way]) for s in spans) / max(n, 1)

    hard = [s for s in spans if s.outcome["first"] != "right"]
    fixed = sum(s.outcome["drive"] == "right" for s in hard)

    def median(way: str, key: str = "search_s") -> float:
        values = [getattr(s, key)[way] for s in spans if not math.isnan(getattr(s, key)[way])]
        return statistics.median(values) if values else math.nan

    return {
        "building": name,
        "spans": n,
        "single_top1": share("single", lambda o: o.startswith("right")),
        "drive_top1": share("drive", lambda o: o.startswith("right")),
        "noisy_top1": share("noisy", lambda o: o.startswith("right")),
        "first_hard": len(hard),
        "hard_fixed": fixed,
        "drive_confidently_wrong": sum(s.outcome["drive"] == "wrong" for s in spans),
        "drift_refused": sum(s.outcome["drift"] == "refused" for s in spans),
        "drift_confidently_wrong": sum(s.outcome["drift"] == "wrong" for s in spans),
        "single_search_s": median("single"),
        "drive_search_s": median("drive"),
        "ratio": median("drive") / median("single") if spans else math.nan,
        "single_total_s": median("single", "total_s"),
        "drive_total_s": median("drive", "total_s"),
        "total_ratio": median("drive", "total_s") / median("single", "total_s") if spans else math.nan,
    }


def format_drive_table(rows: Sequence[dict[str, Any]]) -> str:
    """The drive bench as a Markdown table."""
    head = ("| building | spans | single top-1 | drive top-1 | noisy odom top-1 | first scan hard → fixed "
            "| drive conf. wrong | big drift refused / conf. wrong | search s single / drive (ratio) "
            "| whole call s single / drive (ratio) |")
    lines = [head, "|" + "---|" * 10]
    for r in rows:
        lines.append(
            f"| {r['building']} | {r['spans']} | {100 * r['single_top1']:.1f}% | {100 * r['drive_top1']:.1f}% "
            f"| {100 * r['noisy_top1']:.1f}% | {r['first_hard']} → {r['hard_fixed']} | {r['drive_confidently_wrong']} "
            f"| {r['drift_refused']} / {r['drift_confidently_wrong']} "
            f"| {r['single_search_s']:.3f} / {r['drive_search_s']:.3f} ({r['ratio']:.2f}×) "
            f"| {r['single_total_s']:.3f} / {r['drive_total_s']:.3f} ({r['total_ratio']:.2f}×) |"
        )
    return "\n".join(lines)


def run_drive_bench(
    logs: Sequence[Path], out_dir: Path, n_spans: int = 40, seed: int = 0, settings: Settings | None = None,
) -> tuple[str, dict[str, Any]]:
    """Every log's drive bench: the table as text, and the document for ``--json``."""
    from tqdm import tqdm  # type: ignore[import-untyped]

    t0 = time.perf_counter()
    rows, cases = [], {}
    with tqdm(total=n_spans * len(logs), unit="span", desc="bench", leave=False, disable=None) as bar:
        for log in logs:
            row, spans = bench_drives(Path(log), out_dir, n_spans, seed, settings, progress=bar.update)
            rows.append(row)
            cases[row["building"]] = [dataclasses.asdict(s) for s in spans]
    total = time.perf_counter() - t0
    text = format_drive_table(rows) + f"\n\n(total bench time {total:.1f} s)"
    return text, {"rows": rows, "cases": cases, "total_s": total}


__all__ = ["bench_drives", "format_drive_table", "perturb_odometry", "run_drive_bench"]
