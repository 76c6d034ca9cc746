"""Screenshots of the browser tool, and its serve-to-candidates time on the bundled demo.

1. Times ``globloc serve`` (a subprocess, as a user starts it) until the candidates are
   on screen in headless Chromium: start, page load, **Run search**, table shown.
2. Starts the app in-process, runs the search, selects candidate #1 and saves
   ``docs/screenshot.png`` (ellipses and wedges at the page's automatic scale, which it
   states under the table).
3. With ``--all``, also ``docs/screenshot_unseen.png`` (a 30 x 90 m building the project
   never saw, walls one cell thick: the test's `tests.test_gui_newcomer.unseen_building`)
   and ``docs/screenshot_drive.png`` (a 10 m drive along the door corridor of
   `tests.test_drive`, its span picked in the Scans folder).

Needs Debian's chromium at ``/usr/bin/chromium``. Run: ``.venv/bin/python scripts/screenshot.py``;
``--size 1366x768 --out /tmp/shot.png --no-timing`` takes only a screenshot, of another size
and elsewhere. Every wait is for what the page shows (no fixed sleeps).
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


def _settle(page: Page, frames: int = 10) -> None:
    """Wait until the canvas has drawn ``frames`` more frames (the latest scene changes)."""
    page.evaluate("""n => new Promise(done => { let k = 0;
        const f = () => (++k >= n) ? done(k) : requestAnimationFrame(f); requestAnimationFrame(f); })""", frames)


def save_screenshot(out: Path = OUT, width: int = VIEW_W, height: int = VIEW_H, map_path: Path = DEMO_MAP,
                    scans: Path = DEMO_SCAN, last_scan: int | None = None) -> None:
    """Serve ``map_path`` and ``scans`` in-process, search, and save a ``width`` × ``height`` shot to ``out``.

    ``last_scan`` (1-based, as the page's field): the span's last scan, typed in the Scans folder.
    """
    app = start(map_path, [scans], port=0)
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
            page = browser.new_page(viewport={"width": width, "height": height})
            page.goto(f"http://127.0.0.1:{app.server.get_port()}")
            _dismiss_webgl_notice(page)
            if last_scan is not None:
                page.get_by_text("Scans · ").first.click()
                field = page.get_by_label("Last scan")
                field.fill(str(last_scan))
                field.press("Tab")
                page.get_by_text(f"using 1..{last_scan}", exact=False).wait_for(timeout=60_000)
                page.get_by_text("Scans · ").first.click()  # closed again: the result in view
            _run_search_and_wait(page, timeout_ms=600_000)
            page.wait_for_function("() => document.body.innerText.includes('Done in')", timeout=60_000)
            _close_notices(page)
            _settle(page)
            out.parent.mkdir(parents=True, exist_ok=True)
            page.screenshot(path=str(out))
            browser.close()
    finally:
        app.server.stop()


def save_other_screenshots(folder: Path = OUT.parent) -> None:
    """The unseen building and the drive, at 1366 x 768 (`save_screenshot`)."""
    import tempfile

    from localizer.maps import save_map
    from localizer.scans import to_echo_yaml
    from tests.synth import raycast
    from tests.test_drive import door_corridor, drive_scans, robotlaser_log
    from tests.test_gui_newcomer import unseen_building

    tmp = Path(tempfile.mkdtemp(prefix="globloc-shots-"))
    grid, _ = unseen_building()
    scan = tmp / "scan.yaml"
    scan.write_text(to_echo_yaml(raycast(grid, (22.0, 47.0, 0.4), n_beams=360, range_max=20.0)))
    save_screenshot(folder / "screenshot_unseen.png", map_path=save_map(grid, tmp / "unseen.yaml"), scans=scan)
    corridor = door_corridor()
    log = tmp / "drive.log"
    log.write_text(robotlaser_log(drive_scans(corridor, 2.0, 10.0)))
    save_screenshot(folder / "screenshot_drive.png", map_path=save_map(corridor, tmp / "corridor.yaml"), scans=log,
                    last_scan=21)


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
    parser.add_argument("--all", action="store_true", help="also the unseen building and the drive (docs/)")
    args = parser.parse_args(argv)
    if not args.no_timing:
        timing = time_serve_to_candidates()
        print(", ".join(f"{k} {v:.1f}" for k, v in timing.items()), "(seconds from globloc serve)")
    save_screenshot(args.out, *args.size)
    print(f"saved {args.out}")
    if args.all:
        save_other_screenshots()
        print(f"saved {OUT.parent / 'screenshot_unseen.png'} and {OUT.parent / 'screenshot_drive.png'}")


if __name__ == "__main__":
    main()
