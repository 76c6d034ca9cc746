"""Soak: RSS and threads of ``globloc serve`` over many searches from a page (issue 9).

Starts ``globloc serve`` on the demo as a user does (its own process), opens the page in
headless Chromium and presses **Run search** again and again, reading the server's
``VmRSS`` and ``Threads`` from ``/proc`` after each search. ``GLOBLOC_SOAK_SEARCHES``
sets how many (10 by default; the closing note of issue 9 used 50)::

    GLOBLOC_SOAK_SEARCHES=50 .venv/bin/python -m pytest -q -s tests/test_gui_soak.py

The numbers are printed and written to ``GLOBLOC_SOAK_JSON`` (``/tmp/globloc_soak.json``).
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.e2e

from tests.gui_harness import ARGS, CHROMIUM, sync_api  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
SEARCHES = int(os.environ.get("GLOBLOC_SOAK_SEARCHES", "10"))
OUT = Path(os.environ.get("GLOBLOC_SOAK_JSON", "/tmp/globloc_soak.json"))


def proc_status(pid: int) -> tuple[float, int]:
    """``(VmRSS in MB, threads)`` of process ``pid``."""
    fields = dict(line.split(":", 1) for line in Path(f"/proc/{pid}/status").read_text().splitlines() if ":" in line)
    return int(fields["VmRSS"].split()[0]) / 1024.0, int(fields["Threads"])


def test_rss_and_threads_stay_flat_over_many_searches() -> None:
    proc = subprocess.Popen([sys.executable, "-c", "import sys; from app.cli import main; sys.exit(main())",
                             "serve", "--port", "0"], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, env={**os.environ, "PYTHONPATH": str(ROOT)})
    samples: list[tuple[int, float, int, float]] = []
    try:
        assert proc.stdout is not None
        port = None
        for line in proc.stdout:
            found = re.search(r"globloc: open http://[\w.]+:(\d+)", line)
            if found:
                port = int(found.group(1))
                break
        assert port is not None, "globloc serve printed no URL"
        with sync_api.sync_playwright() as p:
            browser = p.chromium.launch(executable_path=str(CHROMIUM), args=ARGS)
            page = browser.new_page(viewport={"width": 1366, "height": 768})
            page.goto(f"http://127.0.0.1:{port}")
            run = page.get_by_role("button", name="Run search")
            run.wait_for(timeout=60000)
            page.wait_for_timeout(3000)  # the kernels' warm-up
            samples.append((0, *proc_status(proc.pid), 0.0))
            status = page.get_by_text("Done in", exact=False)
            for k in range(1, SEARCHES + 1):
                t0 = time.monotonic()
                run.click()
                page.get_by_text("Searching", exact=False).or_(status).first.wait_for(timeout=30000)
                page.wait_for_function("() => document.body.innerText.includes('Done in') && "
                                       "!document.body.innerText.includes('Searching:')", timeout=60000)
                samples.append((k, *proc_status(proc.pid), time.monotonic() - t0))
            browser.close()
    finally:
        proc.terminate()
        proc.wait(timeout=20)
    first, after1, last = samples[0], samples[1], samples[-1]
    report = {
        "searches": SEARCHES,
        "rss_mb": {"before": round(first[1], 1), "after_first": round(after1[1], 1), "after_last": round(last[1], 1),
                   "max": round(max(s[1] for s in samples), 1)},
        "threads": {"before": first[2], "after_first": after1[2], "after_last": last[2],
                    "max": max(s[2] for s in samples)},
        "seconds_per_search": {"median": round(sorted(s[3] for s in samples[1:])[len(samples[1:]) // 2], 2),
                               "max": round(max(s[3] for s in samples[1:]), 2)},
        "samples": [[k, round(r, 1), t, round(dt, 2)] for k, r, t, dt in samples],
    }
    OUT.write_text(json.dumps(report, indent=1))
    print(json.dumps({k: v for k, v in report.items() if k != "samples"}))
    # After the first search has built what it keeps (pyramids, kernels), nothing grows.
    assert last[1] - after1[1] < 0.05 * after1[1] + 20.0, report
    assert last[2] <= after1[2] + 2, report
