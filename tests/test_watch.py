"""The lost-robot watchdog (issue 21, replay core): a right pose stays tracking (driving,
standing still, people in view), a shifted one turns lost and gets the right proposal, a
symmetric map never gets one; ``globloc watch`` refuses bad input in one line."""

from __future__ import annotations

import dataclasses
import gzip
import math
from pathlib import Path

import numpy as np
import pytest

from localizer.calibrate import calibrate_map
from localizer.cli import main
from localizer.errors import ConfigError
from localizer.maps import load_map, save_map
from localizer.prepared import prepare
from localizer.scans import LaserScan
from localizer.watch import WatchConfig, Watchdog, replay_clock
from localizer.watch_limits import MIN_THRESHOLD, thresholds

from .synth import raycast, room_map, write_carmen

POSES = [(1.0 + 0.37 * k % 8.0, 1.0 + (0.53 * k) % 4.0, (0.7 * k) % 6.0 - 3.0) for k in range(24)]
PATH = [(2.0 + 0.25 * k, 2.5 + 0.05 * k, 0.1 + 0.02 * k) for k in range(24)]  # a drive across the room


def _scan(grid, pose, seed, fov=2 * math.pi) -> LaserScan:
    return dataclasses.replace(raycast(grid, pose, n_beams=180, fov=fov, noise=0.01, seed=seed),
                               reference_pose=pose, odom_pose=pose, stamp=float(seed))


def _site(pillar: bool):
    grid = room_map(pillar=pillar)
    prepared = prepare(grid)
    scans = [_scan(grid, p, k) for k, p in enumerate(POSES)]
    return grid, prepared, calibrate_map(prepared, scans, source="room log", n_scans=20, n_global=3)


@pytest.fixture(scope="module")
def room():
    return _site(pillar=True)


def _people(scan: LaserScan, rng: np.random.Generator, share: float = 0.1) -> LaserScan:
    """A few beams cut short by people standing near the robot."""
    ranges = scan.ranges.copy()
    hit = rng.random(len(ranges)) < share
    ranges[hit] = rng.uniform(0.4, 1.2, hit.sum())
    return dataclasses.replace(scan, ranges=ranges)


def test_a_right_pose_stays_tracking_driving_standing_and_among_people(room):
    grid, prepared, profile = room
    rng = np.random.default_rng(1)
    dog = Watchdog(prepared, profile)
    for k, pose in enumerate(PATH):
        step = dog.step(_scan(grid, pose, 100 + k), pose, pose, float(k))
        assert step.state == "tracking", step.reason
    still = PATH[-1]
    for k in range(40):  # standing still, a new noisy scan each time, people walking by in some
        scan = _scan(grid, still, 200 + k)
        step = dog.step(_people(scan, rng) if k >= 10 else scan, still, still, 30.0 + k)
        assert step.state == "tracking", step.reason
        assert step.proposal is None
    assert dog.statistic < dog.limits.threshold * dog.config.doubtful_share


def test_a_shifted_pose_turns_lost_within_a_few_scans_and_gets_the_right_proposal(room):
    grid, prepared, profile = room
    dog = Watchdog(prepared, profile)
    states = []
    proposal = None
    for k, pose in enumerate(PATH):
        stack = pose if k < 6 else (pose[0] + 3.0, pose[1] - 1.0, pose[2] + 1.5)  # the stack is lost from scan 6
        step = dog.step(_scan(grid, pose, 300 + k), stack, pose, float(k))
        states.append(step.state)
        if step.proposal is not None:
            proposal, truth = step.proposal, pose
            break
    assert states[:6] == ["tracking"] * 6
    assert "lost" in states[6:9], states
    assert proposal is not None
    assert math.hypot(proposal.pose[0] - truth[0], proposal.pose[1] - truth[1]) <= 0.25
    assert abs(math.remainder(proposal.pose[2] - truth[2], 2 * math.pi)) <= math.radians(3.0)


