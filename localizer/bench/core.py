"""`globloc bench`: success rates and timings on real logs with corrected poses.

For each log, the map is built from the even-index scans at their logged poses and saved
as map_server YAML+PGM; then a seeded random sample of odd-index scans is written out as
``ros2 topic echo`` YAML and localized through the same calls as ``globloc localize``.

Shared maps without logs (``--sim-map``) get scans ray-cast at random free poses
(`simulate`: noise, missing returns, unmapped obstacles). ``--compare`` runs every case
with both search methods and reports their times, EDT lookups and whether they agree;
``--exhaustive N`` also scores every leaf (cell centre x heading) of a 3 m box around
the truth for the first N cases of each map, and runs the branch and bound on the same
box: its best leaf must be the exact minimum. The whole-map exhaustive time is then
estimated from the box's time per lookup (scoring the whole map takes minutes a case).
"""

from __future__ import annotations

import dataclasses
import math
import tempfile
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .._types import FloatArray
from ..api import localize
from ..errors import LocalizerError
from ..hypotheses import Hypotheses, angle_diff
from ..mapping import build_map
from ..maps import OccupancyMap, load_map, save_map
from ..model import scan_points
from ..prepared import PreparedMap, prepare
from ..scans import LaserScan, read_scans, to_echo_yaml
from ..search import branch_and_bound, exhaustive_leaves, local_refine
from ..settings import Settings
from ..simulate import random_free_poses, simulate_scan

SUCCESS_M = 0.25
SUCCESS_YAW = math.radians(3.0)
LABEL_NOISE_M = 0.2
LABEL_NOISE_YAW = math.radians(2.5)
EXHAUSTIVE_BOX_M = 3.0  # side of the box around the truth that --exhaustive scores leaf by leaf


@dataclass
class CaseResult:
    """One localized scan."""

    index: int
    truth: tuple[float, float, float]
    label_noise: bool
    top1: bool
    top5: bool
    ambiguous: bool
    timing: dict[str, float]
    best: tuple[float, float, float]
    compare: dict[str, float] | None = None


@dataclass
class BuildingResult:
    """All cases of one log, and where its map was saved."""

    name: str
    map_path: Path
    edt_s: float = 0.0
    map_shape: tuple[int, int] = (0, 0)
    cases: list[CaseResult] = field(default_factory=list)

    def row(self) -> dict[str, Any]:
        """The table row: success over cases that are not label noise, and time stats."""
        clean = [c for c in self.cases if not c.label_noise]
        total = np.array([c.timing["total_s"] for c in self.cases]) if self.cases else np.zeros(1)
        stage = {
            k: float(np.median([c.timing.get(k, 0.0) for c in self.cases])) if self.cases else 0.0
            for k in ("coarse_s", "refine_s", "covariance_s", "search_s")
        }
        n = max(len(clean), 1)
        return {
            "building": self.name,
            "map": f"{self.map_shape[1]}×{self.map_shape[0]}",
            "edt_s": self.edt_s,
            "cases": len(self.cases),
            "label_noise": len(self.cases) - len(clean),
            "top1": sum(c.top1 for c in clean) / n,
            "top5": sum(c.top5 for c in clean) / n,
            "ambiguous": sum(c.ambiguous for c in self.cases),
            "median_s": float(np.median(total)),
            "p90_s": float(np.percentile(total, 90)),
            **stage,
        }


def _close(
    a: Sequence[float] | FloatArray, b: Sequence[float] | FloatArray, tol_m: float = SUCCESS_M,
    tol_yaw: float = SUCCESS_YAW,
) -> bool:
    """Whether two poses agree within ``tol_m`` metres and ``tol_yaw`` radians."""
    return (
        math.hypot(a[0] - b[0], a[1] - b[1]) <= tol_m
        and abs(float(angle_diff(a[2], b[2]))) <= tol_yaw
    )


def building_name(log_path: Path) -> str:
    """``intel`` from ``intel-corrected.log.gz``."""
    name = log_path.name
    for suffix in (".gz", ".log", "-corrected"):
        name = name.removesuffix(suffix)
    return name


def log_scans_and_map(log_path: Path) -> tuple[list[LaserScan], OccupancyMap]:
    """A log's scans, and the map built from its even scans at their logged poses."""
    scans = list(read_scans(log_path))
    if any(s.reference_pose is None for s in scans):
        raise LocalizerError(f"{log_path}: bench needs a logged pose with every scan")
    even = scans[0::2]
    return scans, build_map(even, [s.reference_pose for s in even])  # type: ignore[misc]


