"""The first search after a fresh install, as a new user meets it (issue 18, item 4).

Starts ``globloc serve`` on the demo with empty kernel and map caches (fresh
``NUMBA_CACHE_DIR`` and ``GLOBLOC_CACHE_DIR``, no worker), opens the URL in headless
Chromium as soon as it prints, presses **Run search** at once and prints how long after the
URL the first result was on the page. Usage::

    .venv/bin/python scripts/first_run.py [CHECKOUT]

``CHECKOUT`` (default: this one) is put first on ``PYTHONPATH``, so an old worktree can be
timed the same way. Nothing else should run meanwhile: it is a timing.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from playwright.sync_api import sync_playwright

ROOT = Path(__file__).resolve().parent.parent
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--no-first-run", "--disable-background-networking",
         "--disable-component-update", "--disable-sync"]


def main(checkout: Path, port: int = 8777) -> int:
    """Time one cold first run of ``checkout``; 0, or 1 when the server printed no URL."""
    with tempfile.TemporaryDirectory() as tmp:
        env = dict(os.environ, NUMBA_CACHE_DIR=f"{tmp}/numba", GLOBLOC_CACHE_DIR=f"{tmp}/cache", GLOBLOC_NO_WORKER="1",
                   PYTHONPATH=str(checkout))
        t0 = time.monotonic()
        server = subprocess.Popen([str(ROOT / ".venv/bin/globloc"), "serve", "--port", str(port)], cwd=checkout,
                                  env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        try:
            url = next((m.group(1) for line in server.stdout or [] if (m := re.search(r"(http://\S+)", line))), None)
            if url is None:
                print("first_run: the server ended before it printed a URL", file=sys.stderr)
                return 1
            t_url = time.monotonic() - t0
            with sync_playwright() as p:
                browser = p.chromium.launch(executable_path="/usr/bin/chromium", args=FLAGS)
                page = browser.new_page(viewport={"width": 1366, "height": 768})
                page.goto(url)
                run = page.get_by_role("button", name="Run search")
                run.wait_for(timeout=300_000)
                t_page = time.monotonic() - t0
                run.click()
                page.wait_for_function("() => /Done in .* candidates?/.test(document.body.innerText)",
                                       timeout=300_000)
                t_done = time.monotonic() - t0
                browser.close()
        finally:
            server.terminate()
            server.wait()
    print(f"URL {t_url:.1f} s, page up {t_page:.1f} s, first result {t_done:.1f} s after the start: "
          f"{t_done - t_url:.1f} s after the URL")
    return 0


if __name__ == "__main__":
    sys.exit(main(Path(sys.argv[1]).resolve() if len(sys.argv) > 1 else ROOT))
