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


@pytest.fixture(scope="session", autouse=True)
def _private_map_cache(tmp_path_factory: pytest.TempPathFactory) -> None:
    """Every CLI or server a test starts keeps its prepared maps in a folder of the test run,
    never in the user's ``~/.cache/globloc``."""
    import os

    os.environ["GLOBLOC_CACHE_DIR"] = str(tmp_path_factory.mktemp("globloc-cache"))


@pytest.fixture(scope="session", autouse=True)
def _kernels_loaded() -> None:
    """Load (on a fresh machine: compile, about 1.5 min) the search kernels before any test.

    Tests that wait for a search with a timeout, like the GUI's, would otherwise pay the
    first compile inside that timeout.
    """
    import localizer

    assert localizer.warm_up()
