"""The exported /initialpose YAML goes through a real ROS 2 graph (rclpy + Fast DDS on loopback).

A publisher fills a real ``geometry_msgs/msg/PoseWithCovarianceStamped`` from the YAML the
way ``ros2 topic pub`` does (every key must be a field of the message, recursively), and a
subscriber node on ``/initialpose`` — where nav2's AMCL listens — checks what arrives.
Runs in a subprocess so DDS discovery is pinned to localhost before rclpy starts.
"""

import os
import subprocess
import sys
import textwrap
from importlib.util import find_spec

import pytest

from localizer.export import pose_with_covariance_yaml

pytestmark = pytest.mark.skipif(
    find_spec("rclpy") is None or find_spec("geometry_msgs") is None, reason="rclpy not installed"
)

NODE_SCRIPT = textwrap.dedent(
    """
    import sys, time, yaml, rclpy
    from rclpy.node import Node
    from rclpy.executors import SingleThreadedExecutor
    from geometry_msgs.msg import PoseWithCovarianceStamped

    def set_fields(msg, values):
        fields = msg.get_fields_and_field_types()
        for key, value in values.items():
            if key not in fields:
                raise SystemExit(f"unknown field {key!r} for {type(msg).__name__}")
            if isinstance(value, dict):
                set_fields(getattr(msg, key), value)
            else:
                setattr(msg, key, value)

    text = sys.stdin.read()
    rclpy.init()
    pub_node, sub_node = Node("globloc_test_pub"), Node("globloc_test_amcl")
    got = []
    sub_node.create_subscription(PoseWithCovarianceStamped, "/initialpose", got.append, 1)
    pub = pub_node.create_publisher(PoseWithCovarianceStamped, "/initialpose", 1)
    msg = PoseWithCovarianceStamped()
    set_fields(msg, yaml.safe_load(text))
    executor = SingleThreadedExecutor()
    executor.add_node(pub_node)
    executor.add_node(sub_node)
    deadline = time.monotonic() + 20
    while not got and time.monotonic() < deadline:
        pub.publish(msg)
        executor.spin_once(timeout_sec=0.05)
    if not got:
        raise SystemExit("no message arrived on /initialpose")
    m = got[0]
    p, q = m.pose.pose.position, m.pose.pose.orientation
    print(m.header.frame_id, p.x, p.y, p.z, q.x, q.y, q.z, q.w, *m.pose.covariance)
    rclpy.shutdown()
    """
)


def test_initialpose_yaml_travels_through_a_real_ros2_graph():
    cov = [[0.04, 0.001, 0.0], [0.001, 0.09, 0.002], [0.0, 0.002, 0.01]]
    text = pose_with_covariance_yaml((1.25, -3.5, 0.7), cov)
    env = dict(os.environ, ROS_LOCALHOST_ONLY="1", ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               ROS_DOMAIN_ID="87", RMW_IMPLEMENTATION="rmw_fastrtps_cpp")
    proc = subprocess.run([sys.executable, "-c", NODE_SCRIPT], input=text, capture_output=True,
                          text=True, timeout=90, env=env)
    assert proc.returncode == 0, proc.stderr[-2000:]
    fields = proc.stdout.split()
    assert fields[0] == "map"
    x, y, z, qx, qy, qz, qw, *covariance = map(float, fields[1:])
    assert (x, y, z) == (1.25, -3.5, 0.0)
    assert (qx, qy) == (0.0, 0.0)
    assert qz == pytest.approx(0.34289780745545134) and qw == pytest.approx(0.9393727128473789)
    assert len(covariance) == 36
    assert covariance[0] == 0.04 and covariance[7] == 0.09 and covariance[35] == 0.01
    assert covariance[1] == covariance[6] == 0.001
    assert covariance[11] == covariance[31] == 0.002
