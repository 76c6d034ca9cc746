"""The kidnap bench with each of the watchdog's constants moved alone, per log, and the
setting a leave-one-log-out choice would take (issue 21: are the constants tuned?).

Usage::

    .venv/bin/python scripts/watch_sweep.py [KIDNAPS_PER_LOG] [SEED]    # 10 2: about 30 min

Needs ``../shared/data``; writes nothing but its printout.
"""

from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from localizer.bench.kidnap import WITHIN_S, run_kidnap
from localizer.bench_cli import DEFAULT_BENCH_LOGS
from localizer.watch import WatchConfig

GRID: list[dict[str, float]] = [
    {}, {"doubtful_share": 0.2}, {"doubtful_share": 0.5}, {"drift": 1.0}, {"drift": 3.0},
    {"tolerance_m": 0.2}, {"tolerance_m": 0.5}, {"rate_hz": 1.0}, {"rate_hz": 5.0},
    {"recover_s": 3.0}, {"recover_s": 12.0},
]


def per_log(doc: dict[str, Any]) -> dict[str, dict[str, int]]:
    """Counts per building of one bench run: trials, within 3 s, right, wrong, false alarms and proposals."""
    out: dict[str, dict[str, int]] = {}
    for t in doc["trials"]:
        r = out.setdefault(t["building"], {"n": 0, "w3": 0, "right": 0, "wrong": 0})
        r["n"] += 1
        r["w3"] += t["detected_scan"] >= 0 and t["delay_s"] <= WITHIN_S
        r["right"] += t["proposal_right"] is True
        r["wrong"] += t["proposal_right"] is False
    for c in doc["clean"]:
        out[c["building"]] |= {"fa": c["false_alarms"], "fp": c["false_proposals"]}
    return out


def score(rows: list[dict[str, int]]) -> tuple[int, int, int]:
    """No false alarm or wrong proposal first; then detections within 3 s, then right proposals."""
    return (-sum(r["fa"] + r["fp"] + r["wrong"] for r in rows), sum(r["w3"] for r in rows),
            sum(r["right"] for r in rows))


def main() -> int:
    """Run the grid, print each setting's counts, then the leave-one-log-out choice."""
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 10
    seed = int(sys.argv[2]) if len(sys.argv) > 2 else 2
    runs = []
    for change in GRID:
        _, doc = run_kidnap(DEFAULT_BENCH_LOGS, n, seed, config=replace(WatchConfig(), **change), echo=None)
        per = per_log(doc)
        runs.append((change, per))
        print(change or "default", {b: f"{r['w3']}/{r['n']} right {r['right']} wrong {r['wrong']} fa {r['fa']}"
                                    for b, r in per.items()}, flush=True)
    logs = list(runs[0][1])
    print("\nleave-one-log-out: the setting chosen on the other three logs, and what it gives on the held-out one")
    for held in logs:
        change, per = max(runs, key=lambda run: score([run[1][b] for b in logs if b != held]))
        r, d = per[held], runs[0][1][held]
        print(f"{held}: chosen {change or 'default'} -> {r['w3']}/{r['n']} within 3 s, right {r['right']}, "
              f"wrong {r['wrong']}, false alarms {r['fa']}; the default gives {d['w3']}/{d['n']}, right {d['right']}, "
              f"wrong {d['wrong']}, false alarms {d['fa']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