def bench_log(
    log_path: Path,
    out_dir: Path,
    n_cases: int = 20,
    seed: int = 0,
    settings: Settings | None = None,
    echo: bool = True,
    compare: bool = False,
    exhaustive: int = 0,
    progress: Callable[[int], object] | None = None,
) -> BuildingResult:
    """Build the map from even scans, then localize ``n_cases`` random odd scans."""
    settings = settings or Settings()
    scans, grid = log_scans_and_map(log_path)
    odd = scans[1::2]
    name = building_name(log_path)
    map_path = save_map(grid, out_dir / f"{name}.yaml")
    grid = load_map(map_path)  # from the file, as a user's map
    rng = np.random.default_rng(seed)
    picks = np.sort(rng.choice(len(odd), size=min(n_cases, len(odd)), replace=False))
    cases = ((odd[int(i)], int(2 * i + 1)) for i in picks)
    return _bench_cases(name, map_path, grid, cases, settings, echo, compare, exhaustive, progress)


def bench_map(
    map_path: Path,
    n_cases: int = 20,
    seed: int = 0,
    settings: Settings | None = None,
    echo: bool = True,
    compare: bool = False,
    exhaustive: int = 0,
    progress: Callable[[int], object] | None = None,
) -> BuildingResult:
    """Localize ``n_cases`` scans ray-cast at seeded random free poses of a map."""
    settings = settings or Settings()
    grid = load_map(map_path)
    poses = random_free_poses(grid, n_cases, seed=seed)
    cases = ((simulate_scan(grid, pose, seed=seed * 100_003 + n), n) for n, pose in enumerate(poses))
    name = f"{Path(map_path).stem} (sim)"
    return _bench_cases(name, Path(map_path), grid, cases, settings, echo, compare, exhaustive, progress)


def _bench_cases(
    name: str,
    map_path: Path,
    grid: OccupancyMap,
    cases: Iterable[tuple[LaserScan, int]],
    settings: Settings,
    echo: bool,
    compare: bool,
    exhaustive: int,
    progress: Callable[[int], object] | None = None,
) -> BuildingResult:
    """Prepare the map once, then localize every ``(scan, index)`` case; ``progress(1)`` after each."""
    t_edt = time.perf_counter()
    prepared = prepare(grid)
    result = BuildingResult(name, map_path, edt_s=time.perf_counter() - t_edt, map_shape=grid.shape)
    with tempfile.TemporaryDirectory() as tmp:
        for n, (scan, index) in enumerate(cases):
            case = _run_case(prepared, scan, index, Path(tmp), settings, compare, n < exhaustive)
            result.cases.append(case)
            if echo:
                _echo(name, case)
            if progress is not None:
                progress(1)
    return result


def _run_case(
    prepared: PreparedMap,
    scan: LaserScan,
    index: int,
    tmp: Path,
    settings: Settings,
    compare: bool,
    exhaustive: bool,
) -> CaseResult:
    """Write the scan as echo YAML, read it back and localize it as `globloc localize` would."""
    truth: tuple[float, float, float] = scan.reference_pose  # type: ignore[assignment]
    scan_file = tmp / f"scan_{index}.yaml"
    scan_file.write_text(to_echo_yaml(scan))
    user_scans = list(read_scans(scan_file))
    main = settings.replace(method="bnb") if compare else settings
    hyps = localize(prepared, user_scans, main, T_base_lidar=scan.T_base_lidar, profile=None)
    points = scan_points(user_scans, settings.model, scan.T_base_lidar).decimate(settings.search.fine_points)
    settled, _ = local_refine(prepared.field, points, settings.model, truth)
    noise = not _close(settled, truth, LABEL_NOISE_M, LABEL_NOISE_YAW)
    poses = [c.pose for c in hyps.candidates]
    extra = None
    if compare:
        extra = _compare(prepared, user_scans, scan, settings, hyps, truth, exhaustive)
    return CaseResult(
        index=index,
        truth=truth,
        label_noise=noise,
        top1=_close(poses[0], truth),
        top5=any(_close(p, truth) for p in poses[:5]),
        ambiguous=hyps.ambiguous,
        timing=hyps.timing,
        best=poses[0],
        compare=extra,
    )


