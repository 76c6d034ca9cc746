"""Fixtures shared by several test modules."""

import pytest
from rosbags.typesys.store import Typestore

from tests.test_scans_bag import ros1_store, ros2_store


@pytest.fixture(scope="module")
def ts2() -> Typestore:
    """The ROS 2 message types (rosbags typestore)."""
    return ros2_store()


@pytest.fixture(scope="module")
def ts1() -> Typestore:
    """The ROS 1 message types (rosbags typestore)."""
    return ros1_store()
