"""Before-shots for issue 11: the page at 689ab7b as the user sees it right after Run search (no scroll, default scale)."""
import sys, time
sys.path.insert(0, "/tmp/shotsb/main")
sys.argv = sys.argv[:1]
from playwright.sync_api import sync_playwright
from app.cli import DEMO_MAP, DEMO_SCAN
from app.server import start
import importlib.util
spec = importlib.util.spec_from_file_location("shot", "/tmp/shotsb/main/scripts/screenshot.py"); shot = importlib.util.module_from_spec(spec); spec.loader.exec_module(shot)
app = start(DEMO_MAP, [DEMO_SCAN], port=0)
try:
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path="/usr/bin/chromium", args=shot.ARGS)
        for w, h in ((1366, 768), (1920, 1080)):
            page = browser.new_page(viewport={"width": w, "height": h})
            page.goto(f"http://127.0.0.1:{app.server.get_port()}")
            shot._dismiss_webgl_notice(page)
            page.get_by_role("button", name="Run search").wait_for(timeout=120000)
            page.get_by_role("button", name="Run search").click()
            page.get_by_text("▶#1").wait_for(state="attached", timeout=120000)
            time.sleep(4.0)
            page.screenshot(path=f"/tmp/shots11/before_{w}x{h}.png")
            page.close()
        browser.close()
finally:
    app.server.stop()
