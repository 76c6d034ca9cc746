"""``globloc serve --ros`` in a real headless Chromium, against a fake robot on loopback DDS.

The robot publishes the shared Intel map latched before the server starts and a lidar
stream from the shared log; the page must show the connection, take the live scans with
one click, find the logged pose, publish nothing until **Send to robot** is clicked, and
then deliver exactly the selected candidate to the robot's ``/initialpose`` subscriber.
The copy button must put the exact ``ros2 topic pub`` line on the clipboard. The test
prints the time from the first scan the node received to candidates on screen.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Iterator
from importlib.util import find_spec

import pytest

pytestmark = [
    pytest.mark.e2e,
    pytest.mark.realdata,
    pytest.mark.skipif(any(find_spec(m) is None for m in ("rclpy", "nav_msgs", "sensor_msgs", "geometry_msgs")),
                       reason="rclpy or its message packages are not installed (pip install 'globloc[ros]')"),
]

from app.cli import DEMO_MAP  # noqa: E402
from app.server import GloblocApp, start  # noqa: E402
from localizer import load_map  # noqa: E402
from localizer.export import covariance_6x6, ros2_pub_command  # noqa: E402
from localizer.geometry import quaternion_to_yaw, wrap_angle  # noqa: E402
from localizer.ros import RosConfig, RosLink  # noqa: E402
from localizer.scans import read_scans  # noqa: E402
from tests.gui_harness import ARGS, CHROMIUM, dismiss_webgl_notice, open_folder, sync_api  # noqa: E402
from tests.ros_fixtures import INTEL_LOG, FakeRobot, claim_domain  # noqa: E402
from tests.wait import wait_until  # noqa: E402


@pytest.fixture(scope="module")
def robot() -> Iterator[tuple[int, FakeRobot, object]]:
    if not INTEL_LOG.is_file():
        pytest.skip("shared data (../shared/data) is absent")
    scan = read_scans(INTEL_LOG)[15]
    domain = claim_domain()
    fake = FakeRobot(domain)
    fake.publish_map(load_map(DEMO_MAP))  # map_server at boot: before globloc starts
    stop = threading.Event()

    def lidar() -> None:
        while not stop.is_set():
            fake.publish_scan(scan)
            time.sleep(0.1)

    thread = threading.Thread(target=lidar, daemon=True)
    yield domain, fake, (scan, thread, stop)
    stop.set()
    if thread.is_alive():
        thread.join()
    fake.close()


def _tab(app: GloblocApp):
    """The page's state and panels: the app itself, or its newest tab's session where tabs have their own."""
    newest = getattr(app, "newest", None)
    return newest() if newest is not None else app


@pytest.fixture(scope="module")
def hub(robot) -> Iterator[GloblocApp]:
    domain = robot[0]
    link = RosLink(RosConfig(domain_id=domain, keep=5))
    application = start(None, [], port=0, ros=link)
    yield application
    for tab in [*getattr(application, "sessions", {}).values(), application]:
        if getattr(tab, "ros_panel", None) is not None:
            tab.ros_panel.stop()
        if hasattr(tab, "worker"):
            tab.worker.cancel()
    application.server.stop()
    link.close()


@pytest.fixture(scope="module")
def page(hub: GloblocApp) -> Iterator[object]:
    app = hub
    with sync_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), args=ARGS)
        context = browser.new_context(viewport={"width": 1366, "height": 768})
        context.grant_permissions(["clipboard-read", "clipboard-write"])
        pg = context.new_page()
        pg.goto(f"http://127.0.0.1:{app.server.get_port()}")
        yield pg
        browser.close()


def test_page_shows_the_connection_and_takes_the_robots_map(hub: GloblocApp, page, robot) -> None:
    app = hub
    domain = robot[0]
    page.get_by_role("button", name="Run search").wait_for(timeout=20000)
    dismiss_webgl_notice(page)
    page.get_by_text(f"Robot · ROS 2 domain {domain}").wait_for(timeout=10000)
    page.get_by_text("map on /map: 626 x 760 cells at 0.05 m, frame map").wait_for(timeout=15000)
    wait_until(lambda: _tab(app).state.grid.source == "/map", what="the page to take the robot's map")
    page.get_by_text("scans on /scan: none yet").wait_for(timeout=5000)


def test_live_scans_search_and_send_to_robot(hub: GloblocApp, page, robot, capsys) -> None:
    _, fake, (scan, thread, _) = robot
    app = _tab(hub)
    thread.start()  # the lidar starts now: the clock runs from its first scan
    link = app.ros_panel.link if app.ros_panel is not None else None
    assert link is not None
    wait_until(lambda: len(link.scans()) >= 3, what="three live scans")
    page.get_by_text("scans on /scan: ").filter(has_text="kept, last").first.wait_for(timeout=10000)
    t_shown = time.monotonic()
    page.get_by_role("button", name="Use last scans").click()
    wait_until(lambda: len(app.state.scans) >= 3, what="the live scans in the page")
    t_taken = time.monotonic()
    page.get_by_role("button", name="Run search").click()
    wait_until(lambda: bool(app.state.candidates), timeout=40, what="the search result")
    t_found = time.monotonic()
    page.get_by_text("▶#1").wait_for(timeout=40000)
    on_screen = time.monotonic()
    assert link.first_scan_time is not None
    t0 = link.first_scan_time
    with capsys.disabled():
        print(f"\nfirst scan received -> candidates on screen: {on_screen - t0:.2f} s (scans shown in the page "
              f"{t_shown - t0:.2f} s, taken {t_taken - t0:.2f} s, search done {t_found - t0:.2f} s; "
              f"page says: {app.search_panel.md_status.content})")
    best = app.state.candidates[0]
    x, y, yaw = best.pose
    ref = scan.reference_pose
    assert math.hypot(x - ref[0], y - ref[1]) < 0.25 and abs(wrap_angle(yaw - ref[2])) < math.radians(3.0)
    time.sleep(0.5)
    assert fake.received == []  # nothing before the click
    k, cand, text = app.state.export_yaml()
    page.get_by_role("button", name="Send to robot").click()
    wait_until(lambda: len(fake.received) == 1, what="/initialpose at the robot")
    page.get_by_text("1 subscriber(s) matched").first.wait_for(timeout=10000)
    msg = fake.received[0]
    assert msg.header.frame_id == "map"
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    assert (p.x, p.y) == pytest.approx(cand.pose[:2], abs=5e-4)  # the export's 1 mm (issue 20)
    assert quaternion_to_yaw(q.x, q.y, q.z, q.w) == pytest.approx(cand.pose[2], abs=1e-4)
    assert list(msg.pose.covariance) == pytest.approx(covariance_6x6(cand.covariance), rel=5e-3)
    time.sleep(0.3)
    assert len(fake.received) == 1  # one click, one message

    open_folder(page, "Details")
    page.get_by_role("button", name="Copy ros2 topic pub command").click()
    page.locator("button", has_text="Copied ✓").wait_for(timeout=5000)
    assert page.evaluate("navigator.clipboard.readText()") == ros2_pub_command(text)


def test_use_the_last_seconds_takes_a_span_and_says_what_it_is(hub: GloblocApp, page, robot) -> None:
    """The fake robot publishes no /odom: the span is taken whole and said to be stationary."""
    app = _tab(hub)
    seconds = page.get_by_label("Drive seconds")
    seconds.fill("3")
    seconds.press("Tab")
    page.get_by_role("button", name="Use the last N seconds").click()
    page.get_by_text("searched as taken standing still").first.wait_for(timeout=10000)
    n = len(app.state.scans)
    assert n >= 2 and (app.state.first, app.state.last) == (0, n - 1)
    assert all(s.odom_pose is None for s in app.state.scans)
