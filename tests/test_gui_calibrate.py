"""Calibrating a map from the page (issue 17, item 5), in a real headless Chromium at 1366 x 768.

One server on a synthetic room (saved as a map file, so Save beside the map applies) with
one slightly noisy scan: by the global defaults it fits, by the room's own log (ray-cast
with 1 cm noise) it fits worse than the room's own scans. The tests run in file order, as
a user would: the Map folder says uncalibrated, a search, bad logs refused one line each
with nothing changed, a good log calibrated with a progress bar while Run search waits,
the verdict re-judged in the profile's words, a bad log after that keeping the profile,
and Save beside the map that never replaces a file globloc did not write. Every wait is
for a state, never for a time.
"""

from __future__ import annotations

import gzip
import math
import re
import threading
from pathlib import Path

import pytest

from tests.gui_harness import close_notices, dismiss_webgl_notice, open_folder, open_page, serving
from tests.wait import wait_until

pytestmark = pytest.mark.e2e

from app.session import Session  # noqa: E402
from localizer import limits  # noqa: E402
from localizer.cache import MapCache  # noqa: E402
from localizer.calibrate_io import beside, find_profile, read_profile  # noqa: E402
from localizer.maps import load_map, save_map  # noqa: E402
from localizer.prepared import prepare  # noqa: E402
from localizer.scans import to_echo_yaml  # noqa: E402
from tests.synth import corridor_map, raycast, room_map  # noqa: E402
from tests.test_scans_bag import write_bag  # noqa: E402

#: The room's own log: its scans at these poses (inside the room, off the pillars).
POSES = [(1.0 + (0.37 * k) % 7.0, 1.0 + (0.53 * k) % 4.0, (0.7 * k) % 6.0 - 3.0) for k in range(20)]


def room():
    """A room of its own size, so no other test's calibration of `room_map` is in the cache."""
    return room_map(width_m=9.5, height_m=6.5)


def flaser_log(scans, poses) -> str:
    """A CARMEN log: one FLASER line per scan, its corrected pose (and odometry) at ``poses``."""
    lines = []
    for k, (s, (x, y, t)) in enumerate(zip(scans, poses, strict=True)):
        r = " ".join(f"{v:.3f}" if math.isfinite(v) else "81.91" for v in s.ranges)
        lines.append(f"FLASER {len(s.ranges)} {r} {x} {y} {t} {x} {y} {t} {k}.0 host {k}.0")
    return "\n".join(lines) + "\n"


@pytest.fixture(scope="module")
def files(tmp_path_factory, ts1, ts2):
    """The room's map, a scan to search, its mapping log (.gz) and the bad logs."""
    tmp = tmp_path_factory.mktemp("gui-calibrate")
    map_path = save_map(room(), tmp / "room.yaml")
    grid = load_map(map_path)
    scan = tmp / "scan.yaml"
    scan.write_text(to_echo_yaml(raycast(grid, (4.2, 2.5, 0.3), n_beams=360, noise=0.03, seed=99)))
    own = [raycast(grid, p, n_beams=181, fov=math.pi, noise=0.01, seed=k) for k, p in enumerate(POSES)]
    text = flaser_log(own, POSES)
    log = tmp / "room.log.gz"
    log.write_bytes(gzip.compress(text.encode()))
    corridor = corridor_map(8.0)
    there = [(1.0 + 0.5 * k, 1.0, 0.3 * k) for k in range(12)]
    first = text.splitlines()[0].split()
    bad = {
        "empty.log": b"",
        "scan.yaml": scan.read_bytes(),  # a scan without the pose SLAM gave it
        "truncated.log.gz": gzip.compress(text.encode())[:-40],
        "nan.log": " ".join([*first[:183], "nan", *first[184:]]).encode() + b"\n",
        "far.log": " ".join([*first[:183], "1e300", *first[184:]]).encode() + b"\n",
        "corridor.log": flaser_log([raycast(corridor, p, n_beams=181, fov=math.pi) for p in there], there).encode(),
    }
    bag = write_bag(tmp / "run.bag", "bag1", ts1, ts2)  # a bag's scans: read, but SLAM's poses are not
    bad["run.bag"] = bag.read_bytes()
    paths = {}
    for name, content in bad.items():
        paths[name] = tmp / "bad" / name
        paths[name].parent.mkdir(exist_ok=True)
        paths[name].write_bytes(content)
    return map_path, scan, log, paths


@pytest.fixture(scope="module")
def hub(files):
    map_path, scan, _, _ = files
    with serving(map_path, [scan]) as application:
        yield application


def notices(page, text: str):
    """The notifications on the page that contain ``text``."""
    return page.locator(".mantine-Notification-root", has_text=text)


