"""The ``globloc`` node (`localizer.ros.node.RosLink`) on a real ROS 2 graph: rclpy + Fast DDS on loopback.

Every test runs real nodes in this process, in a domain of its own (`claim_domain`), with
discovery pinned to localhost (`tests.ros_fixtures`). The robot's side is a `FakeRobot`:
the map is published latched *before* globloc starts, as map_server does at boot; the
scans are a shared CARMEN log's, published as a lidar driver does.
"""

from __future__ import annotations

import threading
import time
from importlib.util import find_spec

import numpy as np
import pytest

pytestmark = pytest.mark.skipif(
    any(find_spec(m) is None for m in ("rclpy", "nav_msgs", "sensor_msgs", "geometry_msgs")),
    reason="rclpy or its message packages are not installed (pip install 'globloc[ros]')",
)

from app.cli import DEMO_MAP  # noqa: E402
from localizer import Settings, load_map, localize, prepare  # noqa: E402
from localizer.cli import main  # noqa: E402
from localizer.export import candidate_pose_yaml, covariance_6x6  # noqa: E402
from localizer.geometry import quaternion_to_yaw  # noqa: E402
from localizer.ros import RosConfig, RosLink  # noqa: E402
from localizer.scans import read_scans  # noqa: E402
from localizer.scans.pointcloud import CloudConfig  # noqa: E402
from localizer.simulate import random_free_poses  # noqa: E402
from tests.ros_fixtures import DEPOT, INTEL_LOG, FakeRobot, assert_near, claim_domain, lidar_16  # noqa: E402
from tests.wait import wait_until  # noqa: E402

SCAN_INDEX = 15  # odd: not used to build the demo map


@pytest.fixture(scope="module")
def intel():
    if not INTEL_LOG.is_file():
        pytest.skip("shared data (../shared/data) is absent")
    scan = read_scans(INTEL_LOG)[SCAN_INDEX]
    return load_map(DEMO_MAP), scan


def _publish_scans(fake: FakeRobot, scan, link: RosLink, n: int) -> None:
    for _ in range(200):
        fake.publish_scan(scan)
        time.sleep(0.05)
        if len(link.scans()) >= n:
            return


@pytest.mark.realdata
def test_map_and_scans_arrive_the_search_finds_the_pose_and_send_publishes_it(robot, intel) -> None:
    domain, fake = robot
    grid, scan = intel
    fake.publish_map(grid)  # latched, before globloc starts
    with RosLink(RosConfig(domain_id=domain, keep=5)) as link:
        wait_until(lambda: link.map() is not None, what="the latched /map")
        got = link.map()
        assert got is not None
        np.testing.assert_array_equal(got.data, grid.data)
        assert got.origin == pytest.approx(grid.origin) and got.resolution == pytest.approx(grid.resolution)
        _publish_scans(fake, scan, link, 3)
        scans = link.scans(3)
        assert len(scans) == 3 and scans[0].frame_id == "laser"
        np.testing.assert_array_equal(scans[0].valid, scan.valid)
        status = link.status()
        assert status.domain_id == domain and status.map_shape == grid.shape and status.scans_kept >= 3
        assert status.scan_age_s is not None and status.scan_age_s < 2.0 and status.scan_rate_hz is not None
        assert "/map" in dict(status.topics) and "fake_robot" in status.nodes and status.hints == ()
        hyps = localize(prepare(got), scans, Settings())
        assert_near(hyps.best.pose, scan.reference_pose)
        time.sleep(0.3)
        assert fake.received == []  # nothing is published before Send
        result = link.send_pose(hyps.best)
        assert result.sent and result.subscribers == 1 and "/initialpose" in result.text
        wait_until(lambda: len(fake.received) == 1, what="/initialpose at the fake AMCL")
    msg = fake.received[0]
    assert msg.header.frame_id == "map" and msg.header.stamp.sec > 0
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    assert (p.x, p.y) == pytest.approx(hyps.best.pose[:2], abs=5e-4)  # the export's 1 mm (issue 20)
    assert quaternion_to_yaw(q.x, q.y, q.z, q.w) == pytest.approx(hyps.best.pose[2], abs=1e-4)
    assert list(msg.pose.covariance) == pytest.approx(covariance_6x6(hyps.best.covariance), rel=5e-3)
    assert candidate_pose_yaml(hyps.best)  # the same candidate exports as a file
    time.sleep(0.2)
    assert len(fake.received) == 1


