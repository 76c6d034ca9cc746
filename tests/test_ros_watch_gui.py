"""The Watch folder of ``globloc serve --ros`` in a real headless Chromium, against a fake robot on loopback DDS.

The robot drives the calibrated synthetic room of `tests.test_ros_watch` and its stack's
pose jumps 3 m away; the folder must show the watchdog turning lost and its proposal,
publish nothing until **Send proposal to /initialpose** is clicked, then deliver the
proposal (carried to where the robot is) to the robot's ``/initialpose`` subscriber once.
A screenshot of the page at 1366 x 768 is taken; with ``GLOBLOC_WATCH_SHOT=1`` it replaces
``docs/watch_panel.png`` (the one the docs show), else it stays in the test's folder.
"""

from __future__ import annotations

import math
import os
import shutil
from collections.abc import Iterator
from importlib.util import find_spec
from pathlib import Path

import pytest

pytestmark = [
    pytest.mark.e2e,
    pytest.mark.skipif(any(find_spec(m) is None for m in ("rclpy", "nav_msgs", "sensor_msgs", "geometry_msgs",
                                                          "std_msgs")),
                       reason="rclpy or its message packages are not installed (pip install 'globloc[ros]')"),
]

from app.server import GloblocApp, start  # noqa: E402
from localizer.calibrate_io import beside, write_profile  # noqa: E402
from localizer.ros import RosConfig, RosLink  # noqa: E402
from tests.gui_harness import ARGS, CHROMIUM, dismiss_webgl_notice, open_folder, sync_api  # noqa: E402
from tests.ros_fixtures import FakeRobot, assert_near, claim_domain  # noqa: E402
from tests.test_ros_watch import Drive, _msg_pose, room  # noqa: E402, F401 (room: the fixture)
from tests.wait import wait_until  # noqa: E402

SHOT = Path(__file__).resolve().parent.parent / "docs" / "watch_panel.png"


@pytest.fixture(scope="module")
def served(room) -> Iterator[tuple[GloblocApp, FakeRobot, Drive]]:  # noqa: F811 (the fixture above)
    map_path, _, grid, _, profile, scans = room
    write_profile(beside(map_path), profile)  # as globloc calibrate --beside does
    domain = claim_domain()
    fake = FakeRobot(domain)
    fake.publish_map(grid)
    link = RosLink(RosConfig(domain_id=domain))
    app = start(map_path, [], port=0, ros=link)
    drive = Drive(fake, scans, jump_at=60)
    yield app, fake, drive
    drive.stop()
    for session in list(app.sessions.values()):
        session.forget()
    app.server.stop()
    if app.watch_link is not None:
        app.watch_link.close()
    link.close()
    fake.close()


def test_the_watch_folder_shows_the_proposal_and_the_click_sends_it(served, tmp_path) -> None:
    app, fake, drive = served
    assert app.watch_link is not None, app.watch_note
    with sync_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), args=ARGS)
        page = browser.new_context(viewport={"width": 1366, "height": 768}).new_page()
        page.goto(f"http://127.0.0.1:{app.server.get_port()}")
        page.get_by_role("button", name="Run search").wait_for(timeout=20000)
        dismiss_webgl_notice(page)
        open_folder(page, "Watch · lost-robot watchdog")
        drive.start()
        page.get_by_text("✓ tracking").first.wait_for(timeout=60000)
        page.get_by_text("the robot's /map is the same").first.wait_for(timeout=10000)
        send = page.get_by_role("button", name="Send proposal to /initialpose")
        assert send.is_disabled()
        page.get_by_text("Proposal:").first.wait_for(timeout=90000)
        page.get_by_text("✗ LOST").first.wait_for(timeout=5000)
        wait_until(lambda: send.is_enabled(), what="the Send button enabled")
        view = app.watch_link.view()
        assert view.proposal is not None
        assert_near(view.proposal.pose, drive.truth_at(view.proposal.stamp))
        page.get_by_text("Watch · lost-robot watchdog").first.evaluate("e => e.scrollIntoView({block: 'start'})")
        page.wait_for_timeout(500)  # a frame for the drawing (the screenshot only: nothing is checked on it)
        shot = tmp_path / SHOT.name
        page.screenshot(path=str(shot))
        assert shot.stat().st_size > 10_000
        if os.environ.get("GLOBLOC_WATCH_SHOT") == "1":
            shutil.copyfile(shot, SHOT)
        assert fake.received == []  # nothing before the click
        send.click()
        wait_until(lambda: len(fake.received) == 1, what="/initialpose at the robot")
        page.get_by_text("1 subscriber(s) matched").first.wait_for(timeout=10000)
        assert_near(_msg_pose(fake.received[0]), drive.pose(drive.k - 1)[0], 0.3, 3.0)  # where the robot is now
        page.get_by_text("✓ tracking").first.wait_for(timeout=60000)  # the stack took it
        page.get_by_text("Last proposal:").first.wait_for(timeout=5000)
        assert len(fake.received) == 1 and math.isfinite(app.watch_link.view().statistic)
        browser.close()
