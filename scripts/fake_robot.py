"""A stand-in robot for trying ``globloc serve --ros`` without one.

Publishes what a nav2 robot standing still publishes: the map on ``/map`` (latched, as
map_server does), a scan on ``/scan`` at ``--rate`` Hz (sensor-data QoS, as a lidar
driver does), and listens on ``/initialpose`` as AMCL does, printing each pose it gets.
Uses the ``ROS_DOMAIN_ID`` of the environment (or ``--domain``), on this machine only.

    .venv/bin/python scripts/fake_robot.py &
    .venv/bin/globloc serve --ros
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from localizer import load_map  # noqa: E402
from localizer.geometry import quaternion_to_yaw  # noqa: E402
from localizer.scans import read_scans  # noqa: E402
from tests.ros_fixtures import FakeRobot  # noqa: E402 (sets discovery to localhost)


def main() -> None:
    """Publish until Ctrl-C."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--map", type=Path, default=ROOT / "static_maps" / "intel.yaml")
    p.add_argument("--scan", type=Path, default=ROOT / "static_maps" / "intel_scan.yaml")
    p.add_argument("--domain", type=int, default=int(os.environ.get("ROS_DOMAIN_ID", "0") or 0))
    p.add_argument("--rate", type=float, default=10.0)
    args = p.parse_args()
    robot = FakeRobot(args.domain)
    robot.publish_map(load_map(args.map))
    scan = read_scans(args.scan)[0]
    print(f"fake robot on ROS domain {args.domain}: /map latched, /scan at {args.rate:g} Hz", flush=True)
    seen = 0
    try:
        while True:
            robot.publish_scan(scan)
            while seen < len(robot.received):
                m = robot.received[seen]
                p_, q = m.pose.pose.position, m.pose.pose.orientation
                yaw = math.degrees(quaternion_to_yaw(q.x, q.y, q.z, q.w))
                print(f"/initialpose: x {p_.x:.3f} y {p_.y:.3f} yaw {yaw:.1f}° frame {m.header.frame_id}", flush=True)
                seen += 1
            time.sleep(1.0 / args.rate)
    except KeyboardInterrupt:
        pass
    finally:
        robot.close()


if __name__ == "__main__":
    main()
