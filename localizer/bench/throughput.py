"""Lookups per CPU-second of the branch and bound's stages against a plain gather on the same data.

``python -m localizer.bench.throughput [LOG] [--cases N]`` builds the bench's map of a
log, runs `branch_and_bound` (without the ray model) on N of its odd scans and reports,
per stage (the sub-search for the incumbent, the full search), the lookups of
`localizer.stats.BnbStats` per CPU-second (``time.process_time``: every thread's CPU),
then the same for `kernels.gather._plain_gather` reading the same pooled level and
heading-table rows at random origins. CPU-seconds, not wall time, so that it says
something on a busy machine; set ``NUMBA_NUM_THREADS`` to compare thread counts.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from ..kernels.gather import _plain_gather
from ..prepared import prepare
from ..search import branch_and_bound
from ..search.bnb import tree_depth
from ..search.headings import heading_tables, search_points
from ..settings import Settings
from .core import log_scans_and_map

DEFAULT_LOG = Path("../shared/data/logs/radish_gmapping_corrected/intel-corrected.log.gz")


def measure(log: Path, n_cases: int = 5, gather_level: int = 3) -> dict[str, float]:
    """Median lookups per CPU-second of each stage over ``n_cases`` scans, and of the gather."""
    from ..model import scan_points

    settings = Settings()
    scans, grid = log_scans_and_map(log)
    prepared = prepare(grid)
    odd = scans[1::2]
    picks = np.linspace(0, len(odd) - 1, n_cases).astype(int)
    sub_rate, full_rate, pts_last = [], [], None
    for i in picks:
        scan = odd[int(i)]
        pts = scan_points([scan], settings.model, scan.T_base_lidar)
        c0 = time.process_time()
        found = branch_and_bound(prepared, pts, settings.model, settings.search, settings.bnb, settings.hypotheses)
        cpu = time.process_time() - c0
        w0, w1 = found.timing.get("sub_s", 0.0), found.timing["coarse_s"]
        sub_cpu = cpu * w0 / max(w1, 1e-12)  # the CPU split as the wall time splits
        sub_rate.append(found.stats.sub_lookups / max(sub_cpu, 1e-12))
        full_rate.append((found.lookups - found.stats.sub_lookups) / max(cpu - sub_cpu, 1e-12))
        pts_last = pts
    assert pts_last is not None
    spts, n_t, top_j = search_points(pts_last, settings.bnb, prepared.frame.resolution, prepared.field.reach)
    tables = heading_tables(spts.xy[:, 0], spts.xy[:, 1], prepared.frame.resolution, n_t, top_j)
    pyramid = prepared.pyramid(tree_depth(prepared, settings.bnb))
    rng = np.random.default_rng(0)
    n_o = 200_000
    h, w = pyramid.levels.shape[1:]
    rows_r = np.ascontiguousarray(rng.integers(0, h, n_o))
    rows_c = np.ascontiguousarray(rng.integers(0, w, n_o))
    loss = settings.model.view()
    w2 = np.ascontiguousarray(0.5 / spts.sigma2)
    args = (pyramid.levels, gather_level, pyramid.quantum, tables.lo_r, tables.lo_c, w2, rows_r, rows_c,
            loss.loss_id, loss.param)
    _plain_gather(*args)  # compile or load
    c0 = time.process_time()
    _plain_gather(*args)
    gather_cpu = time.process_time() - c0
    return {
        "sub_lookups_per_cpu_s": float(np.median(sub_rate)),
        "full_lookups_per_cpu_s": float(np.median(full_rate)),
        "gather_lookups_per_cpu_s": n_o * len(spts) / max(gather_cpu, 1e-12),
        "headings": float(n_t),
    }


def main() -> None:
    """``python -m localizer.bench.throughput``: print `measure`'s rates."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("log", nargs="?", type=Path, default=DEFAULT_LOG)
    parser.add_argument("--cases", type=int, default=5)
    args = parser.parse_args()
    for name, value in measure(args.log, args.cases).items():
        print(f"{name}: {value / 1e6:.1f}M" if "lookups" in name else f"{name}: {value:.0f}")


if __name__ == "__main__":
    main()
