"""Search time and memory of ``--method bnb`` against map area (writes docs/scaling.png).

Maps of S x S cells at 5 cm are mosaics of real maps: the Intel lab (built from its
log), MIT Building 31, the Nav2 depot, the MIT Stata basement, the AWS small house and
Willow Garage (10 cm, up-sampled x2), each placed as is, mirrored left-right or
mirrored top-bottom, with unknown space between them. Repeated tiles make twins: two
copies of one variant differ by a shift, and a left-right and a top-bottom copy of the
same map by a turn of 180°, so a scan can fit two places equally well. Scans are ray-cast at seeded random free poses
(`localizer.simulate`). Each size runs in its own process, so that its peak RSS is its
own. Run from the repository root::

    .venv/bin/python docs/scaling.py            # all sizes, then the table and plot
    .venv/bin/python docs/scaling.py --size 4000 --cases 5   # one size, JSON on stdout
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import resource
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from localizer.api import localize  # noqa: E402
from localizer.field import build_field  # noqa: E402
from localizer.hypotheses import angle_diff  # noqa: E402
from localizer.mapping import build_map  # noqa: E402
from localizer.maps import FREE, UNKNOWN, OccupancyMap, load_map  # noqa: E402
from localizer.readers import read_scans  # noqa: E402
from localizer.simulate import simulate_scan  # noqa: E402

SHARED = ROOT.parent / "shared" / "data"
RES = 0.05
SIZES = (1000, 2000, 3000, 4000)


def _tiles() -> list[np.ndarray]:
    maps = [
        "maps/mit_building_31/building_31.yaml",
        "maps/nav2_depot/depot.yaml",
        "maps/mit_stata_basement/basement_fixed.map.yaml",
        "maps/aws_small_house/map.yaml",
    ]
    tiles = [load_map(SHARED / m).data for m in maps]
    willow = load_map(SHARED / "maps/willow_garage_2010/willow-2010-02-18-0.10.yaml").data
    tiles.append(np.repeat(np.repeat(willow, 2, axis=0), 2, axis=1))
    scans = read_scans(SHARED / "logs/radish_gmapping_corrected/intel-corrected.log.gz")
    even = scans[0::2]
    tiles.insert(0, build_map(even, [s.reference_pose for s in even]).data)  # type: ignore[misc]
    return tiles


def mosaic(size: int) -> OccupancyMap:
    """A size x size map at 5 cm packed from the tiles, shelf by shelf."""
    tiles = _tiles()
    canvas = np.full((size, size), UNKNOWN, np.int8)
    r = c = shelf = n = 0
    while r < size:
        base = tiles[n % len(tiles)]
        variant = (n // len(tiles)) % 3
        tile = base if variant == 0 else (base[:, ::-1] if variant == 1 else base[::-1, :])
        n += 1
        h, w = tile.shape
        if c >= size:
            r, c, shelf = r + shelf + 4, 0, 0
            continue
        hh, ww = min(h, size - r), min(w, size - c)
        if hh <= 0:
            break
        canvas[r : r + hh, c : c + ww] = tile[:hh, :ww]
        c += ww + 4
        shelf = max(shelf, hh)
    return OccupancyMap(canvas, RES, (0.0, 0.0, 0.0), source=f"<mosaic {size}>")


def run_size(size: int, cases: int, seed: int) -> dict[str, float]:
    """Localize ``cases`` simulated scans in the size x size mosaic (this process only)."""
    grid = mosaic(size)
    t0 = time.perf_counter()
    field = build_field(grid)
    edt_s = time.perf_counter() - t0
    inner = field.distance[field.pad : field.pad + field.n_rows, field.pad : field.pad + field.n_cols]
    rows, cols = np.nonzero((grid.data == FREE) & (inner >= 0.3))
    rng = np.random.default_rng(seed)
    pick = rng.choice(len(rows), size=cases, replace=False)
    search, total, lookups, pyramid, ok = [], [], [], 0.0, 0
    for n, k in enumerate(pick):
        pose = ((cols[k] + 0.5) * RES, (size - rows[k] - 0.5) * RES, float(rng.uniform(-math.pi, math.pi)))
        scan = simulate_scan(grid, pose, seed=seed * 1000 + n)
        hyps = localize(grid, [scan], field=field)
        t = hyps.timing
        pyramid = max(pyramid, t.get("pyramid_s", 0.0))
        search.append(t["search_s"] - t.get("pyramid_s", 0.0))
        total.append(t["search_s"])
        lookups.append(t["lookups"])
        b = hyps.best.pose
        ok += math.hypot(b[0] - pose[0], b[1] - pose[1]) <= 0.25 and abs(float(angle_diff(b[2], pose[2]))) <= 0.05
    return {
        "size": size,
        "cells": size * size,
        "free_cells": int((grid.data == FREE).sum()),
        "edt_s": edt_s,
        "pyramid_s": pyramid,
        "search_median_s": float(np.median(search)),
        "search_p90_s": float(np.percentile(search, 90)),
        "first_call_s": float(total[0]),
        "lookups_median": float(np.median(lookups)),
        "top1": ok / cases,
        "cases": cases,
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
    }


def plot(results: list[dict[str, float]], path: Path) -> None:
    """Median and p90 search time against map area, drawn with OpenCV."""
    w, h, m = 640, 400, 60
    img = np.full((h, w, 3), 255, np.uint8)
    xs = [r["cells"] / 1e6 for r in results]
    ys_max = max(r["search_p90_s"] for r in results) * 1.15
    x_max = max(xs) * 1.05

    def px(x: float, y: float) -> tuple[int, int]:
        return int(m + (w - 2 * m) * x / x_max), int(h - m - (h - 2 * m) * y / ys_max)

    cv2.line(img, px(0, 0), px(x_max, 0), (0, 0, 0), 1)
    cv2.line(img, px(0, 0), px(0, ys_max), (0, 0, 0), 1)
    for key, colour in (("search_median_s", (200, 80, 0)), ("search_p90_s", (0, 0, 200))):
        pts = [px(x, r[key]) for x, r in zip(xs, results, strict=True)]
        for a, b in itertools.pairwise(pts):
            cv2.line(img, a, b, colour, 2, cv2.LINE_AA)
        for p in pts:
            cv2.circle(img, p, 4, colour, -1, cv2.LINE_AA)
    for x, r in zip(xs, results, strict=True):
        cv2.putText(img, f"{int(r['size'])}^2", (px(x, 0)[0] - 20, h - m + 20), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                    (0, 0, 0), 1, cv2.LINE_AA)
    for k in range(5):
        y = ys_max * k / 4
        cv2.putText(img, f"{y:.2f}", (5, px(0, y)[1] + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, "search s vs map cells (bnb, 360 deg, 5 cm); blue median, red p90", (m, 25),
                cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.imwrite(str(path), img)


def table(results: list[dict[str, float]]) -> str:
    """The Markdown table of docs/scaling.md."""
    lines = [
        "| map cells | area m² | free cells | EDT s | pyramid s | search median s | search p90 s | lookups "
        "(median) | top-1 | peak RSS MB |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in results:
        lines.append(
            f"| {int(r['size'])}×{int(r['size'])} | {r['cells'] * RES * RES:.0f} | {r['free_cells'] / 1e6:.2f}M | "
            f"{r['edt_s']:.2f} | {r['pyramid_s']:.2f} | {r['search_median_s']:.3f} | {r['search_p90_s']:.3f} | "
            f"{r['lookups_median'] / 1e6:.1f}M | {r['top1']:.0%} | {r['peak_rss_mb']:.0f} |"
        )
    return "\n".join(lines)


def main() -> None:
    """Run one size (``--size``) or all of them in subprocesses."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=None)
    ap.add_argument("--cases", type=int, default=6)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    if args.size is not None:
        print(json.dumps(run_size(args.size, args.cases, args.seed)))
        return
    results = []
    for size in SIZES:
        out = subprocess.run([sys.executable, __file__, "--size", str(size), "--cases", str(args.cases),
                              "--seed", str(args.seed)], check=True, capture_output=True, text=True)
        results.append(json.loads(out.stdout.strip().splitlines()[-1]))
        print(json.dumps(results[-1]), flush=True)
    plot(results, Path(__file__).with_suffix(".png"))
    print(table(results))


if __name__ == "__main__":
    main()
