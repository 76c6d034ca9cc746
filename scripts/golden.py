"""Record or check search results bit for bit, so that a refactor can prove it changed nothing.

The cases are those of ``globloc bench`` (the four shared logs: map from the even scans,
20 seeded random odd scans written as echo YAML and read back; the two shared simulated
maps: 20 ray-cast scans each). For every case it stores, as ``float.hex``:

- the default search (branch and bound): every candidate's pose, cost, probability,
  inlier fraction and covariance, the ambiguity flag, and the search counters;
- the seed's grid method on the first 5 cases of each map;
- the Gaussian and mixture losses on the first 3 cases of each map;
- `refine_pose` from the logged pose, on every case.

Usage::

    .venv/bin/python scripts/golden.py record golden.json   # before a change
    .venv/bin/python scripts/golden.py check golden.json    # after it: lists every difference

Needs ``../shared/data``. ``check`` exits with 1 when anything differs.
"""

from __future__ import annotations

import json
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from localizer import Settings, load_map, localize, prepare, refine_pose  # noqa: E402
from localizer.mapping import build_map  # noqa: E402
from localizer.maps import save_map  # noqa: E402
from localizer.scans import LaserScan, read_scans  # noqa: E402
from localizer.scans.echo import to_echo_yaml  # noqa: E402
from localizer.simulate import random_free_poses, simulate_scan  # noqa: E402

SHARED = ROOT.parent / "shared" / "data"
LOGS = [SHARED / "logs" / "radish_gmapping_corrected" / f"{n}-corrected.log.gz"
        for n in ("intel", "aces", "csail", "freiburg-079")]
SIM_MAPS = [SHARED / "maps" / "mit_building_31" / "building_31.yaml", SHARED / "maps" / "nav2_depot" / "depot.yaml"]
N_CASES, N_GRID, N_LOSS, SEED = 20, 5, 3, 0


def _hex(value: Any) -> Any:
    """Floats (and nested lists of them) as exact hex strings."""
    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, (list, tuple, np.ndarray)):
        return [_hex(v) for v in value]
    if isinstance(value, (int, np.integer)):
        return int(value)
    return float(value).hex()


def _hyps(hyps: Any) -> dict[str, Any]:
    return {
        "candidates": [
            {"pose": _hex(c.pose), "cost": _hex(c.cost), "probability": _hex(c.probability),
             "inlier_fraction": _hex(c.inlier_fraction),
             "covariance": _hex(None if c.covariance is None else np.asarray(c.covariance).tolist())}
            for c in hyps.candidates
        ],
        "ambiguous": hyps.ambiguous,
        "stats": {k: _hex(v) for k, v in sorted(hyps.stats.to_dict().items())},
    }


def _cases(tmp: Path) -> Iterator[tuple[str, Any, list[LaserScan], Any, Any]]:
    """``(case id, map, user scans, lidar mount, truth)`` in bench order."""
    for log in LOGS:
        scans = list(read_scans(log))
        even, odd = scans[0::2], scans[1::2]
        grid = load_map(save_map(build_map(even, [s.reference_pose for s in even]), tmp / f"{log.stem}.yaml"))
        rng = np.random.default_rng(SEED)
        picks = np.sort(rng.choice(len(odd), size=min(N_CASES, len(odd)), replace=False))
        for i in picks:
            scan = odd[int(i)]
            case_id = f"{log.name}#{2 * int(i) + 1}"
            yield case_id, grid, _echo_round_trip(scan, tmp), scan.T_base_lidar, scan.reference_pose
    for map_path in SIM_MAPS:
        grid = load_map(map_path)
        for n, pose in enumerate(random_free_poses(grid, N_CASES, seed=SEED)):
            scan = simulate_scan(grid, pose, seed=SEED * 100_003 + n)
            yield f"{map_path.name}#{n}", grid, _echo_round_trip(scan, tmp), scan.T_base_lidar, pose


def _echo_round_trip(scan: LaserScan, tmp: Path) -> list[LaserScan]:
    path = tmp / "scan.yaml"
    path.write_text(to_echo_yaml(scan))
    return list(read_scans(path))


def record() -> dict[str, Any]:
    """Every result of every case, keyed by case id."""
    out: dict[str, Any] = {}
    prepared_for: dict[int, Any] = {}
    per_map: dict[int, int] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for case_id, grid, scans, mount, truth in _cases(Path(tmp)):
            key = id(grid)
            if key not in prepared_for:
                prepared_for.clear()
                prepared_for[key] = prepare(grid)
            prepared = prepared_for[key]
            n = per_map.get(key, 0)
            per_map[key] = n + 1
            entry = {"bnb": _hyps(localize(prepared, scans, T_base_lidar=mount))}
            if n < N_GRID:
                entry["grid"] = _hyps(localize(prepared, scans, Settings.from_options(method="grid"),
                                               T_base_lidar=mount))
            if n < N_LOSS:
                for loss in ("gaussian", "mixture"):
                    entry[loss] = _hyps(localize(prepared, scans, Settings.from_options(loss=loss),
                                                 T_base_lidar=mount))
            manual = refine_pose(prepared, scans, tuple(truth), T_base_lidar=mount)
            entry["manual"] = {"pose": _hex(manual.pose), "cost": _hex(manual.cost),
                               "covariance": _hex(None if manual.covariance is None else manual.covariance.tolist())}
            out[case_id] = entry
            print(f"  {case_id}", flush=True)
    return out


def _diff(a: Any, b: Any, path: str, found: list[str]) -> None:
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b)):
            if k not in a or k not in b:
                found.append(f"{path}/{k}: only in {'new' if k in b else 'recorded'}")
            else:
                _diff(a[k], b[k], f"{path}/{k}", found)
    elif isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        for k, (x, y) in enumerate(zip(a, b, strict=True)):
            _diff(x, y, f"{path}[{k}]", found)
    elif a != b:
        found.append(f"{path}: recorded {a!r}, now {b!r}")


def main(argv: list[str]) -> int:
    """``record FILE`` or ``check FILE``."""
    if len(argv) != 2 or argv[0] not in ("record", "check"):
        print(__doc__)
        return 2
    if not SHARED.is_dir():
        print(f"golden: {SHARED} is absent", file=sys.stderr)
        return 2
    target = Path(argv[1])
    now = record()
    if argv[0] == "record":
        target.write_text(json.dumps(now, indent=0, sort_keys=True))
        print(f"recorded {len(now)} cases in {target}")
        return 0
    found: list[str] = []
    _diff(json.loads(target.read_text()), json.loads(json.dumps(now)), "", found)
    for line in found:
        print(line)
    print(f"{len(now)} cases, {len(found)} differences")
    return 1 if found else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
