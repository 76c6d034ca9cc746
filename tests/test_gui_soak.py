"""Soak: RSS and threads of ``globloc serve`` over many searches from a page (issue 9), and
over many tabs opened and closed (issue 19).

Starts ``globloc serve`` on the demo as a user does (its own process), opens the page in
headless Chromium and presses **Run search** again and again, reading the server's
``VmRSS`` and ``Threads`` from ``/proc`` after each search. ``GLOBLOC_SOAK_SEARCHES``
sets how many (10 by default; the closing note of issue 9 used 50)::

    GLOBLOC_SOAK_SEARCHES=50 .venv/bin/python -m pytest -q -s tests/test_gui_soak.py

The numbers are printed and written to ``GLOBLOC_SOAK_JSON`` (``/tmp/globloc_soak.json``).
``GLOBLOC_SOAK_TABS`` sets how many tabs the second test opens (6 by default; issue 19
used 30); at most `OPEN_AT_ONCE` are open together, then all are closed, and the
server's RSS and threads must come back down within `RELEASED_S`.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.e2e

from app.server import DETACHED_S  # noqa: E402
from tests.gui_harness import ARGS, CHROMIUM, sync_api  # noqa: E402
from tests.serve_process import start_serve  # noqa: E402

SEARCHES = int(os.environ.get("GLOBLOC_SOAK_SEARCHES", "10"))
OUT = Path(os.environ.get("GLOBLOC_SOAK_JSON", "/tmp/globloc_soak.json"))
TABS = int(os.environ.get("GLOBLOC_SOAK_TABS", "6"))
OPEN_AT_ONCE = 3
#: A closed tab is forgotten after `app.server.DETACHED_S` (45 s), idle threads end after 10 s.
RELEASED_S = 150.0


def proc_status(pid: int) -> tuple[float, int]:
    """``(VmRSS in MB, threads)`` of process ``pid``."""
    fields = dict(line.split(":", 1) for line in Path(f"/proc/{pid}/status").read_text().splitlines() if ":" in line)
    return int(fields["VmRSS"].split()[0]) / 1024.0, int(fields["Threads"])


def test_rss_and_threads_stay_flat_over_many_searches() -> None:
    proc, port = start_serve()
    samples: list[tuple[int, float, int, float]] = []
    try:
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


def test_closed_tabs_give_their_memory_and_threads_back() -> None:
    proc, port = start_serve()
    try:
        with sync_api.sync_playwright() as p:
            browser = p.chromium.launch(executable_path=str(CHROMIUM), args=ARGS)
            context = browser.new_context(viewport={"width": 1100, "height": 700})

            def open_tab() -> object:
                page = context.new_page()
                page.goto(f"http://127.0.0.1:{port}")
                page.get_by_role("button", name="Run search").wait_for(timeout=180000)
                return page

            first = open_tab()
            rss0, threads0 = proc_status(proc.pid)
            pages: list[object] = []
            peak = (rss0, threads0)
            for _ in range(TABS):
                pages.append(open_tab())
                if len(pages) >= OPEN_AT_ONCE:
                    pages.pop(0).close()  # type: ignore[attr-defined]
                now = proc_status(proc.pid)
                peak = (max(peak[0], now[0]), max(peak[1], now[1]))
            for page in [first, *pages]:
                page.close()  # type: ignore[attr-defined]
            t0 = time.monotonic()
            # Measured on the demo: a tab holds about 3 MB, 12 closed tabs kept 36 MB for 10 minutes
            # before issue 19; now RSS comes back to within 1 MB of one tab's within 40 s.
            slack = 10.0  # main kept +15 MB for 6 tabs; malloc fragmentation moves a few MB either way
            # Released: back near where one tab left it (a closed tab's session is forgotten
            # after 45 s, its memory returned; idle callback threads end after 10 s).
            while True:
                rss, threads = proc_status(proc.pid)
                past_grace = time.monotonic() - t0 > DETACHED_S + 5.0  # measure once the tabs were forgotten
                if (past_grace and rss <= rss0 + slack and threads <= threads0) or time.monotonic() - t0 > RELEASED_S:
                    break
                time.sleep(1.0)  # polling another process's /proc, not waiting for a page
            report = {"tabs": TABS, "rss_mb": {"one_tab": round(rss0, 1), "peak": round(peak[0], 1),
                                               "after_close": round(rss, 1)},
                      "threads": {"one_tab": threads0, "peak": peak[1], "after_close": threads},
                      "released_after_s": round(time.monotonic() - t0, 1)}
            print(json.dumps(report))
            browser.close()
    finally:
        proc.terminate()
        proc.wait(timeout=20)
    assert threads <= threads0, report
    assert rss <= rss0 + slack, report
