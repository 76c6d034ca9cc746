"""The lost-robot watchdog on a real ROS 2 graph (`localizer.ros.watch.WatchLink`, ``globloc watch --ros``).

Real rclpy nodes in this process over loopback DDS, in a domain of their own
(`tests.ros_fixtures`). The robot is a `FakeRobot` (map_server's latched ``/map``, AMCL's
``/initialpose`` subscription) plus a fake navigation stack (`Drive`): it drives a
calibrated synthetic room at 10 Hz, publishing ``/odom``, ``/amcl_pose`` and ``/scan`` with
one stamp a scan, and from a chosen scan on its pose is 3 m and 86° off (the stack is
lost). Like AMCL, it takes a pose that arrives on ``/initialpose`` (then publishes the
right pose again).
"""

from __future__ import annotations

import json
import math
import sys
import threading
import time
from importlib.util import find_spec

import pytest

pytestmark = pytest.mark.skipif(
    any(find_spec(m) is None for m in ("rclpy", "nav_msgs", "sensor_msgs", "geometry_msgs", "std_msgs")),
    reason="rclpy or its message packages are not installed (pip install 'globloc[ros]')",
)

from localizer.calibrate import calibrate_map  # noqa: E402
from localizer.cli import main  # noqa: E402
from localizer.geometry import quaternion_to_yaw, yaw_to_quaternion  # noqa: E402
from localizer.maps import load_map, save_map  # noqa: E402
from localizer.prepared import prepare  # noqa: E402
from localizer.ros import RosConfig, RosLink  # noqa: E402
from localizer.ros.watch import DIAGNOSTICS_TOPIC, STATUS_TOPIC, WatchLink  # noqa: E402
from localizer.scans import read_scans  # noqa: E402
from localizer.watch import Watchdog  # noqa: E402
from tests.ros_fixtures import FakeRobot, assert_near, claim_domain, fill_scan  # noqa: E402
from tests.synth import room_map, write_carmen  # noqa: E402
from tests.test_watch import POSES, _scan  # noqa: E402
from tests.wait import wait_until  # noqa: E402

HAVE_DIAGNOSTICS = find_spec("diagnostic_msgs") is not None
#: The drive: 0.05 m a scan along the room (0.5 m/s at 10 Hz), then back.
ROUTE = [(2.0 + 0.05 * k, 2.5 + 0.01 * k, 0.1 + 0.004 * k) for k in range(100)]
SHIFT = (3.0, -1.0, 1.5)


@pytest.fixture(scope="module")
def room(tmp_path_factory):
    """The room's map YAML, its mapping log (half-circle scans, as CARMEN has them) and its profile."""
    tmp = tmp_path_factory.mktemp("watch_ros")
    map_path = save_map(room_map(), tmp / "room.yaml")
    grid = load_map(map_path)
    mapping = write_carmen([_scan(grid, p, k, fov=math.pi) for k, p in enumerate(POSES)], tmp / "mapping.log")
    prepared = prepare(grid)
    profile = calibrate_map(prepared, list(read_scans(mapping)), source="room log", n_scans=20, n_global=3)
    scans = [_scan(grid, p, 1000 + k, fov=math.pi) for k, p in enumerate(ROUTE)]
    return map_path, mapping, grid, prepared, profile, scans


