"""Does the watch loop keep up with a 10 Hz scan on 2 cores while a search runs? (issue 21)

Replays a shared log's odd scans through `Watchdog.step(..., search=False)` on a 10 Hz
wall-clock schedule, as the live node does, while another thread runs global searches
back to back on the same map (the worst case: a recovery search never ends). Prints the
wall time per step (all, and scored ones) and how many steps missed their 100 ms slot.

Usage::

    .venv/bin/python scripts/watch_keepup.py [LOG] [--seconds 60] [--rate 10]

Needs ``../shared/data``. A timing: run it on a quiet machine and quote the load average.
"""

from __future__ import annotations

import argparse
import os
import sys
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from localizer.api import localize  # noqa: E402
from localizer.bench.kidnap import load_site  # noqa: E402
from localizer.settings import Settings  # noqa: E402
from localizer.warm import warm_up  # noqa: E402
from localizer.watch import WatchConfig, Watchdog  # noqa: E402


def main() -> int:
    """Replay, search beside, print."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("log", nargs="?", type=Path, default=None)
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--hz", type=float, default=10.0)
    ap.add_argument("--rate", type=float, default=None, help="scans scored per second (the watchdog's 3)")
    args = ap.parse_args()
    log = args.log
    if log is None:
        from localizer.bench_cli import DEFAULT_BENCH_LOGS

        log = Path(DEFAULT_BENCH_LOGS[-1])
    settings = Settings()
    site = load_site(log, settings)
    warm_up()
    config = WatchConfig() if args.rate is None else WatchConfig(rate_hz=args.rate)
    dog = Watchdog(site.prepared, site.profile, config, settings)
    stop = threading.Event()
    searches = [0]

    def searching() -> None:  # the other core: a search that never ends
        k = 0
        while not stop.is_set():
            localize(site.prepared, [site.scans[k % len(site.scans)]], settings, profile=site.profile)
            searches[0] += 1
            k += 7

    worker = threading.Thread(target=searching, daemon=True)
    worker.start()
    period = 1.0 / args.hz
    steps, scored, late = [], [], 0
    start = time.perf_counter()
    n = int(args.seconds * args.hz)
    for j in range(n):
        slot = start + j * period
        now = time.perf_counter()
        if now < slot:
            time.sleep(slot - now)
        scan = site.scans[j % len(site.scans)]
        pose = site.truth[j % len(site.scans)]
        t0 = time.perf_counter()
        step = dog.step(scan, pose, scan.odom_pose, j * period, search=False)
        dt = time.perf_counter() - t0
        steps.append(dt)
        if step.scored:
            scored.append(dt)
        late += t0 - slot > period
    stop.set()
    worker.join(timeout=30)
    wall = time.perf_counter() - start
    ms = lambda v, q: 1e3 * float(np.percentile(v, q))  # noqa: E731
    print(f"{site.name}: {n} scans at {args.hz:g} Hz over {wall:.1f} s wall, {searches[0]} searches meanwhile; "
          f"load average {os.getloadavg()[0]:.2f}")
    print(f"step ms: median {ms(steps, 50):.2f}, p99 {ms(steps, 99):.2f}, max {1e3 * max(steps):.2f}; "
          f"scored ({len(scored)}): median {ms(scored, 50):.1f}, p99 {ms(scored, 99):.1f}, max {1e3 * max(scored):.1f}")
    print(f"steps that started more than one period late: {late} of {n}; "
          f"kept up: {wall <= args.seconds * 1.05 and late == 0}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
