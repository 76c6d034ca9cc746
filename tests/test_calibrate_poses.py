"""Where ``globloc calibrate`` gets the scans' map poses (issue 17): a bag's ``/tf`` map → base or
``/amcl_pose``, a CARMEN log's corrected poses, or tracked on the map from odometry alone
(`localizer.calibrate_poses`, `localizer.scans.odom.map_poses`); bad input is one line."""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys.store import Typestore

from localizer import limits
from localizer.api import calibrate
from localizer.calibrate_poses import CARMEN, TRACKED, posed_scans
from localizer.cli import main
from localizer.errors import LocalizerError, ScanError, format_error
from localizer.geometry import Pose, compose, invert, wrap_angle, yaw_to_quaternion
from localizer.maps import OccupancyMap, save_map
from localizer.prepared import PreparedMap, prepare
from localizer.scans import LaserScan, read_scans
from localizer.scans.bag import read_map_poses
from tests.synth import corridor_map, raycast, room_map
from tests.test_scans_bag import ros2_store
from tests.test_scans_odom import _header, odom_msg

T_ODOM_MAP: Pose = (2.0, -1.0, 0.4)  # where the map's origin sits in the odometry frame
SHARED = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "logs" / "radish_gmapping_corrected"


def loop(n: int, laps: float = 1.0) -> list[Pose]:
    """``n`` poses round an ellipse in the room (0.35 m from its walls at the least), heading along it."""
    out = []
    for k in range(n):
        a = 2.0 * math.pi * laps * k / n
        out.append((5.0 + 2.6 * math.cos(a), 3.0 + 1.0 * math.sin(a), wrap_angle(a + math.pi / 2)))
    return out


def odometry(truth: list[Pose], scale: float = 1.02, yaw_bias: float = 0.003) -> list[Pose]:
    """Odometry that drifts: each true step a little long and turned a little, from `T_ODOM_MAP`."""
    odom = [compose(T_ODOM_MAP, truth[0])]
    for a, b in itertools.pairwise(truth):
        dx, dy, dth = compose(invert(a), b)
        odom.append(compose(odom[-1], (dx * scale, dy * scale, dth + yaw_bias)))
    return odom


@pytest.fixture(scope="module")
def room() -> tuple[OccupancyMap, PreparedMap]:
    grid = room_map()
    return grid, prepare(grid)


@pytest.fixture(scope="module")
def drive(room: tuple[OccupancyMap, PreparedMap]) -> tuple[list[Pose], list[LaserScan]]:
    """Two laps of the room: the true poses, and scans with odometry only."""
    grid, _ = room
    truth = loop(72, laps=2.0)
    scans = [dataclasses.replace(raycast(grid, p, n_beams=180, range_max=12.0, noise=0.01, seed=k),
                                 stamp=100.0 + 0.5 * k, odom_pose=o, odom_source="test odometry")
             for k, (p, o) in enumerate(zip(truth, odometry(truth), strict=True))]
    return truth, scans


def _errors(truth: list[Pose], scans: tuple[LaserScan, ...]) -> list[float]:
    return [math.hypot(s.reference_pose[0] - p[0], s.reference_pose[1] - p[1])
            for p, s in zip(truth, scans, strict=True) if s.reference_pose is not None]


def test_an_odometry_only_log_is_tracked_on_the_map(room, drive):
    _, prepared = room
    truth, scans = drive
    posed = posed_scans(scans, prepared, source="room drive")
    assert posed.how == TRACKED and posed.tracked
    assert posed.counts["placed by a global localization"] == 1
    assert posed.counts["settled on the map"] >= 15 and "track lost" not in posed.counts
    errors = _errors(truth, posed.scans)
    assert len(errors) == posed.n_posed and max(errors) < 0.1
    assert sum(posed.counts[k] for k in posed.counts if k.startswith("left out")) + posed.n_posed == len(scans)
    note = posed.note()
    assert "tracked from odometry" in note and "settled on the map" in note and "\n" not in note


