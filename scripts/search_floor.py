"""The least work the exact search can do with its bound: J* known before it starts.

For each case of ``globloc bench --against`` (same logs, splits, seeds) this runs, one after
the other in one process:

- ``default``: `localize` as it ships (sub-search, margin, the ray model's pool);
- ``floor``: the branch and bound handed J*'s own leaf as its incumbent (from the default
  run), no margin and no ray model: it only proves that nothing lies below J*. Every
  exact search over these nodes and bounds, in any order (best-first included), must
  look at least at the nodes whose bound lies below J*, which is what this one does.

With ``--against OLD_CHECKOUT`` an old checkout answers the same cases too, in its own
process (the worker of ``bench --against``), interleaved case by case with the two runs
here; the side that goes first alternates. It prints per building the median lookups,
the median and p90 times, and the ratios: floor to default, and both to the old code.

Usage::

    .venv/bin/python scripts/search_floor.py [--cases 20] [--split even,odd,thirds] [--against /tmp/old] [--threads 2]

Needs ``../shared/data``.
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numba
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import localizer  # noqa: E402
from localizer import Settings, load_map, localize, prepare  # noqa: E402
from localizer.bench.compare import _cases, _Side  # noqa: E402
from localizer.bench.core import building_name  # noqa: E402
from localizer.maps import save_map  # noqa: E402
from localizer.scans import to_echo_yaml  # noqa: E402
from localizer.search import bnb  # noqa: E402

LOGS = ROOT.parent / "shared" / "data" / "logs" / "radish_gmapping_corrected"
NAMES = ("intel", "aces", "csail", "freiburg-079")


class Recorder:
    """Wraps `bnb.branch_and_bound`: keeps its last result, and hands it ``incumbents``."""

    def __init__(self) -> None:
        self.real = bnb.branch_and_bound
        self.incumbents: np.ndarray | None = None
        self.last: bnb.BnbResult | None = None

    def __call__(self, *args: Any, **kwargs: Any) -> bnb.BnbResult:
        """`bnb.branch_and_bound` with this recorder's incumbents (``None``: its own sub-search)."""
        kwargs["incumbents"] = self.incumbents
        self.last = self.real(*args, **kwargs)
        return self.last


def _timed(pm: Any, scan: Any, settings: Settings) -> tuple[float, int]:
    """Wall seconds of one `localize`, and its lookups."""
    t0 = time.perf_counter()
    h = localize(pm, [scan], settings)
    wall = time.perf_counter() - t0
    return wall, h.stats.lookups


def _default_and_floor(rec: Recorder, pm: Any, scan: Any, default: Settings,
                       floor: Settings) -> tuple[float, int, float, int]:
    """One case as it ships, then at the floor (J*'s leaf from that run as the incumbent):
    ``(default s, default lookups, floor s, floor lookups)``.
    """
    rec.incumbents = None
    w0, l0 = _timed(pm, scan, default)
    assert rec.last is not None
    rec.incumbents = rec.last.poses[:1].copy()
    w1, l1 = _timed(pm, scan, floor)
    return w0, l0, w1, l1


def _ask_old(old: _Side | None, request: dict[str, Any]) -> tuple[float, float]:
    """The old checkout's wall seconds and lookups for one case (NaN without one)."""
    if old is None:
        return math.nan, math.nan
    reply = old.ask(request)
    return reply["wall_s"], reply["stats"]["lookups"]


def _row(label: str, a: np.ndarray) -> str:
    """One table row of columns (lookups default, floor, old; seconds default, floor, old)."""
    def ms(col: int) -> str:
        return f"{np.median(a[:, col]) * 1e3:.1f} / {np.percentile(a[:, col], 90) * 1e3:.1f}"

    def ratio(num: int, den: int) -> str:
        med = np.median(a[:, num]) / np.median(a[:, den])
        return f"{med:.2f} / {np.percentile(a[:, num], 90) / np.percentile(a[:, den], 90):.2f}"

    old = "- | - | - | -"
    if np.isfinite(a[:, 5]).all():
        old = f"{ms(5)} | {np.median(a[:, 1] / a[:, 2]):.2f} | {ratio(3, 5)} | {ratio(4, 5)}"
    return (f"| {label} | {np.median(a[:, 0]) / 1e6:.1f}M / {np.median(a[:, 1]) / 1e6:.1f}M | {ms(3)} | {ms(4)} "
            f"| {np.percentile(a[:, 4], 90) / np.median(a[:, 4]):.2f} | {ratio(4, 3)} | {old} |")


def main() -> int:
    """Print the table; 2 without the shared logs."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=20)
    ap.add_argument("--split", default="even,odd,thirds")
    ap.add_argument("--against", type=Path, help="an old checkout, timed on the same cases")
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    if not LOGS.is_dir():
        print(f"no shared logs at {LOGS}", file=sys.stderr)
        return 2
    numba.set_num_threads(args.threads)  # the old side gets NUMBA_NUM_THREADS (`_Side`)
    old = _Side("old", args.against.resolve(), args.threads) if args.against else None
    localizer.warm_up()
    rec = Recorder()
    bnb.branch_and_bound = rec  # bnb_search looks it up at call time
    default, floor = Settings(), Settings().replace(bnb_margin=0.0, rank_pool=0)
    print("| building | lookups default / floor (median) | default ms median / p90 | floor ms median / p90 "
          "| floor p90 / median | floor / default (median / p90) | old ms median / p90 | floor / old lookups "
          "| default / old (median / p90) | floor / old (median / p90) |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    try:
        with tempfile.TemporaryDirectory() as tmp:
            for split in args.split.split(","):
                for name in NAMES:
                    log = LOGS / f"{name}-corrected.log.gz"
                    label = f"{building_name(log)} ({split})"
                    queries, grid = _cases(log, split, args.cases, 0)
                    map_path = save_map(grid, Path(tmp) / f"{name}-{split}.yaml")
                    files = []
                    for n, scan in enumerate(queries):
                        files.append(Path(tmp) / f"{name}-{split}-{n}.yaml")
                        files[-1].write_text(to_echo_yaml(scan))
                    pm = prepare(load_map(map_path))
                    rec.incumbents = None
                    localize(pm, [queries[0]])
                    if old is not None:
                        old.ask({"op": "map", "name": label, "yaml": str(map_path), "warm": str(files[0])})
                    rows = []
                    for n, (scan, path) in enumerate(zip(queries, files, strict=True)):
                        mount = list(scan.T_base_lidar) if scan.T_base_lidar is not None else None
                        request = {"op": "case", "name": label, "scan": str(path), "T_base_lidar": mount}
                        if n % 2:  # the side that goes first alternates
                            old_s, old_lookups = _ask_old(old, request)
                        here = _default_and_floor(rec, pm, scan, default, floor)
                        if not n % 2:
                            old_s, old_lookups = _ask_old(old, request)
                        rows.append((here[1], here[3], old_lookups, here[0], here[2], old_s))
                    print(_row(label, np.array(rows, float)), flush=True)
    finally:
        if old is not None:
            old.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
