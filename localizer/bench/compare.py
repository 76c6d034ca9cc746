"""``globloc bench --against OLD_CHECKOUT``: the new and an old checkout timed on the same cases.

Each side runs in its own process (`_compare_worker`, with ``PYTHONPATH`` set to its
checkout and ``NUMBA_NUM_THREADS`` to ``threads``), prepares every map once and answers
queries over a pipe. The cases go to both sides interleaved, case by case, and the side
that goes first alternates, so that a drift in the machine's load hits both alike. Only
`localize` itself is timed (in the worker), never the pipe.

The maps come from the logs as the bench builds them (``split="even"``: the map from
the even scans, queries from the odd ones), or from the other half (``"odd"``) or a
third of the scans (``"thirds"``: map from scans 0, 3, 6, ..., queries from 1, 4, 7,
...), so that a result is not tuned to four maps.

Make an old checkout with ``git worktree add /tmp/old 5efb842``; it needs no install of
its own when it has the same dependencies (``PYTHONPATH`` wins over the editable
install). It compiles its own kernels on first use (its own ``__pycache__``).
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import numpy as np

from ..errors import LocalizerError
from ..mapping import build_map
from ..maps import save_map
from ..scans import LaserScan, read_scans, to_echo_yaml
from .core import _close, building_name

SPLITS = {"even": (2, 0, 1), "odd": (2, 1, 0), "thirds": (3, 0, 1)}  # (every, map offset, query offset)
WORKER = Path(__file__).with_name("_compare_worker.py")
NEW_ROOT = Path(__file__).resolve().parents[2]


class _Side:
    """One checkout's worker process."""

    def __init__(self, label: str, root: Path, threads: int) -> None:
        env = dict(os.environ, PYTHONPATH=str(root), NUMBA_NUM_THREADS=str(threads))
        self.label = label
        self.proc = subprocess.Popen(
            [sys.executable, str(WORKER)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env,
        )
        self.code = str(self.ask(None).get("code"))

    def ask(self, request: dict[str, Any] | None) -> dict[str, Any]:
        stdin: IO[str] = self.proc.stdin  # type: ignore[assignment]
        stdout: IO[str] = self.proc.stdout  # type: ignore[assignment]
        if request is not None:
            stdin.write(json.dumps(request) + "\n")
            stdin.flush()
        line = stdout.readline()
        if not line:
            raise LocalizerError(f"{self.label} worker exited (code {self.proc.poll()}); see its stderr above")
        reply: dict[str, Any] = json.loads(line)
        if "error" in reply:
            raise LocalizerError(f"{self.label} worker: {reply['error']}")
        return reply

    def close(self) -> None:
        if self.proc.poll() is None:
            try:
                stdin: IO[str] = self.proc.stdin  # type: ignore[assignment]
                stdin.write('{"op": "quit"}\n')
                stdin.flush()
            except OSError:
                pass
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()


@dataclass
class Building:
    """Both sides' replies on one map's cases."""

    name: str
    new: list[dict[str, Any]] = field(default_factory=list)
    old: list[dict[str, Any]] = field(default_factory=list)

    def row(self) -> dict[str, Any]:
        """Medians and p90s of ``localize``'s wall time, their ratios, top-1, lookups."""
        out: dict[str, Any] = {"building": self.name, "cases": len(self.new)}
        for side in ("new", "old"):
            rows = getattr(self, side)
            wall = np.array([r["wall_s"] for r in rows]) if rows else np.full(1, math.nan)
            out[f"{side}_median_s"] = float(np.median(wall))
            out[f"{side}_p90_s"] = float(np.percentile(wall, 90))
            out[f"{side}_cpu_s"] = float(np.median([r["cpu_s"] for r in rows])) if rows else math.nan
            out[f"{side}_top1"] = sum(bool(r["top1"]) for r in rows)
            out[f"{side}_lookups"] = float(np.median([r["stats"].get("lookups", math.nan) for r in rows])) if rows \
                else math.nan
        out["median_ratio"] = out["new_median_s"] / max(out["old_median_s"], 1e-12)
        out["p90_ratio"] = out["new_p90_s"] / max(out["old_p90_s"], 1e-12)
        out["new_p90_over_median"] = out["new_p90_s"] / max(out["new_median_s"], 1e-12)
        return out


def _cases(log: Path, split: str, n_cases: int, seed: int) -> tuple[list[LaserScan], Any]:
    """The query scans of one log and the map built from its other scans."""
    every, m_off, q_off = SPLITS[split]
    scans = list(read_scans(log))
    if any(s.reference_pose is None for s in scans):
        raise LocalizerError(f"{log}: the comparison needs a logged pose with every scan")
    mapped = scans[m_off::every]
    grid = build_map(mapped, [s.reference_pose for s in mapped])  # type: ignore[misc]
    queries = scans[q_off::every]
    rng = np.random.default_rng(seed)
    picks = np.sort(rng.choice(len(queries), size=min(n_cases, len(queries)), replace=False))
    return [queries[int(i)] for i in picks], grid


def run_compare(
    old_root: Path, logs: list[Path], out_dir: Path, n_cases: int = 20, seed: int = 0,
    splits: tuple[str, ...] = ("even",), threads: int = 2, echo: bool = True,
) -> tuple[str, dict[str, Any]]:
    """Time this checkout against ``old_root`` on every log's cases, for each of ``splits``
    (`SPLITS`); the table and a JSON document.
    """
    for split in splits:
        if split not in SPLITS:
            raise LocalizerError(f"split {split!r}: pick from {', '.join(SPLITS)}")
    if not (Path(old_root) / "localizer" / "__init__.py").is_file():
        raise LocalizerError(f"{old_root}: not a globloc checkout (no localizer/__init__.py)")
    sides = [_Side("new", NEW_ROOT, threads), _Side("old", Path(old_root).resolve(), threads)]
    buildings: list[Building] = []
    try:
        with tempfile.TemporaryDirectory() as tmp:
            for split, log in ((split, log) for split in splits for log in logs):
                queries, grid = _cases(Path(log), split, n_cases, seed)
                name = f"{building_name(Path(log))} ({split})"
                map_path = save_map(grid, Path(out_dir) / f"{building_name(Path(log))}-{split}.yaml")
                files = []
                for n, scan in enumerate(queries):
                    path = Path(tmp) / f"{len(buildings)}_{n}.yaml"
                    path.write_text(to_echo_yaml(scan))
                    files.append(path)
                for side in sides:
                    side.ask({"op": "map", "name": name, "yaml": str(map_path), "warm": str(files[0])})
                building = Building(name)
                for n, (scan, path) in enumerate(zip(queries, files, strict=True)):
                    mount = list(scan.T_base_lidar) if scan.T_base_lidar is not None else None
                    for side in sides if n % 2 == 0 else sides[::-1]:
                        reply = side.ask({"op": "case", "name": name, "scan": str(path), "T_base_lidar": mount})
                        reply["top1"] = _close(reply["pose"], scan.reference_pose)  # type: ignore[arg-type]
                        getattr(building, side.label).append(reply)
                    if echo:
                        a, b = building.new[-1], building.old[-1]
                        print(f"  {name} case {n:3d}: new {a['wall_s'] * 1e3:7.1f} ms {'ok' if a['top1'] else 'MISS'}"
                              f" | old {b['wall_s'] * 1e3:7.1f} ms {'ok' if b['top1'] else 'MISS'}", flush=True)
                buildings.append(building)
    finally:
        for side in sides:
            side.close()
    rows = [b.row() for b in buildings]
    head = (f"new: {sides[0].code}\nold: {sides[1].code}\nthreads: {threads}\n\n"
            "| building | cases | new median ms | new p90 ms | old median ms | old p90 ms | median ratio "
            "| p90 ratio | new p90/median | top-1 new / old | lookups new / old (median) |\n"
            "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    lines = [head]
    for r in rows:
        lines.append(
            f"| {r['building']} | {r['cases']} | {r['new_median_s'] * 1e3:.1f} | {r['new_p90_s'] * 1e3:.1f} | "
            f"{r['old_median_s'] * 1e3:.1f} | {r['old_p90_s'] * 1e3:.1f} | {r['median_ratio']:.2f} | "
            f"{r['p90_ratio']:.2f} | {r['new_p90_over_median']:.2f} | {r['new_top1']} / {r['old_top1']} | "
            f"{r['new_lookups'] / 1e6:.1f}M / {r['old_lookups'] / 1e6:.1f}M |"
        )
    doc = {"rows": rows, "cases": {b.name: {"new": b.new, "old": b.old} for b in buildings},
           "new_code": sides[0].code, "old_code": sides[1].code, "threads": threads, "splits": list(splits)}
    return "\n".join(lines), doc