def test_the_hold_off_allows_one_proposal_at_a_time(room):
    grid, prepared, profile = room
    dog = Watchdog(prepared, profile, WatchConfig(hold_off_s=1000.0))
    proposals = 0
    for k, pose in enumerate(PATH[:14]):
        stack = (pose[0] + 3.0, pose[1] - 1.0, pose[2] + 1.5)  # never corrected
        step = dog.step(_scan(grid, pose, 400 + k), stack, pose, float(k))
        proposals += step.proposal is not None
    assert proposals == 1
    assert "held off" in step.reason


def test_a_symmetric_room_never_gets_a_proposal():
    grid, prepared, profile = _site(pillar=False)  # a bare rectangle: each pose has a twin turned by 180°
    dog = Watchdog(prepared, profile)
    seen = set()
    for k in range(12):
        pose = (3.0 + 0.2 * k, 2.0, 0.3)
        step = dog.step(_scan(grid, pose, 500 + k), (6.5, 4.5, 2.0), pose, float(k))
        seen.add(step.state)
        assert step.proposal is None, step.reason
    assert "lost" in seen


def test_the_rate_bound_scores_a_few_scans_a_second(room):
    grid, prepared, profile = room
    dog = Watchdog(prepared, profile, WatchConfig(rate_hz=2.0))
    scan = _scan(grid, PATH[0], 1)
    scored = sum(dog.step(scan, PATH[0], PATH[0], 0.1 * k).scored for k in range(20))  # 10 Hz for 2 s
    assert scored == 4


def test_one_glitched_scan_is_a_doubt_not_a_lost_robot(room):
    """A scan half of whose beams are garbage scores far past h alone; with no trusted answer
    elsewhere it stays doubtful (one scan is not enough), and the next scans clear it."""
    grid, prepared, profile = room
    dog = Watchdog(prepared, profile, WatchConfig(threshold=6.0))
    rng = np.random.default_rng(7)
    states = []
    for k, pose in enumerate(PATH[:10]):
        scan = _scan(grid, pose, 600 + k)
        if k == 4:
            ranges = scan.ranges.copy()
            ranges[::2] = rng.uniform(0.2, scan.range_max, len(ranges[::2]))
            scan = dataclasses.replace(scan, ranges=ranges)
        step = dog.step(scan, pose, pose, float(k))
        states.append(step.state)
        if k == 4:
            assert step.score > 6.0 + dog.limits.drift, step.reason
            assert step.state == "doubtful" and step.proposal is None, step.reason
            assert step.statistic == pytest.approx(6.0 - dog.limits.drift)
    assert "lost" not in states and states[-1] == "tracking", states


def test_a_search_can_run_outside_step_and_its_proposal_is_carried_forward(room):
    """``step(search=False)`` hands the search over (a live node runs it in a worker thread);
    `resolve` takes the answer back; the proposal is carried by odometry to a later scan."""
    from localizer.geometry import compose, invert

    grid, prepared, profile = room
    dog = Watchdog(prepared, profile)
    request = None
    for k, pose in enumerate(PATH[:12]):
        stack = pose if k < 4 else (pose[0] + 3.0, pose[1] - 1.0, pose[2] + 1.5)
        step = dog.step(_scan(grid, pose, 700 + k), stack, pose, float(k), search=False)
        assert step.proposal is None and not step.searched
        if step.request is not None:
            request, truth = step.request, pose
            break
    assert request is not None and request.scans and request.stack_pose != truth
    proposal, what = dog.resolve(request, dog.search(request))
    assert proposal is not None, what
    assert dog.state == "lost" and dog.statistic >= dog.limits.threshold
    assert math.hypot(proposal.pose[0] - truth[0], proposal.pose[1] - truth[1]) <= 0.25
    later = PATH[k + 3]
    carried = proposal.carried_to(later)  # the odometry here is the true path
    want = compose(proposal.pose, compose(invert(truth), later))
    assert carried == pytest.approx(want) and math.hypot(carried[0] - later[0], carried[1] - later[1]) <= 0.3
    assert proposal.carried_to(None) == proposal.pose