class Drive:
    """The robot driving ``ROUTE`` back and forth at 10 Hz, and its navigation stack (see the module docstring)."""

    def __init__(self, fake: FakeRobot, scans, jump_at: int | None) -> None:
        from geometry_msgs.msg import PoseWithCovarianceStamped
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import LaserScan as LaserScanMsg

        self.fake, self.scans, self.jump_at = fake, scans, jump_at
        amcl_qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                              durability=DurabilityPolicy.TRANSIENT_LOCAL)  # as nav2's AMCL publishes it
        self.amcl = fake.node.create_publisher(PoseWithCovarianceStamped, "/amcl_pose", amcl_qos)
        self.types = PoseWithCovarianceStamped, LaserScanMsg
        self.truth: dict[float, tuple[float, float, float]] = {}
        self.k = 0
        self.t0 = float(int(time.time()))
        self.bad: list[str] = []  # "nan pose", "bad scan": sent once, in place of the next message
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def start(self) -> Drive:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join()

    def pose(self, k: int):
        n = len(ROUTE)
        i = k % (2 * n - 2)
        return ROUTE[i if i < n else 2 * n - 2 - i], self.scans[i if i < n else 2 * n - 2 - i]

    def stamp(self, k: int) -> tuple[float, tuple[int, int]]:
        t = self.t0 + 0.1 * k
        return t, (int(t), int(round((t - int(t)) * 1e9)) % 1_000_000_000)

    def _run(self) -> None:
        while not self._stop.is_set():
            self.tick()
            time.sleep(0.1)

    def tick(self) -> None:
        k, fake = self.k, self.fake
        self.k += 1
        truth, scan = self.pose(k)
        t, stamp = self.stamp(k)
        self.truth[round(t, 3)] = truth
        lost = self.jump_at is not None and k >= self.jump_at and not fake.received
        stack = (truth[0] + SHIFT[0], truth[1] + SHIFT[1], truth[2] + SHIFT[2]) if lost else truth
        odom = fake._odom_type()
        odom.header.stamp.sec, odom.header.stamp.nanosec = stamp
        odom.header.frame_id, odom.child_frame_id = "odom", "base_link"
        _set_pose(odom.pose.pose, truth)
        fake.odom_pub.publish(odom)
        amcl = self.types[0]()
        amcl.header.stamp.sec, amcl.header.stamp.nanosec = stamp
        amcl.header.frame_id = "map"
        _set_pose(amcl.pose.pose, stack)
        if self.bad and self.bad[0] == "nan pose":
            self.bad.pop(0)
            amcl.pose.pose.position.x = math.nan
        self.amcl.publish(amcl)
        msg = fill_scan(self.types[1](), scan, "laser", stamp)
        if self.bad and self.bad[0] == "bad scan":
            self.bad.pop(0)
            msg.angle_increment = math.nan
        fake.scan_pub.publish(msg)

    def truth_at(self, stamp: float):
        return self.truth[round(stamp, 3)]


def _set_pose(pose_msg, pose) -> None:
    pose_msg.position.x, pose_msg.position.y = float(pose[0]), float(pose[1])
    qx, qy, qz, qw = yaw_to_quaternion(pose[2])
    o = pose_msg.orientation
    o.x, o.y, o.z, o.w = qx, qy, qz, qw


def _listen(fake: FakeRobot, package: str, name: str, topic: str) -> list:
    import importlib

    got: list = []
    fake.node.create_subscription(getattr(importlib.import_module(f"{package}.msg"), name), topic, got.append, 10)
    return got


def _levels(diagnostics: list) -> list[int]:
    return [m.status[0].level[0] if isinstance(m.status[0].level, bytes) else int(m.status[0].level)
            for m in list(diagnostics)]


def _msg_pose(msg):
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    return p.x, p.y, quaternion_to_yaw(q.x, q.y, q.z, q.w)


