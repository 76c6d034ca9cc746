"""Screenshot of the browser tool on the bundled demo, and its serve-to-candidates time.

1. Times ``globloc serve`` (a subprocess, as a user starts it) until the candidates are
   on screen in headless Chromium: start, page load, **Run search**, table shown.
2. Starts the app in-process, runs the search, selects candidate #1 and saves
   ``docs/screenshot.png`` (ellipses and wedges at the page's automatic scale, which it
   states under the table).

Needs Debian's chromium at ``/usr/bin/chromium``. Run: ``.venv/bin/python scripts/screenshot.py``;
``--size 1366x768 --out /tmp/shot.png --no-timing`` takes only a screenshot, of another size
and elsewhere.
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from playwright.sync_api import Page, sync_playwright  # noqa: E402

from app.cli import DEMO_MAP, DEMO_SCAN  # noqa: E402
from app.server import start  # noqa: E402

CHROMIUM = "/usr/bin/chromium"
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync"]
VIEW_W, VIEW_H = 1366, 768
OUT = ROOT / "docs" / "screenshot.png"


def _run_search_and_wait(page: Page, timeout_ms: float = 120_000) -> None:
    page.get_by_role("button", name="Run search").wait_for(timeout=timeout_ms)
    page.get_by_role("button", name="Run search").click()
    page.get_by_text("▶#1").wait_for(timeout=timeout_ms)


def _dismiss_webgl_notice(page: Page, timeout_ms: float = 3000) -> None:
    notice = page.locator(".mantine-Notification-root", has_text="Software WebGL")
    try:
        notice.wait_for(timeout=timeout_ms)
        notice.locator("button").first.click()
    except Exception:  # no notice in a hardware-accelerated browser
        pass


def _close_notices(page: Page) -> None:
    """Close every notification (they sit over the map's top-left corner)."""
    buttons = page.locator(".mantine-Notification-root button")
    for _ in range(buttons.count()):
        try:
            buttons.first.click(timeout=2000)
        except Exception:  # gone by itself meanwhile
            break


def time_serve_to_candidates() -> dict[str, float]:
    """Seconds from launching ``globloc serve`` to the URL, the page and the candidates."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(
        [sys.executable, "-c", "from app.cli import main; main()", "serve", "--port", "0"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )
    try:
        assert proc.stdout is not None
        for line in proc.stdout:
            match = re.search(r"http://[\w.]+:(\d+)", line)
            if match and "globloc" in line:
                port = int(match.group(1))
                break
        else:
            raise RuntimeError("globloc serve exited without printing its URL")
        t_url = time.perf_counter() - t0
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
            page = browser.new_page(viewport={"width": VIEW_W, "height": VIEW_H})
            page.goto(f"http://127.0.0.1:{port}")
            page.get_by_role("button", name="Run search").wait_for(timeout=60_000)
            t_page = time.perf_counter() - t0
            _run_search_and_wait(page)
            t_cands = time.perf_counter() - t0
            browser.close()
    finally:
        proc.terminate()
        proc.wait(timeout=10)
    return {"url_s": t_url, "page_s": t_page, "candidates_s": t_cands}


def save_screenshot(out: Path = OUT, width: int = VIEW_W, height: int = VIEW_H) -> None:
    """Run the demo in-process and save a ``width`` × ``height`` screenshot to ``out``."""
    app = start(DEMO_MAP, [DEMO_SCAN], port=0)
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
            page = browser.new_page(viewport={"width": width, "height": height})
            page.goto(f"http://127.0.0.1:{app.server.get_port()}")
            _dismiss_webgl_notice(page)
            _run_search_and_wait(page)
            deadline = time.monotonic() + 30.0
            while app.state.m_per_px is None and time.monotonic() < deadline:
                time.sleep(0.1)  # the page has reported its camera: the view is fitted
            time.sleep(3.0)
            _close_notices(page)
            time.sleep(1.0)
            out.parent.mkdir(parents=True, exist_ok=True)
            page.screenshot(path=str(out))
            browser.close()
    finally:
        app.server.stop()


def _size(text: str) -> tuple[int, int]:
    match = re.fullmatch(r"(\d+)x(\d+)", text)
    if match is None:
        raise argparse.ArgumentTypeError(f"size must be WIDTHxHEIGHT, got {text!r}")
    return int(match.group(1)), int(match.group(2))


def main(argv: list[str] | None = None) -> None:
    """Time the demo, then save the screenshot."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=_size, default=(VIEW_W, VIEW_H), help="viewport WIDTHxHEIGHT")
    parser.add_argument("--out", type=Path, default=OUT, help="where to save the screenshot")
    parser.add_argument("--no-timing", action="store_true", help="skip timing globloc serve")
    args = parser.parse_args(argv)
    if not args.no_timing:
        timing = time_serve_to_candidates()
        print(", ".join(f"{k} {v:.1f}" for k, v in timing.items()), "(seconds from globloc serve)")
    save_screenshot(args.out, *args.size)
    print(f"saved {args.out}")


if __name__ == "__main__":
    main()