def _compare(
    prepared: PreparedMap,
    user_scans: list[LaserScan],
    scan: LaserScan,
    settings: Settings,
    bnb: Hypotheses,
    truth: tuple[float, float, float],
    exhaustive: bool,
) -> dict[str, float]:
    """The grid method on the same case, and optionally every leaf of the branch and bound."""
    other = localize(prepared, user_scans, settings.replace(method="grid"), T_base_lidar=scan.T_base_lidar,
                     profile=None)
    grid_best, bnb_best = other.best.pose, bnb.best.pose
    tree = bnb.stats.bnb
    if tree is None:
        raise LocalizerError("the comparison needs a branch-and-bound result first")
    step = tree.heading_step
    same = (
        math.hypot(grid_best[0] - bnb_best[0], grid_best[1] - bnb_best[1]) <= prepared.frame.resolution
        and abs(float(angle_diff(grid_best[2], bnb_best[2]))) <= step
    )
    out = {
        "bnb_s": bnb.timing["search_s"],
        "grid_s": other.timing["search_s"],
        "bnb_lookups": float(bnb.stats.lookups),
        "grid_lookups": float(other.stats.lookups),
        "same": float(same),
        "grid_top1": float(_close(grid_best, truth)),
        "step_deg": math.degrees(step),
    }
    if exhaustive:
        # every leaf of a box around the truth, and the branch and bound on the same box
        half = EXHAUSTIVE_BOX_M / 2
        region = (truth[0] - half, truth[1] - half, truth[0] + half, truth[1] + half)
        box = settings.replace(method="bnb", region=region)
        pts = scan_points(user_scans, settings.model, scan.T_base_lidar)
        t0 = time.perf_counter()
        found = branch_and_bound(prepared, pts, box.model, box.search, box.bnb, box.hypotheses)
        t1 = time.perf_counter()
        _, cost, lookups = exhaustive_leaves(prepared, pts, box.model, box.search, box.bnb)
        t2 = time.perf_counter()
        n_pts = min(len(pts), settings.bnb.points)
        out["box_bnb_s"] = t1 - t0
        out["exh_s"] = t2 - t1
        out["exh_lookups"] = float(lookups)
        out["exact"] = float(abs(cost - float(found.cost[0])) <= 1e-9 * max(1.0, abs(cost)))
        # the same exhaustive scoring over the whole map, at the box's speed per lookup
        full = float(prepared.field.free.sum()) * tree.headings * n_pts
        out["exh_full_lookups"] = full
        out["exh_full_s_est"] = full * (t2 - t1) / max(lookups, 1)
    return out


def _echo(name: str, case: CaseResult) -> None:
    mark = "label-noise" if case.label_noise else ("ok" if case.top1 else "MISS")
    b, truth = case.best, case.truth
    line = (
        f"  {name} scan {case.index:5d}: {mark:11s} "
        f"best=({b[0]:.2f}, {b[1]:.2f}, {math.degrees(b[2]):.1f}°) "
        f"truth=({truth[0]:.2f}, {truth[1]:.2f}, {math.degrees(truth[2]):.1f}°) "
        f"{case.timing['total_s']:.2f}s{' AMBIGUOUS' if case.ambiguous else ''}"
    )
    if case.compare:
        c = case.compare
        line += (
            f" | bnb {c['bnb_s']:.3f}s {c['bnb_lookups'] / 1e6:.1f}M, grid {c['grid_s']:.3f}s "
            f"{c['grid_lookups'] / 1e6:.1f}M, {'same' if c['same'] else 'DIFFERENT'}"
        )
        if "exh_s" in c:
            line += (
                f", 3 m box: exhaustive {c['exh_s']:.1f}s vs bnb {c['box_bnb_s']:.3f}s, "
                f"{'exact' if c['exact'] else 'NOT EXACT'}"
            )
    print(line, flush=True)


def compare_row(result: BuildingResult) -> dict[str, Any] | None:
    """Per-map medians of the method comparison, or None without one."""
    rows = [c.compare for c in result.cases if c.compare]
    if not rows:
        return None

    def med(key: str) -> float:
        return float(np.median([r[key] for r in rows]))

    ratio = [r["grid_s"] / max(r["bnb_s"], 1e-9) for r in rows]
    exh = [r for r in rows if "exh_s" in r]
    return {
        "building": result.name,
        "cases": len(rows),
        "bnb_median_s": med("bnb_s"),
        "bnb_p90_s": float(np.percentile([r["bnb_s"] for r in rows], 90)),
        "grid_median_s": med("grid_s"),
        "ratio": float(np.median(ratio)),
        "bnb_lookups": med("bnb_lookups"),
        "grid_lookups": med("grid_lookups"),
        "same": float(np.mean([r["same"] for r in rows])),
        "step_deg": med("step_deg"),
        "exh_cases": len(exh),
        "exh_box_ratio": float(np.median([r["exh_s"] / max(r["box_bnb_s"], 1e-9) for r in exh])) if exh else math.nan,
        "exh_full_ratio": float(np.median([r["exh_full_s_est"] / max(r["bnb_s"], 1e-9) for r in exh]))
        if exh else math.nan,
        "exh_full_lookups": float(np.median([r["exh_full_lookups"] for r in exh])) if exh else math.nan,
        "exact": float(np.mean([r["exact"] for r in exh])) if exh else math.nan,
    }


