"""Fixtures shared by several test modules."""

from collections.abc import Iterator
from typing import Any

import pytest
from rosbags.typesys.store import Typestore

from tests.test_scans_bag import ros1_store, ros2_store


@pytest.fixture
def robot() -> Iterator[Any]:
    """A fake robot (`tests.ros_fixtures.FakeRobot`) in a ROS domain of its own: ``(domain, robot)``."""
    from tests.ros_fixtures import FakeRobot, claim_domain

    domain = claim_domain()
    fake = FakeRobot(domain)
    yield domain, fake
    fake.close()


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
    """Load (on a fresh machine: compile, about 20 s) the search kernels before any test.

    Tests that wait for a search with a timeout, like the GUI's, would otherwise pay the
    first compile inside that timeout.
    """
    import localizer

    assert localizer.warm_up()


# ---------------------------------------------------------------- browser tests (tests/gui_harness.py)
@pytest.fixture(scope="module")
def hub() -> Iterator[Any]:
    """The browser tool serving the bundled demo."""
    from tests.gui_harness import demo_present, serving

    if not demo_present():
        pytest.skip("the bundled demo is missing")
    with serving() as application:
        yield application


@pytest.fixture(scope="module")
def context(request: pytest.FixtureRequest) -> Iterator[Any]:
    """A headless Chromium window of the module's ``VIEWPORT`` (1366 x 768 by default)."""
    from tests.gui_harness import VIEWPORT, browser_window

    with browser_window(getattr(request.module, "VIEWPORT", VIEWPORT)) as ctx:
        yield ctx


@pytest.fixture(scope="module")
def page(hub: Any, context: Any) -> Any:
    """A tab on ``hub``, once its **Run search** is up."""
    from tests.gui_harness import open_page

    return open_page(hub, context)


@pytest.fixture(scope="module")
def app(hub: Any, page: Any) -> Any:
    """The page's tab: its session (state, panels, scene)."""
    return hub.newest()
