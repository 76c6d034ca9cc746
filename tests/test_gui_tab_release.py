"""Closed tabs are released, and tabs are bounded (issue 19, items 11 and 13), in headless Chromium.

A reload within the grace (`app.server.DETACHED_S`) finds its tab's session; a tab closed
for longer is forgotten and its session collected. Past `app.server.MAX_SESSIONS` a new
page is told so in one line, and a tab without a page makes room first. An upload over
its limit is refused from its declared size, before the server holds any of its bytes.
"""

from __future__ import annotations

import gc
import weakref
from pathlib import Path
from typing import Any

import pytest

from tests.gui_harness import open_folder, open_page, open_tab
from tests.wait import wait_until

pytestmark = pytest.mark.e2e

from app import server as app_server  # noqa: E402
from app.server import GloblocApp  # noqa: E402
from localizer import limits  # noqa: E402

VIEWPORT = (1100, 720)


def _notice(page: Any, text: str) -> Any:
    return page.locator(".mantine-Notification-root", has_text=text)


def _reload_then_close(hub: GloblocApp, context: Any, monkeypatch: pytest.MonkeyPatch) -> tuple[str, Any]:
    """Open a tab, reload it, close it; its id and a weak reference to its session.

    A function of its own: Playwright reads its callers' frames' locals (for its call
    logs), and such a snapshot would keep the session alive in the test's frame.
    """
    page, session = open_tab(hub, context)
    page.reload()
    page.get_by_role("button", name="Run search").wait_for(timeout=60000)
    wait_until(lambda: session.attached == 2 and session.client is not None, timeout=60, what="the reload's page")
    assert hub.sessions[session.tab] is session  # a reload within the grace is the same tab
    monkeypatch.setattr(app_server, "DETACHED_S", 2.0)
    page.close()
    return session.tab, weakref.ref(session)


def test_a_reload_keeps_the_tab_and_a_closed_tab_is_released(hub: GloblocApp, context: Any,
                                                             monkeypatch: pytest.MonkeyPatch) -> None:
    tab, released = _reload_then_close(hub, context, monkeypatch)
    wait_until(lambda: tab not in hub.sessions, timeout=60, what="the closed tab to be forgotten")

    def collected() -> bool:
        gc.collect()
        return released() is None

    wait_until(collected, timeout=30, what="the closed tab's session to be collected")


def test_past_the_bound_a_new_page_is_told_in_one_line(hub: GloblocApp, context: Any,
                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    wait_until(lambda: not hub.sessions, timeout=60, what="no tab left from before")
    monkeypatch.setattr(app_server, "MAX_SESSIONS", 2)
    monkeypatch.setattr(app_server, "DETACHED_S", 600.0)  # pageless tabs stay: the bound must make room
    page_a, a = open_tab(hub, context)
    page_b, b = open_tab(hub, context)
    page_c = open_page(hub, context, ready=False)
    refused = _notice(page_c, "Too many open tabs: this server keeps 2.")
    refused.wait_for(timeout=60000)
    assert set(hub.sessions) == {a.tab, b.tab} and page_c.get_by_role("button", name="Run search").count() == 0
    page_b.close()
    wait_until(lambda: b.client is None, timeout=60, what="B's page to go away")
    page_c.reload()  # the oldest tab without a page makes room
    page_c.get_by_role("button", name="Run search").wait_for(timeout=60000)
    wait_until(lambda: len(hub.sessions) == 2 and b.tab not in hub.sessions, timeout=60, what="C's session")
    assert a.tab in hub.sessions and a.client is not None  # a live tab is never dropped
    page_a.close()
    page_c.close()


def test_an_upload_over_its_limit_is_refused_before_its_bytes_are_held(hub: GloblocApp, context: Any,
                                                                       tmp_path: Path) -> None:
    from viser._messages import FileTransferPart

    page, session = open_tab(hub, context)
    wait_until(lambda: session.client is not None, timeout=60, what="the tab's page")
    client = session.client
    assert client is not None
    held: list[int] = [0]

    def probe(_client_id: int, message: Any) -> None:  # runs after viser's and the guard's handlers
        for state in list(client.gui._current_file_upload_states.values()):
            held[0] = max(held[0], int(state["transferred_bytes"]))

    client._websock_connection.register_handler(FileTransferPart, probe)
    big = tmp_path / "big.yaml"
    with big.open("wb") as f:  # 50 MB, over the map YAML's 16 MiB limit
        f.write(b"image: big.pgm\n")
        f.truncate(50_000_000)
    open_folder(page, "Map · ")
    with page.expect_file_chooser() as chooser:
        page.get_by_role("button", name="Upload map YAML").click()
    chooser.value.set_files(str(big))
    notice = _notice(page, "Upload refused")
    notice.wait_for(timeout=60000)
    assert f"big.yaml: the upload has 50000000 bytes, {limits.over('record_bytes', 'bytes')}" in notice.inner_text()
    assert held[0] == 0 and not client.gui._current_file_upload_states  # no byte of it was kept
    assert session.map_panel.up_yaml.value.name == ""  # the panel never saw it
    # The page's own progress notice is gone and its button works again.
    wait_until(lambda: page.get_by_text("Uploading big.yaml", exact=False).count() == 0, timeout=30,
               what="the page's upload notice to close")
    assert page.get_by_role("button", name="Upload map YAML").is_enabled()
    page.close()
