"""The least work the exact search can do with its bound: J* known before it starts.

For each case of ``globloc bench --against`` (same logs, splits, seeds) this runs, one after
the other in one process:

- ``default``: `localize` as it ships (sub-search, margin, the ray model's pool);
- ``floor``: the branch and bound handed J*'s own leaf as its incumbent (from the default
  run), no margin and no ray model: it only proves that nothing lies below J*. Every
  exact search over these nodes and bounds, in any order (best-first included), must
  look at least at the nodes whose bound lies below J*, which is what this one does.

It prints per building the median lookups of each, their ratio, and their median and p90
times; with ``--old-json`` (the ``--json`` of a ``bench --against`` run) also both
against the old side's lookups on the same cases (lookups are deterministic, times
are not: compare times only within one run).

Usage::

    .venv/bin/python scripts/search_floor.py [--cases 20] [--split even,odd,thirds] [--old-json against.json]

Needs ``../shared/data``.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import localizer  # noqa: E402
from localizer import Settings, load_map, localize, prepare  # noqa: E402
from localizer.bench.compare import _cases  # noqa: E402
from localizer.bench.core import building_name  # noqa: E402
from localizer.maps import save_map  # noqa: E402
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
        self.last = self.real(*args, incumbents=self.incumbents, **kwargs)
        return self.last


def _timed(pm: Any, scan: Any, settings: Settings) -> tuple[float, int]:
    t0 = time.perf_counter()
    h = localize(pm, [scan], settings)
    return time.perf_counter() - t0, int(h.stats.to_dict()["lookups"])


def main() -> int:
    """Print the table; 2 without the shared logs."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=20)
    ap.add_argument("--split", default="even,odd,thirds")
    ap.add_argument("--old-json", type=Path, help="a `globloc bench --against ... --json` document")
    args = ap.parse_args()
    if not LOGS.is_dir():
        print(f"no shared logs at {LOGS}", file=sys.stderr)
        return 2
    old = json.loads(args.old_json.read_text())["cases"] if args.old_json else {}
    localizer.warm_up()
    rec = Recorder()
    bnb.branch_and_bound = rec  # type: ignore[assignment]  # bnb_search looks it up at call time
    default, floor = Settings(), Settings().replace(bnb_margin=0.0, rank_pool=0)
    print("| building | lookups default / floor (median) | floor / default | default ms median / p90 "
          "| floor ms median / p90 | floor p90 / median | default / old lookups | floor / old lookups |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    with tempfile.TemporaryDirectory() as tmp:
        for split in args.split.split(","):
            for name in NAMES:
                log = LOGS / f"{name}-corrected.log.gz"
                queries, grid = _cases(log, split, args.cases, 0)
                pm = prepare(load_map(save_map(grid, Path(tmp) / f"{name}-{split}.yaml")))
                rec.incumbents = None
                localize(pm, [queries[0]])
                rows = []
                for scan in queries:
                    rec.incumbents = None
                    w0, l0 = _timed(pm, scan, default)
                    assert rec.last is not None
                    rec.incumbents = rec.last.poses[:1].copy()
                    w1, l1 = _timed(pm, scan, floor)
                    rows.append((l0, l1, w0, w1))
                a = np.array(rows, float)
                label = f"{building_name(log)} ({split})"
                vs_old = "| - | -"
                if label in old:
                    ol = np.array([c["stats"]["lookups"] for c in old[label]["old"]], float)
                    if len(ol) == len(a):
                        vs_old = f"| {np.median(a[:, 0] / ol):.2f} | {np.median(a[:, 1] / ol):.2f}"

                def ms(col: int, a: np.ndarray = a) -> str:
                    return f"{np.median(a[:, col]) * 1e3:.1f} / {np.percentile(a[:, col], 90) * 1e3:.1f}"

                print(f"| {label} | {np.median(a[:, 0]) / 1e6:.1f}M / {np.median(a[:, 1]) / 1e6:.1f}M "
                      f"| {np.median(a[:, 1] / a[:, 0]):.2f} | {ms(2)} | {ms(3)} "
                      f"| {np.percentile(a[:, 3], 90) / np.median(a[:, 3]):.2f} {vs_old} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