def test_send_with_no_subscriber_publishes_nothing_and_says_so(intel) -> None:
    domain = claim_domain()
    grid, scan = intel
    hyps = localize(prepare(grid), [scan], Settings())
    with RosLink(RosConfig(domain_id=domain)) as link:
        result = link.send_pose(hyps.best, wait_s=0.3)
        assert not result.sent and result.subscribers == 0
        assert "No subscriber on /initialpose" in result.text and f"domain {domain}" in result.text
        link._started -= 10.0  # as if it had waited: nothing in the graph points to the domain
        status = link.status()
        assert status.map_shape is None and status.scan_age_s is None
        assert any("ROS_DOMAIN_ID" in h for h in status.hints)


@pytest.mark.realdata
def test_localize_ros_publishes_only_with_publish(robot, intel, capsys) -> None:
    domain, fake = robot
    grid, scan = intel
    fake.publish_map(grid)
    stop = threading.Event()

    def lidar() -> None:
        while not stop.is_set():
            fake.publish_scan(scan)
            time.sleep(0.1)

    thread = threading.Thread(target=lidar, daemon=True)
    thread.start()
    try:
        args = ["localize", "--ros", "--ros-domain", str(domain), "--scans", "2", "--ros-timeout", "20", "--json"]
        assert main(args) == 0
        time.sleep(0.3)
        assert fake.received == []  # no --publish, nothing sent
        assert main([*args, "--publish"]) == 0
        wait_until(lambda: len(fake.received) == 1, what="the --publish message")
    finally:
        stop.set()
        thread.join()
    err = capsys.readouterr().err
    assert "candidates" in err and "after the first scan arrived" in err and "1 subscriber(s) matched" in err
    msg = fake.received[0]
    assert_near((msg.pose.pose.position.x, msg.pose.pose.position.y,
           quaternion_to_yaw(0.0, 0.0, msg.pose.pose.orientation.z, msg.pose.pose.orientation.w)),
          scan.reference_pose)


def test_localize_ros_times_out_with_a_hint(capsys) -> None:
    domain = claim_domain()
    assert main(["localize", "--ros", "--ros-domain", str(domain), "--ros-timeout", "0.5"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0
    assert err.startswith(f"globloc: error: waited 0.5 s on ROS domain {domain} for a map and 3 scans: ")


@pytest.mark.realdata
def test_live_pointcloud2_localizes(robot) -> None:
    if not DEPOT.is_file():
        pytest.skip("shared data (../shared/data) is absent")
    domain, fake = robot
    grid = load_map(DEPOT)
    pose = random_free_poses(grid, 1, seed=4, clearance=0.6)[0]
    xyz = lidar_16(grid, pose, height=0.6, ceiling=2.5)
    fake.publish_map(grid)
    config = RosConfig(domain_id=domain, cloud_topic="/points", cloud=CloudConfig(z_min=0.2, z_max=2.0, lidar_z=0.6))
    with RosLink(config) as link:
        for _ in range(100):
            fake.publish_cloud(xyz)
            time.sleep(0.05)
            if link.scans() and link.map() is not None:
                break
        scans, live = link.scans(1), link.map()
        assert scans and live is not None and link.status().scan_topic == "/points"
    hyps = localize(prepare(live), scans, Settings())
    assert_near(hyps.best.pose, pose, 0.1, 2.0)


def test_a_live_drive_with_odom_resolves_the_corridor(robot) -> None:
    """The robot drives 10 m along the door corridor publishing /odom and /scan; the last
    seconds are a drive, searched as one: right, where the last scan alone is ambiguous."""
    from tests.test_drive import close, door_corridor, drive_scans

    domain, fake = robot
    grid = door_corridor()
    scans = drive_scans(grid, 2.0, 10.0)
    with RosLink(RosConfig(domain_id=domain)) as link:
        for _ in range(200):  # until discovery is done: the first scan and its odometry arrive
            fake.publish_odom(scans[0].odom_pose)
            _publish_scans(fake, scans[0], link, 1)
            if link.scans() and link.scans()[-1].odom_pose is not None:
                break
        for scan in scans[1:]:
            for _ in range(3):  # odometry around the scan, as a 50 Hz driver brackets it
                fake.publish_odom(scan.odom_pose)
                time.sleep(0.02)
            fake.publish_scan(scan)
            time.sleep(0.02)
            fake.publish_odom(scan.odom_pose)
            time.sleep(0.05)
        wait_until(lambda: len(link.scans_since(60.0)) >= len(scans) - 2, timeout=20, what="the scans")
        taken = link.scans_since(60.0)
    assert sum(s.odom_pose is not None for s in taken) >= len(scans) - 2, [s.odom_pose for s in taken]
    assert taken[-1].odom_source == "/odom (nav_msgs/Odometry)"
    taken = [s for s in taken if s.odom_pose is not None]
    hyps = localize(prepare(grid), taken)
    assert hyps.motion is not None and hyps.motion.distance_m > 8.0
    assert close(hyps.best.pose, scans[-1].reference_pose) and hyps.trusted
