"""Hostile uploads and typed-in values in a real headless Chromium (issue 9), by what the user sees.

Every file case of `tests.test_hostile_files.CASES` is uploaded through the page's own
buttons (a map as its YAML, then its image; a scan file), as a user would: each gives
one notification, one line, no traceback, within a few seconds, and the page keeps its
map and scans. Then the map with ``resolution: 1.0e+300`` and a good search after it, on
the same page and on a new one. The server runs in this process, so the peak RSS of
each case is this process's (``VmHWM``, reset before each case).
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import yaml

from tests.gui_harness import close_notices, demo_present, open_folder, open_tab
from tests.wait import wait_until

pytestmark = pytest.mark.e2e

from app.cli import DEMO_SCAN  # noqa: E402
from app.server import GloblocApp  # noqa: E402
from app.session import Session  # noqa: E402
from tests.test_hostile_files import CASES, MAP_YAML, Case  # noqa: E402

VIEWPORT = (1100, 720)

if not demo_present():
    pytest.skip("the bundled demo is missing", allow_module_level=True)

#: Cases that are command-line flags or output paths, not files a page can upload.
NOT_UPLOADS = ("sigma", "lidar", "region", "grid", "top_k", "out_", "control_bytes_in_path")
UPLOADS = [c for c in CASES if not c.name.startswith(NOT_UPLOADS)]
#: Where each case's time and peak RSS go (for the closing note).
MEASURED = Path(os.environ.get("GLOBLOC_GUI_HOSTILE_JSON", "/tmp/globloc_gui_hostile.json"))


@pytest.fixture(scope="module")
def built(tmp_path_factory: pytest.TempPathFactory) -> dict[str, list[str]]:
    folder = tmp_path_factory.mktemp("hostile_gui")
    return {case.name: case.build(folder) for case in UPLOADS}


@pytest.fixture(scope="module")
def measured() -> Iterator[dict[str, dict[str, float]]]:
    out: dict[str, dict[str, float]] = {}
    yield out
    MEASURED.write_text(json.dumps(out, indent=1))


def _reset_peak_rss() -> None:
    Path("/proc/self/clear_refs").write_text("5")


def peak_rss_mb() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


def _notices(page) -> list[str]:
    return [n.inner_text() for n in page.locator(".mantine-Notification-root").all()]


def upload_and_wait(page, button: str, path: Path, title: str, names: str | None = None,
                    timeout_s: float = 20.0) -> tuple[str, float]:
    """Upload ``path`` with ``button``; the text of the notification titled ``title`` that
    names ``names`` (the file, by default: not an earlier case's), and the seconds it took."""
    close_notices(page)
    t0 = time.monotonic()
    with page.expect_file_chooser() as chooser:
        page.get_by_role("button", name=button).click()
    chooser.value.set_files(str(path))
    notice = page.locator(".mantine-Notification-root", has_text=title).filter(has_text=names or path.name).first
    notice.wait_for(timeout=timeout_s * 1000)
    return notice.inner_text(), time.monotonic() - t0


def _one_line_notice(text: str) -> str:
    """The notification's body: its title is the first line, the body must be the only other one."""
    lines = [line for line in text.splitlines() if line.strip()]
    assert len(lines) == 2, f"not a title and one line: {lines}"
    body = lines[1]
    assert "Traceback" not in text and "File \"" not in text and len(body) <= 400, body
    return body


def _what_to_upload(argv: list[str]) -> tuple[Path | None, Path | None]:
    """The case's bad map YAML (with its image beside it) or bad scan file; the other is valid."""
    map_path, scan_path = Path(argv[2]), Path(argv[4])
    bad_map = map_path if map_path.name != "room.yaml" else None
    bad_scan = scan_path if scan_path.name != "scan.yaml" else None
    return bad_map, bad_scan


@pytest.fixture(scope="module")
def server_seconds(app: Session) -> Iterator[list[float]]:
    """Seconds the server spent in each upload handler (from the file's arrival to the notification)."""
    spent: list[float] = []
    originals = {}
    for panel, name in ((app.map_panel, "upload_map_yaml"), (app.map_panel, "upload_map_image"),
                        (app.scans_panel, "upload_scans")):
        original = getattr(panel, name)
        originals[(panel, name)] = original

        def timed(*args: object, _original=original) -> None:
            t0 = time.monotonic()
            try:
                _original(*args)
            finally:
                spent.append(time.monotonic() - t0)

        setattr(panel, name, timed)
    yield spent
    for (panel, name), original in originals.items():
        setattr(panel, name, original)


@pytest.mark.parametrize("case", UPLOADS, ids=lambda c: c.name)
def test_each_hostile_upload_gives_one_line_and_keeps_the_page(
    app: Session, page, built: dict[str, list[str]], measured: dict[str, dict[str, float]],
    server_seconds: list[float], case: Case
) -> None:
    bad_map, bad_scan = _what_to_upload(built[case.name])
    grid, scans = app.state.grid, list(app.state.scans)
    server_seconds.clear()
    _reset_peak_rss()
    if bad_map is not None:
        open_folder(page, "Map · ")
        text = bad_map.read_text(errors="replace")
        try:
            fields = yaml.safe_load(text) if "*a" not in text else None
        except yaml.YAMLError:
            fields = None
        if fields is None or "image" not in fields or case.expect.startswith(("'", "YAML")):
            notice, seconds = upload_and_wait(page, "Upload map YAML", bad_map, "Map YAML rejected")
        else:
            _, first = upload_and_wait(page, "Upload map YAML", bad_map, "Map YAML read", names=fields["image"])
            image = bad_map.parent / fields["image"]
            notice, seconds = upload_and_wait(page, "Upload map image", image, "rejected")
            seconds += first
            bad_map = image
    else:
        assert bad_scan is not None
        open_folder(page, "Scans · ")
        notice, seconds = upload_and_wait(page, "Upload scans", bad_scan, "Scan file rejected")
    body = _one_line_notice(notice)
    uploaded = (bad_map or bad_scan).stat().st_size  # type: ignore[union-attr]
    measured[case.name] = {"seconds": round(seconds, 2), "server_seconds": round(sum(server_seconds), 2),
                           "peak_rss_mb": round(peak_rss_mb(), 1), "bytes": uploaded}
    assert case.expect.split("(")[0].strip(" '") in body.replace("\\\\", "\\"), body
    # The refusal itself is quick; the rest is the browser sending the file (10 MB for the 3 GiB bomb).
    assert sum(server_seconds) < 5.0, f"{case.name}: the server took {sum(server_seconds):.1f} s"
    assert seconds < 10.0 + uploaded / 1e6, f"{case.name}: {seconds:.1f} s to the notification"
    assert app.state.grid is grid and app.state.scans == scans  # the page keeps what it had


def test_a_typed_in_value_out_of_range_is_refused_at_run(app: Session, page) -> None:
    close_notices(page)
    open_folder(page, "Search settings")
    open_folder(page, "Advanced", exact=True)
    sigma = page.get_by_label("σ_r [m]")
    sigma.fill("1e300")
    sigma.press("Tab")
    wait_until(lambda: app.state.inputs.sigma_r > 1.0, what="the typed σ_r")
    page.get_by_role("button", name="Run search").click()
    notice = page.locator(".mantine-Notification-root", has_text="Settings rejected").first
    notice.wait_for(timeout=10000)
    assert "sigma_r must lie in [0, 10] m" in _one_line_notice(notice.inner_text())
    assert not app.worker.running
    sigma.fill("0.03")
    sigma.press("Tab")
    wait_until(lambda: app.state.inputs.sigma_r == 0.03, what="σ_r back to 0.03")


def _map_1e300(folder: Path) -> tuple[Path, Path]:
    image = folder / "res.pgm"
    image.write_bytes(b"P5\n20 20\n255\n" + bytes([254]) * 400)
    path = folder / "res1e300.yaml"
    path.write_text(MAP_YAML.format(image="res.pgm", resolution="1.0e+300", origin="[0, 0, 0]"))
    return path, image


def test_the_1e300_map_breaks_nothing_on_this_page_or_a_new_one(hub: GloblocApp, context, tmp_path: Path) -> None:
    yaml_path, image = _map_1e300(tmp_path)
    page, app = open_tab(hub, context)  # a tab of its own: no map YAML of an earlier case waits for its image
    open_folder(page, "Map · ")
    notice, _ = upload_and_wait(page, "Upload map YAML", yaml_path, "Map YAML rejected")
    assert "'resolution' must lie in" in _one_line_notice(notice)
    upload_and_wait(page, "Upload map image", image, "Map image read", names="Now upload the map YAML")  # fine alone
    assert app.state.grid.source.endswith("intel.yaml")
    close_notices(page)
    page.get_by_role("button", name="Run search").click()
    page.get_by_text("Done in", exact=False).wait_for(timeout=60000)
    page.get_by_text("▶#1").wait_for(timeout=10000)
    fresh = context.new_page()
    try:
        fresh.goto(f"http://127.0.0.1:{hub.server.get_port()}")
        # a new page's session is built while the first one's search may still be drawing: on a
        # busy machine the button takes a while to become enabled (30 s did not always do)
        fresh.get_by_role("button", name="Run search").click(timeout=90000)
        fresh.get_by_text("▶#1").wait_for(timeout=60000)
        assert not [t for t in _notices(fresh) if "rror" in t]
    finally:
        fresh.close()


def test_a_file_name_with_html_or_control_bytes_shows_as_text(app: Session, page) -> None:
    close_notices(page)
    scan = DEMO_SCAN.read_bytes()
    name = '<img src=x onerror="window.__xss=1">\x1b[2J.yaml'
    open_folder(page, "Scans · ")
    with page.expect_file_chooser() as chooser:
        page.get_by_role("button", name="Upload scans").click()
    chooser.value.set_files(files=[{"name": name, "mimeType": "text/yaml", "buffer": scan}])
    notice = page.locator(".mantine-Notification-root", has_text="Scans loaded").first
    notice.wait_for(timeout=20000)
    body = _one_line_notice(notice.inner_text())
    assert "\x1b" not in body and "\\x1b[2J" in body  # escaped, not passed to the page
    wait_until(lambda: app.state.scan_name.startswith("<img"), what="the scans under that name")
    open_folder(page, "Scans · ")
    page.get_by_text('<img src=x onerror="window.__xss=1">', exact=False).first.wait_for(timeout=10000)
    assert page.evaluate("() => window.__xss") is None  # shown as text, never run
    assert page.locator("img[src='x']").count() == 0