def test_an_odometry_jump_loses_the_track_and_localizes_again(room, drive):
    _, prepared = room
    truth, scans = drive
    jumped = [dataclasses.replace(s, odom_pose=compose((500.0, -300.0, 2.0), s.odom_pose)) if k >= 36 else s
              for k, s in enumerate(scans)]  # the odometry frame moves away half-way (a reset)
    posed = posed_scans(jumped, prepared)
    assert posed.counts["odometry jumps"] == 1 and posed.counts["placed by a global localization"] == 2
    errors = _errors(truth, posed.scans)
    assert max(errors) < 0.1 and sum(s.reference_pose is not None for s in posed.scans[40:]) >= 5


def test_scans_that_fit_nowhere_lose_the_track_and_it_is_found_again(room, drive):
    _, prepared = room
    truth, scans = drive
    boxed = [dataclasses.replace(s, ranges=np.full(len(s.ranges), 0.4)) if 30 <= k < 40 else s
             for k, s in enumerate(scans)]  # someone stood round the lidar for ten scans
    posed = posed_scans(boxed, prepared)
    assert posed.counts["track lost"] >= 1 and posed.counts["left out: settle rejected"] >= 3
    assert posed.counts["placed by a global localization"] >= 2
    assert max(_errors(truth, posed.scans)) < 0.1 and all(s.reference_pose is None for s in posed.scans[30:40])


def test_the_logs_own_poses_come_first_unless_told_to_track(room, drive):
    _, prepared = room
    truth, scans = drive
    logged = [dataclasses.replace(s, reference_pose=p) for s, p in zip(scans, truth, strict=True)]
    posed = posed_scans(logged, prepared, logged=CARMEN)
    assert posed.how == CARMEN and posed.n_posed == len(scans) and not posed.tracked
    tracked = posed_scans(logged[:12], prepared, track=True)
    assert tracked.how == TRACKED and tracked.n_posed < 12


def test_first_scans_that_do_not_fit_the_map_are_refused_in_one_line(room, drive):
    grid, _ = room
    _, scans = drive
    other = prepare(corridor_map(30.0, 1.5))
    with pytest.raises(LocalizerError) as info:
        posed_scans(scans, other, source="room.bag")
    text = format_error(info.value)
    assert "could not place the first scans on the map" in text and "\n" not in text and "room.bag" in text


def test_no_pose_and_no_odometry_is_refused_in_one_line(room, drive):
    _, prepared = room
    _, scans = drive
    bare = [dataclasses.replace(s, odom_pose=None) for s in scans]
    with pytest.raises(LocalizerError, match="no map pose and no odometry"):
        posed_scans(bare, prepared)


def test_api_calibrate_says_the_poses_were_tracked(room, drive):
    _, prepared = room
    _, scans = drive
    profile = calibrate(prepared, scans, source="room drive")
    assert profile.source == "room drive (tracked from odometry)"
    assert profile.kappa_scale == 1.0  # a tracked pose says nothing of the covariance's scale


