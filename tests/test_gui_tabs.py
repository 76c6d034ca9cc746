"""A session per browser tab (issue 9, item 6), in a real headless Chromium.

One server (the demo) and two tabs of one browser window, as a user opens them: each
has its own settings, map and candidates; a map loaded in one tab does not cancel the
other tab's search; a reload brings back the tab's own state, not the other's.
"""

from __future__ import annotations

import threading
from pathlib import Path

import pytest
import yaml

from tests.gui_harness import close_notices, demo_present, open_folder, open_tab
from tests.wait import wait_until

pytestmark = pytest.mark.e2e

from app import warmup  # noqa: E402
from app.server import GloblocApp  # noqa: E402
from app.session import Session  # noqa: E402
from localizer import save_map  # noqa: E402
from tests.test_app_unit import room  # noqa: E402

VIEWPORT = (1100, 720)

if not demo_present():
    pytest.skip("the bundled demo is missing", allow_module_level=True)


def set_top_k(page, k: int) -> None:
    open_folder(page, "Search settings")
    box = page.get_by_label("Top K")
    box.fill(str(k))
    box.press("Tab")
    page.get_by_text(f"top {k}", exact=False).first.wait_for(timeout=10000)  # the folder's title says it


def upload(page, button: str, path: Path) -> None:
    with page.expect_file_chooser() as chooser:
        page.get_by_role("button", name=button).click()
    chooser.value.set_files(str(path))


@pytest.fixture(scope="module")
def tabs(hub: GloblocApp, context) -> tuple[tuple[object, Session], tuple[object, Session]]:
    return open_tab(hub, context), open_tab(hub, context)


def test_two_tabs_have_their_own_sessions(hub: GloblocApp, tabs) -> None:
    (page_a, a), (page_b, b) = tabs
    assert a is not b and a.state is not b.state and a.worker is not b.worker
    assert a.state.prepared is b.state.prepared  # the same map, prepared once underneath
    set_top_k(page_a, 3)
    assert a.state.inputs.top_k == 3 and b.state.inputs.top_k == 5  # settings are the tab's
    page_b.get_by_role("button", name="Run search").click()
    page_b.get_by_text("▶#1").wait_for(timeout=60000)
    assert len(b.state.candidates) == 5 and not a.state.candidates
    assert page_a.get_by_text("No candidates yet", exact=False).is_visible()  # A shows none of B's
    page_a.get_by_role("button", name="Run search").click()
    page_a.get_by_text("▶#1").wait_for(timeout=60000)
    assert len(a.state.candidates) == 3 and len(b.state.candidates) == 5


def test_a_map_loaded_in_one_tab_leaves_the_other_tabs_search(hub: GloblocApp, tabs, tmp_path: Path,
                                                               monkeypatch: pytest.MonkeyPatch) -> None:
    (page_a, a), (page_b, b) = tabs
    close_notices(page_a)
    held = threading.Event()  # A's search waits "for the kernels" until the map is in B
    monkeypatch.setattr(warmup, "KERNELS_WARM", held)
    page_a.get_by_role("button", name="Run search").click()
    wait_until(lambda: a.worker.running, what="A's search")
    yaml_path = save_map(room(0.0), tmp_path / "room.yaml")
    image = yaml_path.parent / yaml.safe_load(yaml_path.read_text())["image"]
    open_folder(page_b, "Map · ")
    upload(page_b, "Upload map YAML", yaml_path)
    page_b.get_by_text("Map YAML read", exact=True).wait_for(timeout=10000)
    upload(page_b, "Upload map image", image)
    page_b.locator(".mantine-Notification-root", has_text="Map loaded").wait_for(timeout=20000)
    assert b.state.grid.source.endswith("room.yaml") and not b.state.candidates
    assert a.worker.running and a.state.grid.source.endswith("intel.yaml")  # A's search goes on
    held.set()
    page_a.get_by_text("Done in", exact=False).wait_for(timeout=60000)
    assert page_a.get_by_text("Search cancelled", exact=False).count() == 0
    assert len(a.state.candidates) == 3 and a.state.grid.source.endswith("intel.yaml")
    assert page_a.get_by_text("Map · intel.yaml", exact=False).is_visible()
    assert page_b.get_by_text("Map · room.yaml", exact=False).is_visible()


def test_a_reload_brings_back_the_tabs_own_state(hub: GloblocApp, tabs) -> None:
    (page_a, a), (page_b, b) = tabs
    n = len(hub.sessions)
    page_b.reload()
    page_b.get_by_text("Map · room.yaml", exact=False).wait_for(timeout=30000)
    wait_until(lambda: b.client is not None and b.attached == 2, what="B's session on its new page")
    page_a.reload()
    page_a.get_by_text("▶#1").wait_for(timeout=30000)
    wait_until(lambda: a.client is not None and a.attached == 2, what="A's session on its new page")
    assert page_a.get_by_text("Map · intel.yaml", exact=False).is_visible() and len(a.state.candidates) == 3
    assert len(hub.sessions) == n  # no new session: each page found its tab's