def test_a_lost_stack_is_caught_the_proposal_is_right_and_only_the_send_publishes_it(robot, room) -> None:
    domain, fake = robot
    _, _, grid, prepared, profile, scans = room
    fake.publish_map(grid)
    diagnostics = _listen(fake, "diagnostic_msgs", "DiagnosticArray", DIAGNOSTICS_TOPIC) if HAVE_DIAGNOSTICS else []
    status = _listen(fake, "std_msgs", "String", STATUS_TOPIC)
    with RosLink(RosConfig(domain_id=domain)) as link:
        watch = WatchLink(link, Watchdog(prepared, profile), "room.yaml")
        drive = Drive(fake, scans, jump_at=40).start()
        try:
            wait_until(lambda: watch.view().scored >= 5, timeout=60, what="five scored scans")
            assert watch.view().state == "tracking", watch.view().reason
            assert "the robot's /map is the same" in watch.view().map_note
            if HAVE_DIAGNOSTICS:
                wait_until(lambda: 0 in _levels(diagnostics), what="an OK status on /diagnostics")
            wait_until(lambda: watch.view().proposal is not None, timeout=90, what="a proposal after the jump")
            view = watch.view()
            assert view.state == "lost" and view.statistic >= view.threshold
            assert drive.k > 40  # proposed after the jump
            assert_near(view.proposal.pose, drive.truth_at(view.proposal.stamp))
            assert view.proposal_now is not None
            if HAVE_DIAGNOSTICS:
                def proposed() -> list:
                    return [m.status[0] for m in list(diagnostics)
                            if _levels([m]) == [2] and any(kv.key == "proposal x" for kv in m.status[0].values)]

                wait_until(proposed, what="an ERROR status with the proposal on /diagnostics")
                error = proposed()[0]
                keys = {kv.key: kv.value for kv in error.values}
                assert keys["state"] == "lost" and float(keys["threshold"]) == pytest.approx(view.threshold, abs=0.01)
                assert float(keys["proposal x"]) == pytest.approx(view.proposal_now[0], abs=0.5)
                assert "/amcl_pose" in keys["pose source"] and error.message
            wait_until(lambda: status and json.loads(status[-1].data)["proposal"] is not None, what="/globloc/watch")
            doc = json.loads(status[-1].data)
            assert doc["state"] == "lost" and doc["threshold"] == pytest.approx(view.threshold)
            time.sleep(0.5)
            assert fake.received == []  # nothing is published without the click (or --auto-recover)
            result = watch.send_proposal()
            assert result.sent, result.text
            wait_until(lambda: len(fake.received) == 1, what="/initialpose at the fake AMCL")
            sent = _msg_pose(fake.received[0])
            assert_near(sent, drive.pose(drive.k - 1)[0], 0.3, 3.0)  # carried forward: where the robot is now
            assert fake.received[0].header.frame_id == "map"
            wait_until(lambda: watch.view().state == "tracking", timeout=60, what="tracking once the stack took it")
            assert len(fake.received) == 1 and watch.view().published == 1
            cpu = watch.view().cpu_per_scored_s
            print(f"\nCPU per scored scan: {1000 * cpu:.1f} ms over {watch.view().scored} scored scans "
                  f"({watch.view().searches} searches)")
        finally:
            drive.stop()
            watch.close()


def test_bad_messages_are_one_line_notes_and_the_watch_goes_on(robot, room, monkeypatch) -> None:
    """A NaN /amcl_pose and a scan with a NaN angle increment: said in one line; the watch keeps stepping.
    Without diagnostic_msgs the node says so and still runs."""
    domain, fake = robot
    _, _, grid, prepared, profile, scans = room
    monkeypatch.setitem(sys.modules, "diagnostic_msgs.msg", None)  # as if not installed
    with RosLink(RosConfig(domain_id=domain)) as link:
        watch = WatchLink(link, Watchdog(prepared, profile), "room.yaml")
        assert "/diagnostics not published (diagnostic_msgs is not installed" in watch.view().note
        drive = Drive(fake, scans, jump_at=None).start()
        try:
            wait_until(lambda: watch.view().steps >= 5, timeout=60, what="five steps")
            drive.bad.append("nan pose")
            wait_until(lambda: "not finite" in watch.view().note, what="the NaN pose's note")
            note = watch.view().note
            assert "\n" not in note and "/amcl_pose" in note
            drive.bad.append("bad scan")
            wait_until(lambda: link.status().scan_error, what="the bad scan's note")
            assert "\n" not in link.status().scan_error
            steps = watch.view().steps
            wait_until(lambda: watch.view().steps >= steps + 5, what="five more steps")
            assert watch.view().state == "tracking"
        finally:
            drive.stop()
            watch.close()


def test_watch_ros_auto_recover_publishes_the_trusted_proposal_once(robot, room, capsys) -> None:
    domain, fake = robot
    map_path, mapping, grid, _, _, scans = room
    fake.publish_map(grid)
    drive = Drive(fake, scans, jump_at=40).start()
    try:
        assert main(["watch", "--ros", "--map", str(map_path), "--calibrate-from", str(mapping), "--no-cache",
                     "--ros-domain", str(domain), "--auto-recover", "--duration", "25"]) == 0
    finally:
        drive.stop()
    out = capsys.readouterr().out
    with capsys.disabled():
        print(f"\n{out}")
    assert "--auto-recover: a trusted proposal is published on /initialpose" in out
    assert " lost " in out and "proposal: x " in out and "--auto-recover: Sent x " in out, out
    assert len(fake.received) == 1, out  # once: the stack took it and the hold-off holds
    published = [line for line in out.splitlines() if "--auto-recover: Sent" in line]
    assert len(published) == 1
    assert "1 published" in out.splitlines()[-1]


