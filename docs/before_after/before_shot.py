"""The "before" shots of issue 11: the page at 689ab7b right after Run search, as a user saw it.

No scroll and the default uncertainty scale (the old ``scripts/screenshot.py`` set ×20 and
scrolled the table into view, which is not what a user got). Run it on a checkout of
the old commit::

    git worktree add --detach /tmp/old 689ab7b   # with ../shared beside it
    cd /tmp/old && PYTHONPATH=/tmp/old /work/main/.venv/bin/python \
        /work/main/docs/before_after/before_shot.py /tmp/old docs/before_after
"""

from __future__ import annotations

import importlib.util
import sys
import time
from pathlib import Path


def main(old_root: Path, out: Path) -> None:
    """Save ``before_<w>x<h>.png`` at both sizes into ``out``."""
    sys.path.insert(0, str(old_root))
    from playwright.sync_api import sync_playwright

    from app.cli import DEMO_MAP, DEMO_SCAN
    from app.server import start

    spec = importlib.util.spec_from_file_location("old_shot", old_root / "scripts" / "screenshot.py")
    assert spec is not None and spec.loader is not None
    shot = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(shot)
    app = start(DEMO_MAP, [DEMO_SCAN], port=0)
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path="/usr/bin/chromium", args=shot.ARGS)
            for w, h in ((1366, 768), (1920, 1080)):
                page = browser.new_page(viewport={"width": w, "height": h})
                page.goto(f"http://127.0.0.1:{app.server.get_port()}")
                shot._dismiss_webgl_notice(page)
                run = page.get_by_role("button", name="Run search")
                run.wait_for(timeout=120_000)
                run.click()
                page.get_by_text("▶#1").wait_for(state="attached", timeout=120_000)
                time.sleep(4.0)
                page.screenshot(path=str(out / f"before_{w}x{h}.png"))
                page.close()
            browser.close()
    finally:
        app.server.stop()


if __name__ == "__main__":
    main(Path(sys.argv[1]).resolve(), Path(sys.argv[2]).resolve())