def test_calibrate_cli_tracks_a_carmen_log_with_track(tmp_path, room, drive, capsys):
    grid, _ = room
    truth, _ = drive
    lines = []
    for k, (p, o) in enumerate(zip(truth, odometry(truth), strict=True)):
        ranges = raycast(grid, p, n_beams=180, fov=math.pi, range_max=12.0, noise=0.01, seed=k).ranges
        r = " ".join(f"{v:.3f}" if math.isfinite(v) else "81.91" for v in ranges)
        lines.append(f"FLASER 180 {r} {p[0]} {p[1]} {p[2]} {o[0]} {o[1]} {o[2]} {k}.0 host {k}.0")
    log = tmp_path / "drive.log"
    log.write_text("\n".join(lines) + "\n")
    map_path = save_map(grid, tmp_path / "room.yaml")
    args = ["calibrate", "--map", str(map_path), "--log", str(log), "--scans", "10", "--global-scans", "2",
            "--no-cache"]
    assert main(args) == 0
    assert "poses CARMEN corrected poses: 72 of 72" in capsys.readouterr().out
    assert main([*args, "--track", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["source"] == "drive.log (tracked from odometry)" and doc["poses"]["tracked"]
    assert doc["poses"]["posed"] >= 10 and doc["kappa_scale"] == 1.0


# --- bags -------------------------------------------------------------------------------


def _tf(ts: Typestore, sec: float, parent: str, child: str, pose: Pose, z: float = 0.0,
        quat: tuple[float, float, float, float] | None = None) -> object:
    t = ts.types
    qx, qy, qz, qw = quat if quat is not None else yaw_to_quaternion(pose[2])
    tf = t["geometry_msgs/msg/TransformStamped"](
        header=_header(ts, sec, parent), child_frame_id=child,
        transform=t["geometry_msgs/msg/Transform"](
            translation=t["geometry_msgs/msg/Vector3"](x=pose[0], y=pose[1], z=z),
            rotation=t["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw)))
    return t["tf2_msgs/msg/TFMessage"](transforms=[tf])


def _amcl(ts: Typestore, sec: float, pose: Pose) -> object:
    t = ts.types
    qx, qy, qz, qw = yaw_to_quaternion(pose[2])
    p = t["geometry_msgs/msg/Pose"](position=t["geometry_msgs/msg/Point"](x=pose[0], y=pose[1], z=0.0),
                                    orientation=t["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw))
    return t["geometry_msgs/msg/PoseWithCovarianceStamped"](
        header=_header(ts, sec, "map"), pose=t["geometry_msgs/msg/PoseWithCovariance"](pose=p, covariance=np.zeros(36)))


def _scan(ts: Typestore, scan: LaserScan) -> object:
    n = len(scan.ranges)
    return ts.types["sensor_msgs/msg/LaserScan"](
        header=_header(ts, scan.stamp, "base_link"), angle_min=scan.angle_min,
        angle_max=scan.angle_min + scan.angle_increment * (n - 1), angle_increment=scan.angle_increment,
        time_increment=0.0, scan_time=0.1, range_min=scan.range_min, range_max=scan.range_max,
        ranges=np.asarray(scan.ranges, dtype=np.float32), intensities=np.array([], dtype=np.float32))


def write_bag(path: Path, scans: list[LaserScan], tf: list[object] = (), odom: list[object] = (),  # type: ignore[assignment]
              amcl: list[object] = ()) -> Path:  # type: ignore[assignment]
    """A ROS 2 bag of the scans, with the ``/tf``, ``/odom`` and ``/amcl_pose`` messages given."""
    ts = ros2_store()
    with Writer2(path, version=9) as writer:
        for topic, kind, msgs in (("/tf", "tf2_msgs/msg/TFMessage", tf), ("/odom", "nav_msgs/msg/Odometry", odom),
                                  ("/amcl_pose", "geometry_msgs/msg/PoseWithCovarianceStamped", amcl),
                                  ("/scan", "sensor_msgs/msg/LaserScan", [_scan(ts, s) for s in scans])):
            if msgs:
                conn = writer.add_connection(topic, kind, typestore=ts)
                for i, msg in enumerate(msgs):
                    writer.write(conn, 1000 + i, ts.serialize_cdr(msg, kind))
    return path


def _samples(truth: list[Pose], scans: list[LaserScan], step: float = 0.1) -> list[tuple[float, Pose]]:
    """Poses every ``step`` s over the scans' span, linear between the scans' true poses."""
    stamps = np.array([s.stamp for s in scans])
    out = []
    for t in np.arange(stamps[0] - 0.2, stamps[-1] + 0.05, step):
        k = int(np.clip(np.searchsorted(stamps, t) - 1, 0, len(stamps) - 2))
        w = float(np.clip((t - stamps[k]) / (stamps[k + 1] - stamps[k]), 0.0, 1.0))
        a, b = truth[k], truth[k + 1]
        out.append((float(t), (a[0] + w * (b[0] - a[0]), a[1] + w * (b[1] - a[1]),
                               wrap_angle(a[2] + w * wrap_angle(b[2] - a[2])))))
    return out


@pytest.fixture(scope="module")
def bag_scans(drive) -> tuple[list[Pose], list[LaserScan]]:
    truth, scans = drive
    return truth[:24], [dataclasses.replace(s, odom_pose=None, odom_source="") for s in scans[:24]]


def test_a_bag_with_tf_map_to_odom_to_base_gives_each_scan_its_map_pose(tmp_path, bag_scans):
    truth, scans = bag_scans
    ts = ros2_store()
    samples = _samples(truth, scans)
    T_map_odom = invert(T_ODOM_MAP)
    tf = [_tf(ts, t, "odom", "base_link", compose(T_ODOM_MAP, p)) for t, p in samples]
    tf += [_tf(ts, t, "map", "odom", T_map_odom) for t, _ in samples[::2]]  # slower, as a localizer publishes it
    bag = write_bag(tmp_path / "run", scans, tf=tf)
    read = read_scans(bag)
    found = read_map_poses(bag, [s.stamp for s in read])
    assert found is not None and found.source == "/tf map->odom->base_link"
    for pose, p in zip(found.poses, truth, strict=True):
        assert pose is not None and pose == pytest.approx(p, abs=1e-3)


def test_a_bag_with_tf_map_to_base_and_stamps_beyond_it(tmp_path, bag_scans):
    truth, scans = bag_scans
    ts = ros2_store()
    samples = [(t, p) for t, p in _samples(truth, scans) if t < scans[20].stamp - 0.3]  # stops before scan 20
    bag = write_bag(tmp_path / "run", scans, tf=[_tf(ts, t, "/map", "base_footprint", p) for t, p in samples])
    found = read_map_poses(bag, [s.stamp for s in scans])
    assert found is not None and found.source == "/tf map->base_footprint"
    assert all(p is not None for p in found.poses[:20]) and all(p is None for p in found.poses[20:])


def test_a_bag_with_amcl_pose_and_odometry(tmp_path, bag_scans):
    truth, scans = bag_scans
    ts = ros2_store()
    samples = _samples(truth, scans, 0.05)
    odom = [odom_msg(ts, t, *compose(T_ODOM_MAP, p)) for t, p in samples]
    amcl = [_amcl(ts, t, p) for t, p in samples[::40]]  # an update every 2 s
    bag = write_bag(tmp_path / "run", scans, odom=odom, amcl=amcl)
    found = read_map_poses(bag, [s.stamp for s in scans])
    assert found is not None and found.source == "/amcl_pose with /odom (nav_msgs/Odometry)"
    near = [(f, p) for f, p in zip(found.poses, truth, strict=True) if f is not None]
    assert len(near) >= 20 and all(f == pytest.approx(p, abs=1e-3) for f, p in near)


@pytest.fixture
def tf_bag(tmp_path, room, drive) -> tuple[Path, Path]:
    """A bag of the drive's scans with /tf map -> base_link (no odometry), and the room's map YAML."""
    grid, _ = room
    truth, scans = drive
    scans = [dataclasses.replace(s, odom_pose=None, odom_source="") for s in scans]
    ts = ros2_store()
    bag = write_bag(tmp_path / "run", scans, tf=[_tf(ts, t, "map", "base_link", p) for t, p in _samples(truth, scans)])
    return bag, save_map(grid, tmp_path / "room.yaml")


def test_calibrate_cli_reads_the_bag_map_poses(tf_bag, capsys):
    bag, map_path = tf_bag
    args = ["calibrate", "--map", str(map_path), "--log", str(bag), "--scans", "20", "--global-scans", "2",
            "--no-cache"]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "poses /tf map->base_link: 72 of 72 scans have one" in out and "(/tf map->base_link)" in out
    assert main([*args, "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["poses"]["how"] == "/tf map->base_link" and doc["source"] == "run (/tf map->base_link)"


def test_calibrate_cli_tracks_a_bag_recorded_without_a_localizer(tmp_path, room, drive, capsys):
    grid, _ = room
    truth, scans = drive
    ts = ros2_store()
    odom = [odom_msg(ts, t, *compose(T_ODOM_MAP, p)) for t, p in _samples(truth, scans, 0.05)]
    bag = write_bag(tmp_path / "run", [dataclasses.replace(s, odom_pose=None) for s in scans], odom=odom)
    map_path = save_map(grid, tmp_path / "room.yaml")
    assert main(["calibrate", "--map", str(map_path), "--log", str(bag), "--scans", "10", "--global-scans", "2",
                 "--no-cache"]) == 0
    out = capsys.readouterr().out
    assert "poses tracked from odometry:" in out and "1 placed by a global localization" in out
    assert "κ × 1.00: the poses were tracked on this map" in out


def test_map_poses_that_cover_no_scan_are_one_line(tmp_path, room, bag_scans):
    _, prepared = room
    truth, scans = bag_scans
    ts = ros2_store()
    early = [_tf(ts, t - 100.0, "map", "base_link", p) for t, p in _samples(truth, scans)]
    bag = write_bag(tmp_path / "run", scans, tf=early)
    found = read_map_poses(bag, [s.stamp for s in scans])
    assert found is not None and not any(found.poses)
    with pytest.raises(LocalizerError) as info:
        posed_scans(scans, prepared, map_poses=found, source="run")
    text = format_error(info.value)
    assert "/tf map->base_link covers none of the scans' times" in text and "\n" not in text


def test_calibrate_cli_on_a_bag_with_scans_only_is_one_line(tmp_path, room, bag_scans, capsys):
    grid, _ = room
    _, scans = bag_scans
    map_path = save_map(grid, tmp_path / "room.yaml")
    assert main(["calibrate", "--map", str(map_path), "--log", str(write_bag(tmp_path / "run", scans)),
                 "--no-cache"]) == 2
    err = capsys.readouterr().err.strip()
    assert "no map pose and no odometry" in err and "\n" not in err


def test_calibrate_cli_on_a_bag_with_nothing_in_it_is_one_line(tmp_path, room, capsys):
    grid, _ = room
    map_path = save_map(grid, tmp_path / "room.yaml")
    ts = ros2_store()
    with Writer2(tmp_path / "empty", version=9) as writer:
        conn = writer.add_connection("/chatter", "std_msgs/msg/String", typestore=ts)
        writer.write(conn, 1, ts.serialize_cdr(ts.types["std_msgs/msg/String"](data="hi"), "std_msgs/msg/String"))
    assert main(["calibrate", "--map", str(map_path), "--log", str(tmp_path / "empty"), "--no-cache"]) == 2
    err = capsys.readouterr().err.strip()
    assert "no sensor_msgs/msg/LaserScan topic" in err and "\n" not in err


NAN = math.nan


@pytest.mark.parametrize(("link", "words"), [
    ({"pose": (NAN, 0.0, 0.0)}, "not finite"),
    ({"pose": (1e300, 0.0, 0.0)}, "transform"),
    ({"quat": (0.0, 0.0, 0.0, 0.5)}, "not a unit quaternion"),
    ({"quat": (0.0, 0.0, 0.0, 0.0)}, "quaternion is zero"),
    ({"backwards": True}, "time runs backwards"),
])
def test_bad_map_transforms_are_one_line(tmp_path, bag_scans, link, words):
    truth, scans = bag_scans
    ts = ros2_store()
    samples = _samples(truth, scans)
    tf = [_tf(ts, t, "map", "base_link", p) for t, p in samples]
    tf[5] = _tf(ts, samples[5][0] - (10.0 if link.get("backwards") else 0.0), "map", "base_link",
                link.get("pose", samples[5][1]), quat=link.get("quat"))
    bag = write_bag(tmp_path / "run", scans, tf=tf)
    with pytest.raises(ScanError) as info:
        read_map_poses(bag, [s.stamp for s in scans])
    text = format_error(info.value)
    assert words in text and "\n" not in text and "/tf" in text


def test_the_map_transforms_kept_are_bounded_by_the_scans_limit(tmp_path, bag_scans):
    truth, scans = bag_scans
    ts = ros2_store()
    bag = write_bag(tmp_path / "run", scans[:1], tf=[_tf(ts, t, "map", "base_link", p)
                                                     for t, p in _samples(truth, scans)])
    with limits.override(scans=1), pytest.raises(ScanError, match="more than 20 /tf map / base transforms"):
        read_map_poses(bag, [scans[0].stamp])


def test_a_tf_tree_of_absurdly_many_links_is_refused_in_one_line(tmp_path, bag_scans, monkeypatch):
    """Distinct child frames are bounded before they are kept (each would hold its own arrays)."""
    import localizer.scans.odom as odom

    truth, scans = bag_scans
    ts = ros2_store()
    tf = [_tf(ts, 0.1 * k, "map", f"frame_{k}", truth[0]) for k in range(6)]
    bag = write_bag(tmp_path / "run", scans[:1], tf=tf)
    monkeypatch.setattr(odom, "MAX_LINKS", 4)
    with pytest.raises(ScanError, match="more than 4 distinct /tf") as err:
        read_map_poses(bag, [scans[0].stamp])
    assert "\n" not in str(err.value)


# --- a real log -------------------------------------------------------------------------


@pytest.mark.skipif(not (SHARED / "intel-corrected.log.gz").is_file(), reason="needs ../shared/data")
def test_the_intel_log_tracked_from_odometry_agrees_with_its_corrected_poses():
    """The Intel lab's odometry, tracked on the map built from its even scans, against gmapping's poses."""
    from localizer.bench.core import log_scans_and_map

    scans, grid = log_scans_and_map(SHARED / "intel-corrected.log.gz")
    prepared = prepare(grid)
    posed = posed_scans(scans, prepared, track=True, source="intel")
    assert posed.how == TRACKED and posed.n_posed >= 200
    errors = np.array([math.hypot(a.reference_pose[0] - b.reference_pose[0], a.reference_pose[1] - b.reference_pose[1])
                       for a, b in zip(scans, posed.scans, strict=True) if b.reference_pose is not None])
    assert np.mean(errors <= 0.25) >= 0.95 and np.median(errors) < 0.05


def test_watch_calibrates_from_a_bag_with_its_tf_poses_and_watches_it(tf_bag, tmp_path, capsys, monkeypatch):
    """``globloc watch --calibrate-from BAG`` learns the profile at the bag's /tf poses (not by
    tracking, which would leave κ at 1), and watches the same bag at those poses: all tracking."""
    bag, map_path = tf_bag
    monkeypatch.setenv("GLOBLOC_CACHE_DIR", str(tmp_path / "cache"))
    assert main(["watch", "--map", str(map_path), "--log", str(bag), "--calibrate-from", str(bag),
                 "--json", str(tmp_path / "w.json")]) == 0
    out = capsys.readouterr().out
    assert "calibrated" in out and "/tf map->base_link" in out and "turned lost 0 times" in out
    doc = json.loads((tmp_path / "w.json").read_text())
    assert {s["state"] for s in doc["steps"]} <= {"tracking", "doubtful"}
    from localizer.cache import MapCache
    from localizer.calibrate_io import find_profile
    from localizer.maps import load_map
    from localizer.prepared import prepare

    cache = MapCache(tmp_path / "cache")
    found = find_profile(prepare(load_map(map_path), cache=cache), cache).profile
    assert found is not None and "/tf map->base_link" in found.source and not found.tracked