def format_compare(rows: list[dict[str, Any]]) -> str:
    """A Markdown table of the method comparison."""
    head = (
        "| map | cases | bnb median s | bnb p90 s | grid median s | grid/bnb (median) | bnb lookups "
        "| grid lookups | same best pose | heading step ° | exhaustive cases | exhaustive/bnb, 3 m box "
        "| exhaustive/bnb, whole map (est.) | exhaustive lookups, whole map | bnb = exhaustive min |\n"
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"
    )
    lines = [head]
    for r in rows:
        exh = r["exh_cases"]
        lines.append(
            f"| {r['building']} | {r['cases']} | {r['bnb_median_s']:.3f} | {r['bnb_p90_s']:.3f} | "
            f"{r['grid_median_s']:.3f} | {r['ratio']:.1f}× | {r['bnb_lookups'] / 1e6:.1f}M | "
            f"{r['grid_lookups'] / 1e6:.1f}M | {r['same']:.0%} | {r['step_deg']:.3f} | {exh} | "
            + (
                f"{r['exh_box_ratio']:.0f}× | {r['exh_full_ratio']:.0f}× | {r['exh_full_lookups'] / 1e9:.0f}G | "
                f"{r['exact']:.0%} |"
                if exh else "- | - | - | - |"
            )
        )
    return "\n".join(lines)


def format_table(rows: list[dict[str, Any]]) -> str:
    """A Markdown table of building rows.

    median/p90 s are `localize`'s total per case with the map's distance field already
    built (EDT s, once per map); global s is the coarse grid or the branch and bound.
    """
    head = (
        "| building | map cells | cases | label noise | top-1 | top-5 | ambiguous | median s "
        "| p90 s | EDT s | global s | refine s | covariance s |\n"
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"
    )
    lines = [head]
    for r in rows:
        lines.append(
            f"| {r['building']} | {r['map']} | {r['cases']} | {r['label_noise']} | "
            f"{r['top1']:.0%} | {r['top5']:.0%} | {r['ambiguous']} | {r['median_s']:.3f} | "
            f"{r['p90_s']:.3f} | {r['edt_s']:.3f} | {r['coarse_s']:.3f} | {r['refine_s']:.3f} | "
            f"{r['covariance_s']:.3f} |"
        )
    return "\n".join(lines)


def run_bench(
    logs: Sequence[Path],
    out_dir: Path,
    n_cases: int = 20,
    seed: int = 0,
    settings: Settings | None = None,
    sim_maps: Sequence[Path] = (),
    compare: bool = False,
    exhaustive: int = 0,
) -> tuple[str, dict[str, Any]]:
    """Run every log and simulated map; maps are saved under ``out_dir``.

    Returns the table(s) as text and, for ``--json``, every case and row as a document.
    A progress bar on stderr counts the cases (when stderr is a terminal).
    """
    from tqdm import tqdm  # type: ignore[import-untyped]

    rows = []
    compared = []
    results = []
    t0 = time.perf_counter()
    with tqdm(total=n_cases * (len(logs) + len(sim_maps)), unit="case", desc="bench", leave=False,
              disable=None) as bar:  # None: only on a terminal
        for log in logs:
            res = bench_log(Path(log), out_dir, n_cases, seed, settings, compare=compare, exhaustive=exhaustive,
                            progress=bar.update)
            results.append(res)
            print(f"  map saved: {res.map_path}", flush=True)
        for map_path in sim_maps:
            results.append(bench_map(Path(map_path), n_cases, seed, settings, compare=compare,
                                     exhaustive=exhaustive, progress=bar.update))
    for res in results:
        rows.append(res.row())
        compared.append(compare_row(res))
    table = format_table(rows)
    done = [r for r in compared if r is not None]
    if done:
        table += "\n\nmethod comparison (search_s per case; bnb = branch and bound, grid = --method grid)\n\n"
        table += format_compare(done)
    total_s = time.perf_counter() - t0
    doc = {"rows": rows, "compare": done, "total_s": total_s,
           "cases": {res.name: [dataclasses.asdict(c) for c in res.cases] for res in results}}
    return f"{table}\n\n(total bench time {total_s:.1f} s)", doc