def upload(page, button: str, path: Path) -> None:
    """Upload ``path`` through the page's upload button ``button`` in the Map folder, as a user does."""
    open_folder(page, "Map · ")  # each test on its own too, not only after the first opened it
    with page.expect_file_chooser() as chooser:
        page.get_by_role("button", name=button).click()
    chooser.value.set_files(str(path))


def hold_calibration(monkeypatch) -> threading.Event:
    """Make the page's next calibration wait, past its first progress, until the event is set.

    So that a test sees the page while it calibrates however fast the machine is.
    """
    import app.panels.calibrate as panel

    gate, real = threading.Event(), panel.calibrate

    def held(*args, progress, **kwargs):
        def report(fraction: float) -> None:
            progress(fraction)
            if fraction > 0.0:
                assert gate.wait(120), "the test never let the calibration go on"

        return real(*args, progress=report, **kwargs)

    monkeypatch.setattr(panel, "calibrate", held)
    return gate


def calibration_line(page) -> str:
    """The Map folder's calibration line as the page shows it."""
    line = page.locator("p").filter(has_text=re.compile(r"^(Unc|C)alibrated.*verdicts")).first
    line.wait_for(timeout=10000)
    return line.inner_text()


def test_the_map_folder_says_uncalibrated_and_the_command_that_calibrates_it(app: Session, page, files) -> None:
    map_path = files[0]
    dismiss_webgl_notice(page)
    open_folder(page, "Map · ")
    line = calibration_line(page)
    assert line.startswith("Uncalibrated") and "verdicts use the global defaults" in line
    assert f"globloc calibrate --map {map_path} --log LOG" in line
    assert page.get_by_role("button", name="Calibrate from a log").is_visible()
    assert not page.get_by_role("button", name="Save beside the map").is_visible()  # nothing to save yet


def test_a_search_before_calibrating_is_judged_by_the_global_defaults(app: Session, page) -> None:
    page.get_by_role("button", name="Run search").click()
    page.get_by_text("▶#1").wait_for(timeout=120000)
    page.get_by_text("One clear answer", exact=False).wait_for(timeout=10000)
    assert app.state.verdict is not None and app.state.verdict.profile is None


@pytest.mark.parametrize(("name", "title", "says"), [
    ("empty.log", "Log rejected", "empty file"),
    ("scan.yaml", "Log rejected", "carry no map pose"),
    ("run.bag", "Log rejected", "carry no map pose"),
    ("truncated.log.gz", "Log rejected", "truncated or corrupt gzip"),
    ("nan.log", "Log rejected", "not finite"),
    ("far.log", "Log rejected", "must lie in"),
    ("corridor.log", "Calibration failed", "scans fit the map at their logged poses"),
])
def test_a_bad_log_is_refused_in_one_line_and_changes_nothing(app: Session, page, files, name, title, says) -> None:
    before = (app.state.grid, list(app.state.candidates), app.state.verdict)
    close_notices(page)
    upload(page, "Calibrate from a log", files[3][name])
    notice = notices(page, title).filter(has_text=says).first
    notice.wait_for(timeout=60000)
    title_and_body = notice.inner_text().strip().split("\n")
    assert len(title_and_body) == 2, title_and_body  # the title, and the reason in one line
    wait_until(lambda: not app.calibrator.running, timeout=60, what="the calibration's end")
    assert (app.state.grid, list(app.state.candidates), app.state.verdict) == before
    assert app.state.calibration.profile is None
    assert calibration_line(page).startswith("Uncalibrated")
    kept = page.locator("p").filter(has_text=f"{title}:").filter(has_text=says)  # in the Map folder, till the next
    assert kept.first.is_visible()
    assert page.get_by_role("button", name="Run search").is_enabled()


def test_a_cancelled_calibration_changes_nothing(app: Session, page, files, monkeypatch) -> None:
    before = (list(app.state.candidates), app.state.verdict)
    gate = hold_calibration(monkeypatch)
    close_notices(page)
    try:
        upload(page, "Calibrate from a log", files[2])
        page.get_by_role("button", name="Cancel calibration").click()
    finally:
        gate.set()
    notices(page, "Calibration cancelled").first.wait_for(timeout=60000)
    wait_until(lambda: not app.calibrator.running, timeout=60, what="the calibration's end")
    assert app.state.calibration.profile is None and (list(app.state.candidates), app.state.verdict) == before
    assert calibration_line(page).startswith("Uncalibrated")
    assert page.get_by_role("button", name="Run search").is_enabled()
    assert not page.get_by_role("button", name="Cancel calibration").is_visible()


