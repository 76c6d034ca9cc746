"""Localizing from a short drive (`localizer.drive`): the corridor one scan cannot resolve.

The corridor is 60 m long with doors every 3 m on both sides; a lidar of 8 m in its
middle sees the same thing every 3 m (and turned by 180°). A 10 m drive that starts
within sight of the west end wall tells the places apart (the doors start 1 m from the
west end and end 2 m from the east end, so the ends differ).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from localizer import Settings, localize, prepare
from localizer.bench.drives import perturb_odometry
from localizer.drive import Drive, DriveConfig, DriveError, plan_drive, select_span
from localizer.errors import ConfigError
from localizer.geometry import Pose, compose, invert, wrap_angle
from localizer.maps import FREE, OCCUPIED, UNKNOWN, OccupancyMap
from localizer.model import ModelConfig, scan_points
from localizer.scans import LaserScan
from localizer.simulate import ScanSimConfig, simulate_scan

RES = 0.05
LIDAR = ScanSimConfig(n_beams=360, range_max=8.0, sigma_r=0.01, p_missing=0.0, n_obstacles=0)


def door_corridor(length_m: float = 60.0, width_m: float = 2.0, door_every_m: float = 3.0) -> OccupancyMap:
    """A corridor along x, closed at both ends, with door recesses on both walls."""
    cols, rows = int(round(length_m / RES)), int(round(width_m / RES))
    depth, door = int(round(0.5 / RES)), int(round(0.9 / RES))
    data = np.full((rows + 2 * depth + 4, cols + 4), UNKNOWN, np.int8)
    r0, c0 = depth + 2, 2
    data[r0 - 1:r0 + rows + 1, c0 - 1:c0 + cols + 1] = OCCUPIED
    data[r0:r0 + rows, c0:c0 + cols] = FREE
    for x in np.arange(1.0, length_m - 1.0, door_every_m):  # 1 m from the west end, 2 m from the east
        c = c0 + int(round(x / RES)) - door // 2
        for lo, hi in ((r0 - depth, r0), (r0 + rows, r0 + rows + depth)):
            data[lo - 1:hi + 1, c - 1:c + door + 1] = np.maximum(data[lo - 1:hi + 1, c - 1:c + door + 1], OCCUPIED)
            data[lo:hi, c:c + door] = FREE
    origin = (-c0 * RES, -r0 * RES, 0.0)  # the corridor's floor spans x 0..60, y 0..2
    return OccupancyMap(data, RES, origin)


def drive_scans(grid: OccupancyMap, start_x: float, metres: float, step: float = 0.5,
                odom_offset: Pose = (5.0, -3.0, 0.7)) -> list[LaserScan]:
    """Scans every ``step`` m along the corridor's centre line, with exact odometry in an
    odometry frame of its own (``odom_offset`` from the map)."""
    scans = []
    for k, x in enumerate(np.arange(start_x, start_x + metres + 1e-9, step)):
        pose = (float(x), 1.0, 0.02 * math.sin(k))
        scan = simulate_scan(grid, pose, LIDAR, seed=k)
        odom = compose(odom_offset, pose)
        scans.append(dataclasses.replace(scan, stamp=float(k), odom_pose=(odom[0], odom[1], wrap_angle(odom[2])),
                                         odom_source="test odometry"))
    return scans


def close(a: Pose, b: Pose, m: float = 0.25, deg: float = 3.0) -> bool:
    return math.hypot(a[0] - b[0], a[1] - b[1]) <= m and abs(wrap_angle(a[2] - b[2])) <= math.radians(deg)


@pytest.fixture(scope="module")
def corridor() -> tuple[OccupancyMap, object]:
    grid = door_corridor()
    return grid, prepare(grid)


def test_one_scan_is_ambiguous_and_the_drive_resolves_it(corridor) -> None:
    grid, prepared = corridor
    scans = drive_scans(grid, 2.0, 10.0)
    truth = scans[-1].reference_pose
    one = localize(prepared, scans[-1:])
    assert one.ambiguous  # the last scan alone: the corridor repeats every 3 m
    assert not (one.trusted and not close(one.best.pose, truth))
    hyps = localize(prepared, scans)
    assert hyps.motion is not None and hyps.motion.span_scans == len(scans)
    assert close(hyps.best.pose, truth), (hyps.best.pose, truth)
    assert hyps.trusted, (hyps.ambiguity_note, hyps.consistency_note)
    motion = hyps.to_dict()["motion"]
    assert motion["scans"] == len(scans) and motion["odometry_source"] == "test odometry"
    assert abs(motion["distance_m"] - 10.0) < 0.05


def test_noisy_odometry_still_finds_the_pose(corridor) -> None:
    grid, prepared = corridor
    scans = perturb_odometry(drive_scans(grid, 2.0, 5.0), 0.02, math.radians(1.0))
    hyps = localize(prepared, scans)
    assert hyps.motion is not None
    assert close(hyps.best.pose, scans[-1].reference_pose)


def test_odometry_far_off_is_refused_or_flagged_never_confidently_wrong(corridor) -> None:
    grid, prepared = corridor
    scans = perturb_odometry(drive_scans(grid, 2.0, 10.0), 0.3, math.radians(10.0))
    try:
        hyps = localize(prepared, scans)
    except DriveError as err:
        assert "odometry" in str(err)
        return
    assert not hyps.trusted or close(hyps.best.pose, scans[-1].reference_pose)


def test_a_standing_robot_with_odometry_is_searched_as_today(corridor) -> None:
    grid, prepared = corridor
    base = drive_scans(grid, 10.0, 0.0)[0]
    still = [dataclasses.replace(base, ranges=base.ranges + 0.001 * k, stamp=float(k)) for k in range(3)]
    bare = [dataclasses.replace(s, odom_pose=None, odom_source="") for s in still]
    a, b = localize(prepared, still), localize(prepared, bare)
    assert a.motion is None and b.motion is None
    assert [c.pose for c in a.candidates] == [c.pose for c in b.candidates]
    assert plan_drive(still, ModelConfig()) is None


def test_a_drive_without_odometry_is_flagged_moved(corridor) -> None:
    grid, prepared = corridor
    scans = [dataclasses.replace(s, odom_pose=None) for s in drive_scans(grid, 5.0, 3.0, step=1.5)]
    hyps = localize(prepared, scans)
    assert hyps.motion is None and hyps.moved and not hyps.trusted


def test_stationary_forces_stacking(corridor) -> None:
    grid, prepared = corridor
    scans = drive_scans(grid, 5.0, 3.0, step=1.5)
    hyps = localize(prepared, scans, Settings.from_options(drive_stationary=True))
    assert hyps.motion is None and hyps.moved


@pytest.mark.parametrize(("config", "words"), [
    (DriveConfig(max_distance_m=4.0), "m long, more than the 4 m"),
    (DriveConfig(max_turn=math.radians(1.0)), "turns"),
    (DriveConfig(max_duration_s=3.0), "lasts"),
])
def test_a_drive_beyond_the_limits_is_refused_with_the_reason(corridor, config: DriveConfig, words: str) -> None:
    grid, _ = corridor
    scans = drive_scans(grid, 2.0, 5.0)
    with pytest.raises(DriveError, match=words):
        plan_drive(scans, ModelConfig(), config=config)


def test_the_drive_is_in_the_frame_of_its_last_scan(corridor) -> None:
    grid, _ = corridor
    scans = drive_scans(grid, 2.0, 4.0, step=1.0)
    drive = plan_drive(scans, ModelConfig())
    assert isinstance(drive, Drive)
    assert drive.poses[-1] == (0.0, 0.0, 0.0)
    for scan, pose in zip(drive.scans, drive.poses, strict=True):  # truth, seen from the last scan
        want = compose(invert(scans[-1].reference_pose), scan.reference_pose)
        assert close(pose, want, 0.1, 1.5)
    pts = scan_points(drive.scans, ModelConfig(), None, drive.poses)
    assert np.isfinite(pts.xy).all() and len(pts) > 360


def test_many_scans_are_thinned_evenly_keeping_the_last(corridor) -> None:
    grid, _ = corridor
    scans = drive_scans(grid, 2.0, 10.0, step=0.25)
    drive = plan_drive(scans, ModelConfig(), config=DriveConfig(max_scans=6))
    assert drive is not None and len(drive.scans) <= 6 and drive.scans[-1] is scans[-1]
    assert drive.span_scans == len(scans)


def test_select_span() -> None:
    scans = [LaserScan(np.ones(4), 0.0, 0.1, 0.1, 10.0, stamp=float(k)) for k in range(10)]
    assert [s.stamp for s in select_span(scans, 3, 5)] == [2.0, 3.0, 4.0]
    assert [s.stamp for s in select_span(scans, seconds=2.5)] == [7.0, 8.0, 9.0]
    for first, last in ((0, 3), (5, 4), (1, 11)):
        with pytest.raises(DriveError, match="not within the 10 scans"):
            select_span(scans, first, last)
    for bad in (math.nan, -1.0, 0.0, math.inf):
        with pytest.raises(DriveError, match="positive number"):
            select_span(scans, seconds=bad)


@pytest.mark.parametrize("bad", [{"max_distance_m": -1.0}, {"max_distance_m": math.nan}, {"max_scans": 1},
                                 {"min_overlap": 2.0}, {"correction_per_m": 1e300}])
def test_drive_config_refuses_bad_values(bad: dict[str, float]) -> None:
    with pytest.raises(ConfigError):
        DriveConfig(**bad)  # type: ignore[arg-type]


def robotlaser_log(scans: list[LaserScan]) -> str:
    """The scans as a CARMEN log of ROBOTLASER1 lines whose robot pose is their odometry."""
    lines = []
    for k, s in enumerate(scans):
        r = " ".join(f"{v:.3f}" if np.isfinite(v) else "0.0" for v in s.ranges)
        odom = " ".join(repr(float(v)) for v in s.odom_pose)  # type: ignore[union-attr]
        fov = s.angle_increment * len(s.ranges)
        lines.append(f"ROBOTLASER1 0 {s.angle_min!r} {fov!r} {s.angle_increment!r} {s.range_max!r} 0.01 0 "
                     f"{len(s.ranges)} {r} 0 {odom} {odom} 0.0 0.0 0.5 0.3 0.0 {k + 100.0!r} host {k + 100.0!r}")
    return "\n".join(lines) + "\n"


def test_cli_searches_a_log_with_odometry_as_a_drive(corridor, tmp_path, capsys) -> None:
    import json

    from localizer.cli import main
    from localizer.maps import save_map

    grid, _ = corridor
    map_path = save_map(grid, tmp_path / "corridor.yaml")
    scans = drive_scans(grid, 2.0, 10.0)
    log = tmp_path / "drive.log"
    log.write_text(robotlaser_log(scans))
    assert main(["localize", "--map", str(map_path), "--scan", str(log), "--json", "--no-cache"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["motion"]["scans"] == len(scans) and abs(doc["motion"]["distance_m"] - 10.0) < 0.05
    assert doc["motion"]["odometry_source"] == "the ROBOTLASER1 lines' robot pose"
    assert close(tuple(doc["candidates"][0][k] for k in ("x", "y", "yaw")), scans[-1].reference_pose)
    assert main(["localize", "--map", str(map_path), "--scan", str(log), "--no-cache", "--span", "19", "21"]) == 0
    out = capsys.readouterr().out
    assert "drive: 3 scans over 1.0 m" in out
    assert main(["localize", "--map", str(map_path), "--scan", str(log), "--no-cache", "--stationary", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["motion"] is None and doc["moved"]
    for bad, words in ((["--span", "0", "3"], "not within the 21 scans"), (["--last-seconds", "nan"], "positive"),
                       (["--last-seconds", "1e300", "--max-scans", "5"], "more than 5")):
        assert main(["localize", "--map", str(map_path), "--scan", str(log), "--no-cache", *bad]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and words in err, err


def test_perturb_odometry_scales_steps_and_drifts_the_heading() -> None:
    from localizer.drive import odometry_distance

    straight = [LaserScan(np.ones(4), 0.0, 0.1, 0.1, 10.0, stamp=float(k), odom_pose=(float(k), 0.0, 0.0))
                for k in range(6)]
    scaled = perturb_odometry(straight, 0.1, 0.0)
    assert odometry_distance(scaled) == pytest.approx(5.5)
    drifted = perturb_odometry(straight, 0.0, math.radians(1.0))
    assert drifted[-1].odom_pose[2] == pytest.approx(math.radians(5.0))
    assert odometry_distance(drifted) == pytest.approx(5.0)


def test_the_drive_bench_row_and_table() -> None:
    from localizer.bench.drives import SpanResult, drive_row, format_drive_table

    ways = ("first", "single", "drive", "noisy", "drift")
    first = dict(zip(ways, ("wrong-flagged", "right", "right", "right", "refused"), strict=True))
    second = dict(zip(ways, ("right", "right-flagged", "right", "wrong", "wrong"), strict=True))
    spans = [SpanResult(1, 3, 3.0, first, dict.fromkeys(ways, 0.5), dict.fromkeys(ways, 0.6)),
             SpanResult(3, 4, 4.0, second, dict.fromkeys(ways, 0.5) | {"drive": 0.75}, dict.fromkeys(ways, 0.6))]
    row = drive_row("test", spans)
    assert row["drive_top1"] == 1.0 and row["noisy_top1"] == 0.5 and row["first_hard"] == 1 and row["hard_fixed"] == 1
    assert row["drift_refused"] == 1 and row["drift_confidently_wrong"] == 1
    assert row["ratio"] == pytest.approx(0.625 / 0.5)
    assert "| test | 2 | 100.0% | 100.0% | 50.0% | 1 → 1 |" in format_drive_table([row])


def _garbled(scan: LaserScan, rng: np.random.Generator, share: float = 0.4) -> LaserScan:
    ranges = scan.ranges.copy()
    hit = rng.random(len(ranges)) < share
    ranges[hit] = rng.uniform(0.3, LIDAR.range_max, hit.sum())
    return dataclasses.replace(scan, ranges=ranges)


def test_a_drive_is_judged_consistent_by_its_last_scan_at_the_answer(corridor) -> None:
    """The map's profile (and the global rule) judge single scans at their pose; a drive's
    other scans add its registration error, so the verdict reads the last scan alone, at #1:
    garbled early scans do not make a right drive inconsistent, a garbled last scan does."""
    grid, prepared = corridor
    rng = np.random.default_rng(3)
    clean = drive_scans(grid, 2.0, 10.0)
    early = [_garbled(s, rng) if k < 12 else s for k, s in enumerate(clean)]
    hyps = localize(prepared, early)
    assert hyps.motion is not None and close(hyps.best.pose, clean[-1].reference_pose)
    assert hyps.judged is not None and hyps.judged.inlier_fraction > hyps.best.inlier_fraction
    assert hyps.consistent, hyps.consistency_note
    assert hyps.to_dict()["consistency_judged_on"] == "the drive's last scan at #1"
    late = [*clean[:-1], _garbled(clean[-1], rng, 0.5)]
    worse = localize(prepared, late)
    assert worse.judged is not None and worse.judged.inlier_fraction < 0.6 < worse.best.inlier_fraction
    assert not worse.consistent and "few_inliers" in {r.code for r in worse.consistency_reasons}
    still = localize(prepared, clean[-1:])
    assert still.judged is None and still.to_dict()["consistency_judged_on"] == "#1"
