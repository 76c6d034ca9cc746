"""`globloc bench`: success rates and timings on real logs with corrected poses.

For each log, the map is built from the even-index scans at their logged poses and saved
as map_server YAML+PGM; then a seeded random sample of odd-index scans is written out as
``ros2 topic echo`` YAML and localized through the same calls as ``globloc localize``.
"""

from __future__ import annotations

import math
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .api import localize
from .errors import LocalizerError
from .field import build_field
from .hypotheses import angle_diff
from .mapping import build_map
from .maps import load_map, save_map
from .model import ModelConfig, scan_points
from .readers import read_scans
from .search import SearchConfig, local_refine

SUCCESS_M = 0.25
SUCCESS_YAW = math.radians(3.0)
LABEL_NOISE_M = 0.2
LABEL_NOISE_YAW = math.radians(2.5)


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


@dataclass
class BuildingResult:
    """All cases of one log, and where its map was saved."""

    name: str
    map_path: Path
    edt_s: float = 0.0
    map_shape: tuple[int, int] = (0, 0)
    cases: list[CaseResult] = field(default_factory=list)

    def row(self) -> dict[str, float | int | str]:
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


def _close(a: Sequence[float], b: Sequence[float]) -> bool:
    return (
        math.hypot(a[0] - b[0], a[1] - b[1]) <= SUCCESS_M
        and abs(float(angle_diff(a[2], b[2]))) <= SUCCESS_YAW
    )


def building_name(log_path: Path) -> str:
    """``intel`` from ``intel-corrected.log.gz``."""
    name = log_path.name
    for suffix in (".gz", ".log", "-corrected"):
        name = name.removesuffix(suffix)
    return name


def bench_log(
    log_path: Path,
    out_dir: Path,
    n_cases: int = 20,
    seed: int = 0,
    model: ModelConfig | None = None,
    search: SearchConfig | None = None,
    echo: bool = True,
) -> BuildingResult:
    """Build the map from even scans, then localize ``n_cases`` random odd scans."""
    model = model or ModelConfig()
    search = search or SearchConfig()
    scans = read_scans(log_path)
    if any(s.reference_pose is None for s in scans):
        raise LocalizerError(f"{log_path}: bench needs a logged pose with every scan")
    even, odd = scans[0::2], scans[1::2]
    grid = build_map(even, [s.reference_pose for s in even])  # type: ignore[misc]
    name = building_name(log_path)
    map_path = save_map(grid, out_dir / f"{name}.yaml")
    grid = load_map(map_path)
    t_edt = time.perf_counter()
    field_ = build_field(grid)
    result = BuildingResult(name, map_path, edt_s=time.perf_counter() - t_edt, map_shape=grid.shape)
    rng = np.random.default_rng(seed)
    picks = np.sort(rng.choice(len(odd), size=min(n_cases, len(odd)), replace=False))
    with tempfile.TemporaryDirectory() as tmp:
        for i in picks:
            scan = odd[int(i)]
            truth: tuple[float, float, float] = scan.reference_pose  # type: ignore[assignment]
            scan_file = Path(tmp) / f"scan_{i}.yaml"
            scan_file.write_text(scan.to_echo_yaml())
            user_scans = read_scans(scan_file)
            hyps = localize(
                grid, user_scans, model, search, field=field_, T_base_lidar=scan.T_base_lidar
            )
            points = scan_points(user_scans, model, scan.T_base_lidar).decimate(search.fine_points)
            settled, _ = local_refine(field_, points, model, truth)
            noise = not (
                math.hypot(settled[0] - truth[0], settled[1] - truth[1]) <= LABEL_NOISE_M
                and abs(float(angle_diff(settled[2], truth[2]))) <= LABEL_NOISE_YAW
            )
            poses = [c.pose for c in hyps.candidates]
            case = CaseResult(
                index=int(2 * i + 1),
                truth=truth,
                label_noise=noise,
                top1=_close(poses[0], truth),
                top5=any(_close(p, truth) for p in poses[:5]),
                ambiguous=hyps.ambiguous,
                timing=hyps.timing,
                best=poses[0],
            )
            result.cases.append(case)
            if echo:
                mark = "label-noise" if noise else ("ok" if case.top1 else "MISS")
                print(
                    f"  {name} scan {case.index:5d}: {mark:11s} "
                    f"best=({poses[0][0]:.2f}, {poses[0][1]:.2f}, {math.degrees(poses[0][2]):.1f}°) "
                    f"truth=({truth[0]:.2f}, {truth[1]:.2f}, {math.degrees(truth[2]):.1f}°) "
                    f"{hyps.timing['total_s']:.2f}s{' AMBIGUOUS' if hyps.ambiguous else ''}",
                    flush=True,
                )
    return result


def format_table(rows: list[dict[str, float | int | str]]) -> str:
    """A Markdown table of building rows."""
    head = (
        "| building | map cells | cases | label noise | top-1 | top-5 | ambiguous | median s "
        "| p90 s | EDT s | coarse s | refine s | covariance s |\n"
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
    model: ModelConfig | None = None,
    search: SearchConfig | None = None,
) -> str:
    """Run every log and return the table; maps are saved under ``out_dir``."""
    rows = []
    t0 = time.perf_counter()
    for log in logs:
        res = bench_log(Path(log), out_dir, n_cases, seed, model, search)
        rows.append(res.row())
        print(f"  map saved: {res.map_path}", flush=True)
    table = format_table(rows)
    return f"{table}\n\n(total bench time {time.perf_counter() - t0:.1f} s)"
