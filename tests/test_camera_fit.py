"""The first fit of a page's camera, against the report orders a busy machine produced.

Reports are played by hand on stand-ins for viser's client and camera, in the orders seen
in the browser tests that failed 1 run in 5-10 (`tests/test_gui_task.py`): a reloaded page
that reports the server's view, then its own default view, then that view re-levelled.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from app import camera


class FakeCamera:
    """What `camera` reads and writes of a viser camera, with callbacks played by hand."""

    def __init__(self, position: tuple[float, float, float], look_at: tuple[float, float, float],
                 wxyz: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)) -> None:
        self.position, self.look_at, self.wxyz = np.array(position), np.array(look_at), np.array(wxyz)
        self.fov, self.image_width, self.image_height = math.radians(75.0), 1366, 768
        self.update_timestamp = 1.0
        self.far = 1000.0
        self.callbacks: list[Callable[[Any], None]] = []

    def on_update(self, fn: Callable[[Any], None]) -> None:
        self.callbacks.append(fn)

    def report(self, position: tuple[float, float, float], look_at: tuple[float, float, float],
               wxyz: tuple[float, float, float, float] | None = None, size: tuple[int, int] | None = None) -> None:
        """The page reports this camera (and, with ``size``, a new canvas size)."""
        self.position, self.look_at = np.array(position), np.array(look_at)
        if wxyz is not None:
            self.wxyz = np.array(wxyz)
        if size is not None:
            self.image_width, self.image_height = size
        self.update_timestamp += 1.0
        for fn in list(self.callbacks):
            fn(self)


#: Straight down, north up, in viser's OpenCV camera axes (a 180° turn about x).
LEVEL = (0.0, 1.0, 0.0, 0.0)
FITTED = ((15.08, -5.21, 26.06), (15.08, -5.20, 0.0))
DEFAULT = ((3.0, 3.0, 3.0), (0.0, 0.0, 0.0))
DEFAULT_LEVELLED = ((0.0, -0.01, math.sqrt(27.0) - 1e-5), (0.0, 0.0, 0.0))


def watched_page(first: tuple[tuple[float, float, float], tuple[float, float, float]]) -> tuple[FakeCamera, list[int]]:
    """A page whose camera first reported ``first``, with `fit_when_ready`; the fits it got."""
    cam = FakeCamera(*first)
    client = SimpleNamespace(camera=cam, client_id=1)
    fits: list[int] = []
    camera.fit_when_ready(client, lambda c: fits.append(1))  # type: ignore[arg-type]
    return cam, fits


def test_a_page_is_fitted_on_its_first_report() -> None:
    _, fits = watched_page(DEFAULT)
    assert fits == [1]


def test_a_late_default_view_is_fitted_again_even_after_the_servers_view_came_first() -> None:
    cam, fits = watched_page(FITTED)  # a reload: the server's initial view comes first
    cam.report(*DEFAULT)  # then the page's own default, from messages that reached it later
    assert len(fits) == 2
    cam.report(*DEFAULT_LEVELLED, wxyz=LEVEL)  # the zoom watch levelled that stale default
    assert len(fits) == 3


def test_a_view_the_user_moved_to_is_left_alone() -> None:
    cam, fits = watched_page(FITTED)
    cam.report((4.0, 2.0, 10.0), (4.0, 2.01, 0.0), wxyz=LEVEL)
    assert fits == [1]


def test_a_canvas_that_changed_size_after_the_first_fit_is_fitted_again() -> None:
    cam, fits = watched_page(DEFAULT)  # the page reported while still laying out
    cam.report(*FITTED, wxyz=LEVEL, size=(1100, 700))  # the fit arrives, at the canvas's final size
    assert len(fits) == 2
    cam.report(*FITTED, wxyz=LEVEL, size=(1100, 700))  # the report of that refit: nothing more
    assert len(fits) == 2


def test_a_window_resized_long_after_the_first_fit_keeps_its_view(monkeypatch: pytest.MonkeyPatch) -> None:
    cam, fits = watched_page(DEFAULT)
    monkeypatch.setattr(camera, "REFIT_S", 0.0)  # the first report is long past
    cam.report(*FITTED, wxyz=LEVEL, size=(1920, 1080))
    assert fits == [1]


def test_the_zoom_watch_takes_a_level_camera_that_reported_before_it_was_attached() -> None:
    cam = FakeCamera(*FITTED, wxyz=LEVEL)  # the page's report of the fit came first
    client = SimpleNamespace(camera=cam, client_id=7)
    state = SimpleNamespace(lock=threading.RLock(), allow_tilt=False, m_per_px=None)
    zooms: list[int] = []
    watch = camera.CameraWatch(state, lambda: zooms.append(1))  # type: ignore[arg-type]
    watch.attach(client)  # type: ignore[arg-type]
    assert state.m_per_px is not None and zooms == [1]  # the page stays still: no other report comes


def test_the_zoom_watch_waits_for_the_report_of_a_camera_not_yet_level() -> None:
    cam = FakeCamera(*DEFAULT)  # viser's default orientation: the report of the fit is on its way
    client = SimpleNamespace(camera=cam, client_id=8)
    state = SimpleNamespace(lock=threading.RLock(), allow_tilt=False, m_per_px=None)
    watch = camera.CameraWatch(state, lambda: None)  # type: ignore[arg-type]
    watch.attach(client)  # type: ignore[arg-type]
    assert state.m_per_px is None
    cam.report(*FITTED, wxyz=LEVEL)
    assert state.m_per_px is not None
