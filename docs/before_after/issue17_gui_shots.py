"""Shots of the Map folder's calibration (issue 17, item 5) at 1366 x 768 and 1920 x 1080.

The states, in the order a user meets them: uncalibrated, a log refused (error), calibrating
(the progress bar; the calibration is held part way so the shot can be taken), calibrated,
and the verdict re-judged in the profile's words. The room, its scan and its logs are those
of ``tests/test_gui_calibrate.py``. Run it from the checkout::

    PYTHONPATH=. .venv/bin/python docs/before_after/issue17_gui_shots.py docs/before_after

It writes ``issue17_gui_<state>_<w>x<h>.png``. Every wait is for what the page shows.
"""

from __future__ import annotations

import os
import sys
import tempfile
import threading
from pathlib import Path

SIZES = ((1366, 768), (1920, 1080))


def main(out: Path) -> None:
    """Save the shots into ``out``."""
    import localizer
    from app.panels import calibrate as panel

    localizer.warm_up()
    hold, real = threading.Event(), panel.calibrate
    go_on = threading.Event()

    def held(*args, progress, **kwargs):  # type: ignore[no-untyped-def]
        def report(fraction: float) -> None:
            progress(fraction)
            if fraction > 0.3 and hold.is_set():
                go_on.wait(120)

        return real(*args, progress=report, **kwargs)

    panel.calibrate = held  # type: ignore[assignment]
    out.mkdir(parents=True, exist_ok=True)
    for size in SIZES:
        hold.clear()
        go_on.clear()
        os.environ["GLOBLOC_CACHE_DIR"] = tempfile.mkdtemp(prefix="issue17-cache-")  # uncalibrated at each size
        shoot_all(out, size, hold, go_on)


def shoot_all(out: Path, size: tuple[int, int], hold: threading.Event, go_on: threading.Event) -> None:
    """The shots at one window size, on a server of their own (a fresh map, uncalibrated)."""
    from tests import test_gui_calibrate as t
    from tests.gui_harness import (
        browser_window,
        close_notices,
        dismiss_webgl_notice,
        open_folder,
        open_page,
        serving,
        settle,
    )
    from tests.test_scans_bag import ros1_store, ros2_store
    from tests.wait import wait_until

    class Tmp:
        def mktemp(self, name: str) -> Path:
            return Path(tempfile.mkdtemp(prefix=f"issue17-{name}-"))

    w, h = size
    map_path, scan, log, bad = t.files.__wrapped__(Tmp(), ros1_store(), ros2_store())
    with serving(map_path, [scan]) as hub, browser_window(size) as ctx:
        page = open_page(hub, ctx)
        app = hub.newest()

        def shoot(state: str, at: str | None = "Calibrate from a log") -> None:
            if at is not None:
                page.get_by_role("button", name=at).scroll_into_view_if_needed()
            settle(page, frames=4)
            page.screenshot(path=str(out / f"issue17_gui_{state}_{w}x{h}.png"))

        dismiss_webgl_notice(page)
        page.get_by_role("button", name="Run search").click()
        page.get_by_text("▶#1").wait_for(timeout=120000)
        close_notices(page)
        open_folder(page, "Map · ")
        t.calibration_line(page)
        shoot("uncalibrated")
        t.upload(page, "Calibrate from a log", bad["corridor.log"])
        t.notices(page, "Calibration failed").first.wait_for(timeout=60000)
        wait_until(lambda: not app.calibrator.running, timeout=60, what="the failed calibration's end")
        shoot("error")
        close_notices(page)
        hold.set()
        t.upload(page, "Calibrate from a log", log)
        wait_until(lambda: app.calibrate_panel.progress.value > 30, timeout=120, what="the bar part way")
        page.get_by_text("Calibrating: ", exact=False).wait_for(timeout=30000)
        shoot("calibrating")
        go_on.set()
        t.notices(page, "Map calibrated").first.wait_for(timeout=120000)
        wait_until(lambda: t.calibration_line(page).startswith("Calibrated"), what="the calibrated line")
        shoot("calibrated")
        page.get_by_role("button", name="Run search").scroll_into_view_if_needed()
        page.locator("p").filter(has_text="Does this scan belong to this map?").first.wait_for(timeout=30000)
        shoot("verdict", at=None)


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path("docs/before_after"))