def test_watch_ros_refuses_bad_flags_in_one_line(room, capsys, tmp_path) -> None:
    map_path, mapping, *_ = room
    plain = save_map(room_map(width_m=8.0), tmp_path / "other.yaml")
    for argv, words in (
        (["watch", "--ros", "--map", str(plain), "--no-cache", "--ros-domain", "1"], "globloc calibrate --map"),
        (["watch", "--map", str(map_path)], "--log FILE (a replay) or --ros"),
        (["watch", "--map", str(map_path), "--log", str(mapping), "--ros"], "give one"),
        (["watch", "--map", str(map_path), "--log", str(mapping), "--auto-recover"], "add --ros"),
        (["watch", "--ros", "--map", str(map_path), "--calibrate-from", str(mapping), "--no-cache",
          "--duration", "nan"], "--duration"),
        (["watch", "--ros", "--map", str(map_path), "--json", str(tmp_path / "w.json")], "--json is for a replay"),
    ):
        assert main(argv) == 2, argv
        err = capsys.readouterr().err.strip()
        assert "\n" not in err and err.startswith("globloc: error:") and words in err, err


def _tf(parent: str, child: str, pose, stamp: tuple[int, int] = (5, 0)):
    """A ``TFMessage``'s fields (tf2_msgs is not on the package index: the callback reads fields only)."""
    from types import SimpleNamespace as Ns

    qx, qy, qz, qw = yaw_to_quaternion(pose[2])
    return Ns(transforms=[Ns(header=Ns(frame_id=parent, stamp=Ns(sec=stamp[0], nanosec=stamp[1])),
                             child_frame_id=child,
                             transform=Ns(translation=Ns(x=pose[0], y=pose[1], z=0.0),
                                          rotation=Ns(x=qx, y=qy, z=qz, w=qw)))])


def test_tf_map_to_odom_is_the_stack_pose_where_it_arrives_and_says_so(room) -> None:
    """TF map -> odom, composed with the scan's odometry, is taken before /amcl_pose; a NaN transform is one line."""
    _, _, _, prepared, profile, _ = room
    with RosLink(RosConfig(domain_id=claim_domain())) as link:
        watch = WatchLink(link, Watchdog(prepared, profile), "room.yaml")
        try:
            tf_read = find_spec("tf2_msgs") is not None
            assert ("TF map -> base not read" in watch.pose_source) != tf_read
            assert watch.stack_pose_at(5.0, (1.0, 0.0, 0.0)) is None  # nothing yet
            watch._on_tf(_tf("map", "base_link", (2.0, 1.0, 0.0)))
            assert watch.pose_source.startswith("TF map -> base_link (the last one")
            assert watch.stack_pose_at(5.0, None) == pytest.approx((2.0, 1.0, 0.0))
            watch._on_tf(_tf("map", "odom", (1.0, 2.0, math.pi / 2)))
            assert watch.pose_source.startswith("TF map -> odom")
            assert watch.stack_pose_at(5.0, (1.0, 0.0, 0.0)) == pytest.approx((1.0, 3.0, math.pi / 2))
            watch._on_tf(_tf("odom", "base_link", (9.0, 9.0, 0.0)))  # not the stack's: odometry is /odom's
            assert watch.stack_pose_at(5.0, (1.0, 0.0, 0.0)) == pytest.approx((1.0, 3.0, math.pi / 2))
            watch._on_tf(_tf("map", "odom", (math.nan, 2.0, 0.0)))
            note = watch.view().note
            assert "not finite" in note and "\n" not in note and note.startswith("/tf")
            both = _tf("map", "odom", (math.nan, 2.0, 0.0))
            both.transforms += _tf("map", "odom", (4.0, 2.0, 0.0)).transforms  # one bad transform, then a good one
            watch._on_tf(both)
            assert watch.stack_pose_at(5.0, (0.0, 0.0, 0.0)) == pytest.approx((4.0, 2.0, 0.0))
        finally:
            watch.close()


def test_watch_ros_without_the_extra_is_one_line_naming_the_install() -> None:
    from app.cli import DEMO_MAP
    from tests.test_ros_missing import _run  # rclpy hidden, as a core-only install sees it

    proc = _run("watch", "--ros", "--map", str(DEMO_MAP))
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1, proc.stderr
    assert lines[0].startswith("globloc: error: ROS 2 support is not installed") and "globloc[ros]" in lines[0]
