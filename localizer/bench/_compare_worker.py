"""One side of ``globloc bench --against``: a process that answers localize queries over a pipe.

Run as a script (``python _compare_worker.py``) with ``PYTHONPATH`` set to the checkout
under test, so that ``import localizer`` loads *that* code; it uses only calls that
both old and new checkouts have (`load_map`, `prepare`, `read_scans`, `localize`).
It reads one JSON request per line on stdin and writes one JSON reply per line on
stdout:

- ``{"op": "map", "name": N, "yaml": PATH, "warm": SCAN_YAML}``: load and prepare a map
  once, and localize ``warm`` untimed (the first search builds the pyramids);
- ``{"op": "case", "name": N, "scan": SCAN_YAML, "T_base_lidar": [x, y, yaw] | null}``:
  localize, and reply the best pose, the wall and CPU seconds of `localize` alone, and
  the search's counters;
- ``{"op": "quit"}``.

Nothing but stdlib is imported before the first request's reply, so the parent sees a
failure to import the checkout as one error line.
"""

from __future__ import annotations

import json
import sys
import time
from typing import Any


def _serve() -> None:
    import localizer
    from localizer.api import localize
    from localizer.maps import load_map
    from localizer.prepared import prepare
    from localizer.scans import read_scans

    warm_up = getattr(localizer, "warm_up", None)
    if warm_up is not None:
        warm_up()
    maps: dict[str, Any] = {}
    _reply({"ready": True, "code": str(localizer.__file__)})
    for line in sys.stdin:
        req = json.loads(line)
        op = req.get("op")
        if op == "quit":
            return
        if op == "map":
            t0 = time.perf_counter()
            maps[req["name"]] = prepare(load_map(req["yaml"]))
            prepare_s = time.perf_counter() - t0
            if req.get("warm"):
                localize(maps[req["name"]], list(read_scans(req["warm"])))
            _reply({"ok": True, "prepare_s": prepare_s})
        elif op == "case":
            scans = list(read_scans(req["scan"]))
            mount = req.get("T_base_lidar")
            c0, t0 = time.process_time(), time.perf_counter()
            hyps = localize(maps[req["name"]], scans, T_base_lidar=tuple(mount) if mount else None)
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
            stats = hyps.stats.to_dict() if getattr(hyps, "stats", None) is not None else {}
            _reply({"pose": list(hyps.candidates[0].pose), "wall_s": wall, "cpu_s": cpu, "stats": stats})
        else:
            _reply({"error": f"unknown op {op!r}"})


_PIPE = sys.stdout  # replies only; anything the library prints goes to stderr
sys.stdout = sys.stderr


def _reply(doc: dict[str, Any]) -> None:
    _PIPE.write(json.dumps(doc, default=float, allow_nan=True) + "\n")
    _PIPE.flush()


if __name__ == "__main__":
    try:
        _serve()
    except Exception as exc:  # the parent prints it as one line
        _reply({"error": f"{type(exc).__name__}: {exc}"})
        sys.exit(1)