def test_a_search_resolved_after_later_scans_judges_them_too(room):
    """Live, scans are scored while a search runs: a confirmation takes back only the evidence
    it covered, and no proposal is made once the stack's pose fits again meanwhile."""
    grid, prepared, profile = room
    lost_from = 4
    dog = Watchdog(prepared, profile)
    request = None
    for k, pose in enumerate(PATH[:lost_from + 4]):
        stack = pose if k < lost_from else (pose[0] + 3.0, pose[1] - 1.0, pose[2] + 1.5)
        step = dog.step(_scan(grid, pose, 800 + k), stack, pose, float(k), search=False, in_flight=request is not None)
        request = request or step.request
    assert request is not None and dog.statistic > request.statistic
    # the stack is set right before the answer arrives: several right scans bring the pose back to tracking
    for k in range(lost_from + 4, lost_from + 14):
        dog.step(_scan(grid, PATH[k], 800 + k), PATH[k], PATH[k], float(k), search=False, in_flight=True)
    assert dog.state == "tracking"
    proposal, what = dog.resolve(request, dog.search(request))
    assert proposal is None and "fits again" in what and dog.state == "tracking"
    # a confirmation of an early doubt takes back only what the search covered
    dog2 = Watchdog(prepared, profile)
    dog2.statistic, dog2.state = 5.0, "doubtful"
    early = dataclasses.replace(request, stack_pose=PATH[lost_from], statistic=3.0, stamp=0.0)
    dog2._last_scored = 10.0
    confirm = dog2.search(early)
    assert confirm.trusted
    assert dog2.resolve(early, confirm)[0] is None and dog2.statistic == pytest.approx(2.0)


def test_a_clock_that_goes_back_starts_the_window_over(room):
    grid, prepared, profile = room
    dog = Watchdog(prepared, profile)
    for k, pose in enumerate(PATH[:6]):
        dog.step(_scan(grid, pose, 900 + k), pose, pose, 100.0 + k)
    dog.step(_scan(grid, PATH[0], 950), PATH[0], PATH[0], 0.0)
    assert [k.stamp for k in dog._recent] == [0.0]


def test_the_thresholds_state_the_false_alarm_rate_asked_for(room):
    _, _, profile = room
    lim = thresholds(profile, WatchConfig(false_alarms_per_hour=0.05))
    assert lim.theta > 0
    assert lim.false_alarms_per_hour == pytest.approx(0.05) or lim.threshold == MIN_THRESHOLD
    assert lim.false_alarms_per_hour == pytest.approx(3.0 * 3600 * math.exp(-lim.theta * lim.threshold))
    higher = thresholds(profile, WatchConfig(threshold=lim.threshold + 5))
    assert higher.false_alarms_per_hour < lim.false_alarms_per_hour
    with pytest.raises(ConfigError):
        WatchConfig(drift=5.0, cap=4.0)
    with pytest.raises(ConfigError):
        WatchConfig(rate_hz=0.0)


def test_a_clock_that_does_not_advance_is_made_up_and_said_so():
    scans = [LaserScan(np.ones(4), 0.0, 0.1, 0.1, 10.0, stamp=1.13486e9) for _ in range(3)]
    t, note = replay_clock(scans)
    assert list(t) == [0.0, 2.0, 4.0] and "made up" in note
    t, note = replay_clock([dataclasses.replace(s, stamp=float(k)) for k, s in enumerate(scans)])
    assert list(t) == [0.0, 1.0, 2.0] and note == "the log's stamps"


# --- globloc watch --------------------------------------------------------------------------



