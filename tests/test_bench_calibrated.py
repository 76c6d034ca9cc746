"""``globloc bench --calibrated`` end to end on two small synthetic buildings (issue 17):
the before/after table, the leave-one-building-out checks and the held-out drives run and
count what they say; the real-log figures are docs/calibration.md's, from the bench itself."""

from __future__ import annotations

import math
from pathlib import Path

from localizer.bench.calibrated import format_lobo, run_calibrated

from .synth import corridor_map, raycast, room_map


def _flaser_log(path: Path, grid, poses) -> Path:
    """A CARMEN log: one FLASER line per pose, its corrected pose and odometry both at the pose."""
    lines = []
    for k, (x, y, t) in enumerate(poses):
        scan = raycast(grid, (x, y, t), n_beams=181, fov=math.pi, noise=0.01, seed=k)
        ranges = " ".join(f"{v:.3f}" if math.isfinite(v) else "81.91" for v in scan.ranges)
        lines.append(f"FLASER 181 {ranges} {x} {y} {t} {x} {y} {t} {0.2 * k:.1f} host {0.2 * k:.1f}")
    path.write_text("\n".join(lines) + "\n")
    return path


def test_the_calibrated_bench_runs_on_two_buildings(tmp_path):
    room = room_map()
    hall = corridor_map(12.0, 3.0)
    room_poses = [(1.0 + 0.1 * k, 1.5 + 0.03 * k, 0.05 * k) for k in range(70)]
    hall_poses = [(1.0 + 0.15 * k, 1.5, 0.02 * k) for k in range(70)]
    logs = [_flaser_log(tmp_path / "room-corrected.log", room, room_poses),
            _flaser_log(tmp_path / "hall-corrected.log", hall, hall_poses)]
    text, doc = run_calibrated(logs, n_cases=3, n_cross=2, n_calibrate=20, echo=None, n_drives=1)
    rows = {(r["building"], r["when"]): r for r in doc["rows"]}
    assert set(rows) >= {("room", "before"), ("room", "after"), ("all", "after")}
    assert rows[("all", "after")]["cases"] == rows[("all", "before")]["cases"] == 6
    assert rows[("all", "after")]["cross"] == 4
    assert rows[("all", "after")]["top1"] == rows[("all", "before")]["top1"]  # the search does not read the profile
    assert [r["building"] for r in doc["lobo"]] == ["room", "hall"] and all("margin" in r for r in doc["lobo"])
    assert all("min_p1" in r for r in doc["lobo_p1"])
    drives = {(r["building"], r["when"]): r for r in doc["drives"]}
    assert drives[("all", "after")]["drives"] == 4  # one span per log, with the log's and with noisy odometry
    assert "held-out drives" in text and "p1 floor chosen by the others" in text
    assert format_lobo(doc["lobo_p1"], "min_p1").count("\n") == 3
