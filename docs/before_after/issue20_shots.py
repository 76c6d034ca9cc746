"""Before/after shots of issue 20 at 1366 x 768: items 1, 3, 5, 8 and 9, on any checkout.

Drives the page only as a user does (clicks, uploads, typed fields), so the same script
shoots the old code and the new. Run it with the checkout first on the path::

    git worktree add --detach /tmp/old20 5efb842
    PYTHONPATH=/tmp/old20 .venv/bin/python docs/before_after/issue20_shots.py /tmp/old20 before docs/before_after
    PYTHONPATH=. .venv/bin/python docs/before_after/issue20_shots.py . after docs/before_after

The waits are for what the page shows; the one wait for a time is item 1's claim itself
(what is left 5 s after the upload ended).
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

SIZE = (1366, 768)


def main(root: Path, tag: str, out: Path) -> None:
    """Save ``issue20_item<N>_<tag>.png`` for items 1, 3, 5, 8 and 9 into ``out``."""
    import importlib.util

    sys.path.insert(0, str(root))
    from playwright.sync_api import sync_playwright

    from app.cli import DEMO_MAP, DEMO_SCAN
    from app.server import start
    from localizer.maps import save_map
    from localizer.scans import to_echo_yaml
    from tests.gui_harness import ARGS, close_notices, dismiss_webgl_notice, open_folder, settle
    from tests.synth import raycast
    from tests.test_drive import door_corridor, drive_scans, robotlaser_log

    here = Path(__file__).resolve().parents[2] / "tests" / "test_gui_newcomer.py"  # this checkout's map
    spec = importlib.util.spec_from_file_location("newcomer", here)
    assert spec is not None and spec.loader is not None
    newcomer = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(newcomer)
    unseen_building = newcomer.unseen_building

    tmp = Path(tempfile.mkdtemp(prefix="issue20-"))
    grid, _ = unseen_building()
    unseen_map = save_map(grid, tmp / "unseen.yaml")
    elsewhere = tmp / "scan_elsewhere.yaml"  # a scan from the unseen building, for the demo map
    elsewhere.write_text(to_echo_yaml(raycast(grid, (22.0, 47.0, 0.4), n_beams=360, range_max=20.0)))
    corridor = door_corridor()
    corridor_map = save_map(corridor, tmp / "corridor.yaml")
    log = tmp / "drive.log"
    log.write_text(robotlaser_log(drive_scans(corridor, 2.0, 20.0, step=1.0)))
    out.mkdir(parents=True, exist_ok=True)

    def shoot(page, item: int) -> None:
        settle(page, frames=6)
        page.screenshot(path=str(out / f"issue20_item{item}_{tag}.png"))

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path="/usr/bin/chromium", args=ARGS)

        def page_on(app):
            page = browser.new_page(viewport={"width": SIZE[0], "height": SIZE[1]})
            page.goto(f"http://127.0.0.1:{app.server.get_port()}")
            page.get_by_role("button", name="Run search").wait_for(timeout=120_000)
            dismiss_webgl_notice(page)
            return page

        def upload(page, button: str, path: Path) -> None:
            with page.expect_file_chooser() as chooser:
                page.get_by_role("button", name=button).click()
            chooser.value.set_files(str(path))

        # Items 1, 9: the demo; two uploads; then the search and the Details fold.
        app = start(DEMO_MAP, [DEMO_SCAN], port=0)
        try:
            page = page_on(app)
            for _ in range(2):
                open_folder(page, "Scans · ")
                upload(page, "Upload scans", DEMO_SCAN)
                page.locator(".mantine-Notification-root", has_text="Scans loaded").first.wait_for(timeout=60_000)
            time.sleep(5.0)  # the claim: what is left 5 s after the upload ended
            shoot(page, 1)
            close_notices(page)
            page.get_by_role("button", name="Run search").click()
            page.get_by_text("Done in", exact=False).wait_for(timeout=900_000)  # a fresh checkout compiles its kernels
            close_notices(page)
            page.get_by_text("Details: ros2 command", exact=False).click()
            page.locator("svg.tabler-icon-chevron-up").last.wait_for(timeout=10_000)
            shoot(page, 9)
            page.close()
        finally:
            app.server.stop()
        # Item 8: a scan from another building on the demo map: the longest verdict.
        app = start(DEMO_MAP, [elsewhere], port=0)
        try:
            page = page_on(app)
            page.get_by_role("button", name="Run search").click()
            page.get_by_text("Does this scan belong to this map?", exact=False).first.wait_for(timeout=600_000)
            close_notices(page)
            shoot(page, 8)
            page.close()
        finally:
            app.server.stop()
        # Item 3: a 20 m drive, all of it picked: refused.
        app = start(corridor_map, [log], port=0)
        try:
            page = page_on(app)
            open_folder(page, "Scans · ")
            last = page.get_by_label("Last scan")
            last.fill("21" if tag == "after" else "20")  # the old fields were 0-based
            last.press("Tab")
            page.get_by_text("21 scan(s); using", exact=False).wait_for(timeout=30_000)
            page.get_by_role("button", name="Run search").click()
            page.get_by_text("Search failed", exact=False).first.wait_for(timeout=600_000)
            close_notices(page)
            shoot(page, 3)
            page.close()
        finally:
            app.server.stop()
        # Item 5: the 30 x 90 m map with one-cell walls, at whole-map view.
        app = start(unseen_map, [elsewhere], port=0)
        try:
            page = page_on(app)
            deadline = time.monotonic() + 60
            while app.newest().state.m_per_px is None and time.monotonic() < deadline:
                time.sleep(0.05)  # the page has reported its camera: the whole-map view
            close_notices(page)
            shoot(page, 5)
            page.close()
        finally:
            app.server.stop()
        browser.close()


if __name__ == "__main__":
    main(Path(sys.argv[1]).resolve(), sys.argv[2], Path(sys.argv[3]).resolve())