@pytest.fixture(scope="module")
def files(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("watch")
    map_path = save_map(room_map(), tmp / "room.yaml")
    grid = load_map(map_path)
    mapping = write_carmen([_scan(grid, p, k, fov=math.pi) for k, p in enumerate(POSES)], tmp / "mapping.log")
    drive = write_carmen([_scan(grid, p, 50 + k, fov=math.pi) for k, p in enumerate(PATH[:8])], tmp / "drive.log")
    return tmp, map_path, mapping, drive


def _one_line_error(capsys, argv) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and err.startswith("globloc: error:") and "Traceback" not in err
    return err


def test_watch_refuses_an_uncalibrated_map_with_the_command_to_run(files, capsys):
    _, map_path, _, drive = files
    err = _one_line_error(capsys, ["watch", "--map", str(map_path), "--log", str(drive), "--no-cache"])
    assert "not calibrated" in err and "globloc calibrate --map" in err


def test_watch_calibrates_from_a_mapping_log_and_prints_a_timeline(files, capsys, tmp_path, monkeypatch):
    _, map_path, mapping, drive = files
    monkeypatch.setenv("GLOBLOC_CACHE_DIR", str(tmp_path / "cache"))  # no profile of this room from other tests
    out_json = tmp_path / "watch.json"
    assert main(["watch", "--map", str(map_path), "--log", str(drive), "--calibrate-from", str(mapping),
                 "--json", str(out_json)]) == 0
    out = capsys.readouterr().out
    assert "calibrated" in out and "the CARMEN log's corrected poses" in out and "turned lost 0 times" in out
    import json

    doc = json.loads(out_json.read_text())
    assert len(doc["steps"]) == 8 and {s["state"] for s in doc["steps"]} == {"tracking"}
    assert doc["thresholds"]["false_alarms_per_hour"] > 0


@pytest.mark.parametrize("content", [b"", b"\x00\xff garbage \x01" * 50, b"FLASER 181 1 2 3\n"])
def test_watch_refuses_an_empty_garbage_or_truncated_log_in_one_line(files, capsys, tmp_path, content):
    _, map_path, mapping, _ = files
    bad = tmp_path / "bad.log"
    bad.write_bytes(content)
    _one_line_error(capsys, ["watch", "--map", str(map_path), "--log", str(bad), "--calibrate-from", str(mapping)])


def test_watch_refuses_a_truncated_gzip_log_and_a_bad_rate(files, capsys, tmp_path):
    _, map_path, mapping, drive = files
    cut = tmp_path / "cut.log.gz"
    cut.write_bytes(gzip.compress(drive.read_bytes())[:300])
    _one_line_error(capsys, ["watch", "--map", str(map_path), "--log", str(cut), "--calibrate-from", str(mapping)])
    for rate in ("0", "nan", "1e300"):
        _one_line_error(capsys, ["watch", "--map", str(map_path), "--log", str(drive), "--rate", rate])


SHARED = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "logs" / "radish_gmapping_corrected"


@pytest.mark.skipif(not (SHARED / "aces-corrected.log.gz").is_file(), reason="needs ../shared/data")
def test_a_kidnap_on_a_shared_log_is_detected_and_recovered():
    from localizer.bench.core import log_scans_and_map
    from localizer.bench.kidnap import Site, Trial, replay_clean, run_trial
    from localizer.settings import Settings

    scans, grid = log_scans_and_map(SHARED / "aces-corrected.log.gz")
    prepared = prepare(grid)
    profile = calibrate_map(prepared, scans[0::2], source="aces even", n_scans=60, n_global=3)
    odd = scans[1::2]
    stamps, clock = replay_clock(odd)
    site = Site("aces", prepared, profile, odd[:40], stamps[:40], clock)
    clean = replay_clean(site, WatchConfig(), Settings())
    assert all(s.state != "lost" for s in clean)
    trial = run_trial(site, Trial("aces", "shifted", 20, (4.0, -3.0, 2.0)), WatchConfig(), Settings())
    assert 0 <= trial.detected_scan <= 2
    assert trial.proposal_right is True


def test_bench_kidnap_refuses_a_bad_count_in_one_line(files, capsys):
    _, _, mapping, _ = files
    err = _one_line_error(capsys, ["bench", "--kidnap", "--kidnaps", "0", "--log", str(mapping)])
    assert "--kidnaps" in err
