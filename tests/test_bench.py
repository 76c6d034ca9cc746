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


# --- the variants (issue 8) ----------------------------------------------------------------


def test_the_corruptions_do_what_their_names_say():
    from localizer.bench.variants import CLUTTER_SHARE, clutter, narrow, standing

    grid = room_map()
    scan = raycast(grid, (3.0, 2.5, 0.3), n_beams=360)
    rng = np.random.default_rng(0)
    short = clutter(scan, rng)
    changed = short.ranges != scan.ranges
    assert abs(changed.sum() / (scan.valid & (scan.ranges > 0.35)).sum() - CLUTTER_SHARE) < 0.01
    assert np.all(short.ranges[changed] < scan.ranges[changed])  # only ever shorter: people, boxes
    kept = narrow(scan).valid
    assert abs(kept.sum() - 90) <= 1 and np.all(np.abs(scan.angles[kept]) <= math.radians(45) + 1e-9)
    copies = standing(scan, rng)
    assert len(copies) == 3 and all(c.ranges.shape == scan.ranges.shape for c in copies)


def test_a_forgotten_mount_is_scored_against_the_pose_it_implies():
    from localizer.bench.variants import _mount_variant
    from localizer.geometry import compose

    scan = raycast(room_map(), (3.0, 2.5, 0.3))
    scan = scan.__class__(**{**vars(scan), "reference_pose": (3.0, 2.5, 0.3)})
    wrong, implied = _mount_variant(scan, (0.3, 0.0, 0.0))
    # the lidar is where it was: implied base ∘ given mount = true base ∘ true mount
    lidar = compose(implied, wrong.T_base_lidar)
    assert np.allclose(lidar, (3.0, 2.5, 0.3), atol=1e-12)
    assert math.hypot(implied[0] - 3.0, implied[1] - 2.5) == pytest.approx(0.3)


def test_moving_windows_are_the_stacks_whose_logged_pose_moved():
    from localizer.bench.variants import moving_windows

    base = raycast(room_map(), (3.0, 2.5, 0.3))
    poses = [(3.0, 2.5, 0.3), (3.05, 2.5, 0.3), (3.1, 2.5, 0.3), (3.6, 2.5, 0.3), (3.6, 2.5, 0.3)]
    scans = [base.__class__(**{**vars(base), "reference_pose": p}) for p in poses]
    assert moving_windows(scans) == [1, 2]


def test_variant_rows_count_confidently_wrong_and_right_but_flagged():
    from localizer.bench.variants import VariantBench, VariantCase, format_variants, variant_rows

    def case(variant, expect, right, ambiguous=False, consistent=True):
        return VariantCase("b", variant, 0, expect, (0.0, 0.0, 0.0), False, right, right, ambiguous, consistent,
                           False, [], 0.1, 0.2, (0.01, 0.0, 0.0), [[1e-4, 0, 0], [0, 1e-4, 0], [0, 0, 1e-6]], 1.0, 0.0)

    bench = VariantBench([case("clean", "pose", True), case("clean", "pose", True, ambiguous=True),
                          case("clean", "pose", False), case("cross", "inconsistent", False, consistent=False),
                          case("cross", "inconsistent", False)])
    rows = {r["variant"]: r for r in variant_rows(bench)}
    assert rows["clean"]["top1"] == pytest.approx(2 / 3) and rows["clean"]["confidently_wrong"] == 1
    assert rows["clean"]["right_flagged"] == pytest.approx(0.5)
    assert rows["cross"]["confidently_wrong"] == 1 and rows["cross"]["inconsistent"] == pytest.approx(0.5)
    assert math.isnan(rows["cross"]["right_flagged"]) and math.isnan(rows["cross"]["top1"])
    assert "| b | cross | 2 | - |" in format_variants(list(rows.values()))


def test_bench_variants_rejects_an_unknown_name(capsys):
    from localizer.cli import main

    assert main(["bench", "--variants", "clean,rain", "--log", __file__]) == 2
    err = capsys.readouterr().err
    assert "unknown rain" in err and len(err.strip().splitlines()) == 1


def test_bench_json_holds_every_case_and_row(tmp_path, capsys):
    import json

    from localizer.cli import main

    log = tmp_path / "room-corrected.log.gz"
    _write_flaser_log(log)
    out = tmp_path / "bench.json"
    assert main(["bench", "--log", str(log), "--cases", "2", "--out-dir", str(tmp_path / "maps"),
                 "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc["rows"][0]["building"] == "room" and doc["rows"][0]["cases"] == 2
    assert len(doc["cases"]["room"]) == 2 and {"truth", "best", "timing", "top1"} <= set(doc["cases"]["room"][0])
    assert "| room |" in capsys.readouterr().out
