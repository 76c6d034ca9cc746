import gzip
import math
from pathlib import Path

import numpy as np
import pytest

from localizer.bench import bench_log, building_name, format_table
from localizer.maps import load_map

from .synth import raycast, room_map

SHARED_LOGS = Path(__file__).resolve().parents[2] / "shared" / "data" / "logs"


def _write_flaser_log(path: Path, n_scans: int = 24) -> None:
    """A CARMEN log of a robot driving around the synthetic room (181 beams over 180°)."""
    grid = room_map()
    rng = np.random.default_rng(5)
    lines = ["PARAM robot_frontlaser_offset 0.0 nohost 0"]
    for k in range(n_scans):
        pose = (rng.uniform(1.0, 5.5), rng.uniform(0.8, 5.0), rng.uniform(-math.pi, math.pi))
        scan = raycast(grid, pose, n_beams=181, fov=math.pi * 181 / 180, range_max=8.0, noise=0.005, seed=k)
        ranges = np.where(np.isfinite(scan.ranges), scan.ranges, 8.0)
        x, y, th = pose
        fields = " ".join(f"{r:.3f}" for r in ranges)
        lines.append(f"FLASER 181 {fields} {x:.4f} {y:.4f} {th:.5f} {x:.4f} {y:.4f} {th:.5f} {k}.0 pippo {k}.0")
    with gzip.open(path, "wt") as f:
        f.write("\n".join(lines) + "\n")


def test_bench_on_a_synthetic_log_builds_saves_and_localizes(tmp_path):
    log = tmp_path / "room-corrected.log.gz"
    _write_flaser_log(log)
    result = bench_log(log, tmp_path / "out", n_cases=3, echo=False)
    assert result.name == "room"
    assert load_map(result.map_path).occupied.any()  # the saved map opens as a user's map
    row = result.row()
    assert row["cases"] == 3
    assert row["top1"] >= 2 / 3 and row["top5"] >= row["top1"]
    assert "| room |" in format_table([row])


def test_building_name():
    assert building_name(Path("intel-corrected.log.gz")) == "intel"
    assert building_name(Path("csail.log")) == "csail"


@pytest.mark.skipif(not SHARED_LOGS.is_dir(), reason="../shared/data is absent")
def test_bench_on_the_real_intel_log(tmp_path):
    log = SHARED_LOGS / "radish_gmapping_corrected" / "intel-corrected.log.gz"
    row = bench_log(log, tmp_path, n_cases=3, echo=False).row()
    assert row["top1"] == 1.0 and row["label_noise"] == 0