def test_an_upload_past_the_limit_is_refused_as_it_arrives(app: Session, page, files) -> None:
    close_notices(page)
    log = files[2]
    with limits.override(file_bytes=log.stat().st_size // 2):
        upload(page, "Calibrate from a log", log)
        notices(page, "Upload refused").first.wait_for(timeout=30000)
    assert app.state.calibration.profile is None and not app.calibrator.running
    assert calibration_line(page).startswith("Uncalibrated")


def test_calibrating_shows_a_bar_waits_the_search_and_rejudges_the_result(app: Session, page, files,
                                                                          monkeypatch) -> None:
    from app import warmup

    map_path, _, log, _ = files
    run = page.get_by_role("button", name="Run search")
    if app.state.result is None:  # on its own too: a result on screen to be re-judged
        run.click()
        page.get_by_text("Done in", exact=False).wait_for(timeout=180000)
    wait_until(warmup.KERNELS_WARM.is_set, timeout=300, what="the kernels (compiled once after a change)")
    gate = hold_calibration(monkeypatch)
    close_notices(page)
    try:
        upload(page, "Calibrate from a log", log)
        bars = page.get_by_role("progressbar").filter(visible=True)  # Run search's own, and the calibration's
        wait_until(lambda: any(0 < float(b.get_attribute("aria-valuenow")) < 100 for b in bars.all()),
                   timeout=60, what="the calibration's progress bar, part way")
        assert page.get_by_text("Calibrating: measuring the log's scans", exact=False).is_visible()
        assert run.is_disabled() and page.get_by_text("is back once it ends", exact=False).is_visible()
        app.search_panel.run(None)  # a Run that gets through anyway (another page's key): refused
        notices(page, "Calibrating").filter(has_text="once the map's calibration has ended").first.wait_for()
        assert not app.worker.running
    finally:
        gate.set()
    wait_until(lambda: not app.calibrator.running, timeout=180, what="the calibration's end")
    notices(page, "Map calibrated").first.wait_for(timeout=30000)
    line = calibration_line(page)
    assert line.startswith("Calibrated from room.log.gz") and "kept in the cache" in line
    assert run.is_enabled() and page.get_by_text("Done in", exact=False).is_visible()  # the status as it was
    assert not page.get_by_text("Calibrating: ").is_visible()
    assert not page.locator("p").filter(has_text="Log rejected:").first.is_visible()  # the last failure's line gone
    # kept in the cache: a later search of the same map (by content) finds it by itself
    found = find_profile(prepare(load_map(map_path), cache=MapCache.default(quiet=True)))
    assert found.calibrated and found.where == "cache" and found.profile == app.state.calibration.profile
    # the result on screen, re-judged in the profile's words without a new search
    verdict = page.locator("p").filter(has_text="Does this scan belong to this map?").first
    verdict.wait_for(timeout=10000)
    assert "worse than" in verdict.inner_text() and "of this map's own scans" in verdict.inner_text()
    assert page.get_by_text("One clear answer", exact=False).count() == 0
    assert app.state.verdict is not None and app.state.verdict.profile == app.state.calibration.profile


def test_a_bad_log_after_calibrating_keeps_the_profile(app: Session, page, files) -> None:
    profile = app.state.calibration.profile
    close_notices(page)
    upload(page, "Calibrate from a log", files[3]["truncated.log.gz"])
    notices(page, "Log rejected").first.wait_for(timeout=30000)
    assert app.state.calibration.profile == profile
    assert calibration_line(page).startswith("Calibrated from room.log.gz")
    assert page.get_by_text("Does this scan belong to this map?", exact=False).is_visible()


def test_save_beside_the_map_never_replaces_a_file_globloc_did_not_write(app: Session, page, files) -> None:
    target = beside(files[0])
    target.write_text("notes: mine\n")
    close_notices(page)
    save = page.get_by_role("button", name="Save beside the map")
    save.click()
    notices(page, "Profile not saved").first.wait_for(timeout=30000)
    assert target.read_text() == "notes: mine\n"
    target.unlink()
    close_notices(page)
    save.click()
    notices(page, "Profile saved").first.wait_for(timeout=30000)
    assert read_profile(target) == app.state.calibration.profile
    wait_until(lambda: "found beside the map (room.globloc-profile.yaml)" in calibration_line(page),
               what="the line naming the file beside the map")
    wait_until(lambda: not save.is_visible(), what="Save beside the map hidden: it is saved")


def test_a_new_page_of_the_same_map_says_calibrated(hub, context) -> None:
    page = open_page(hub, context)
    try:
        open_folder(page, "Map · ")
        assert calibration_line(page).startswith("Calibrated from room.log.gz")
    finally:
        page.close()
