"""The top-down camera: fit the map (or a candidate) into each page, keep the view level.

`app.mapview.fit_bounds` computes a view; this module sets it on viser's cameras. viser
1.1.1 has no orthographic camera and no way to switch its orbit off from Python, so the
page stays top-down in two ways (`app.gestures` does the first):

- a left-drag on the map image is taken by a drag callback (viser then does not orbit)
  and pans the camera instead;
- `CameraWatch` re-levels any camera that tilts or turns anyway (the arrow keys, a drag
  that starts off the map) back to straight down, north up, same height, unless the
  page allows tilt. (A catcher plane around the map would take those drags too, but in
  software WebGL it made every frame several times slower.)

It also reports the zoom (ground metres per screen pixel), which the candidate labels
and the uncertainty scale depend on.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Sequence

import numpy as np
import viser
from viser import transforms as tf

from . import layout
from . import scene as draw
from .state import AppState

#: A camera more than this off straight down, or off north up, is re-levelled [rad].
LEVEL_TOLERANCE = math.radians(0.5)
#: A zoom change of more than this factor lays the labels out again.
RELAYOUT_ZOOM = 1.15
#: For this long after a page's first camera report, a report of that same pose fits again [s].
REFIT_S = 10.0
#: The view a viser page reports before it takes the server's camera: look-at (0, 0, 0) from
#: (3, 3, 3), as look-at and distance (`fit_when_ready`).
PAGE_DEFAULT_VIEW = np.array([0.0, 0.0, 0.0, math.sqrt(27.0)])


def fit_bounds(bounds: tuple[float, float, float, float], clients: Sequence[viser.ClientHandle]) -> None:
    """Look at ``bounds`` from above on each of ``clients`` that has reported its canvas."""
    for c in clients:
        cam = c.camera
        if cam.update_timestamp == 0.0:
            continue  # the page has not reported its size yet; `fit_when_ready` will fit it
        position, look_at = draw.fit_bounds(bounds, cam.image_width, cam.image_height, fov=cam.fov)
        with c.atomic():
            cam.far = max(1000.0, 4.0 * position[2])
            cam.position, cam.look_at = position, look_at


def fit_when_ready(client: viser.ClientHandle, fit: Callable[[viser.ClientHandle], None]) -> None:
    """Call ``fit(client)`` when the new page first reports its camera (and canvas size).

    A page may report before this runs (the connect callback waits for a thread of
    viser's pool, which a busy machine is slow to give): then it fits at once. A page
    that reports its first pose again within `REFIT_S` had the fit undone by messages
    that reached it later (seen on a busy machine): it is fitted again, and so is one that
    reports the page's own default view (`PAGE_DEFAULT_VIEW`; a reloaded page reports it
    after the server's view), or a canvas of another size than the last fit's (a page
    still laying out when it first reported: a fit to that size left the map a third too
    large). A pose here is a look-at and a distance, so that the same view re-levelled
    (`CameraWatch`) counts too.
    """
    lock = threading.Lock()
    first: list[np.ndarray] = []
    since = [0.0]
    fitted_size = [(0, 0)]

    def on_camera(cam: viser.CameraHandle) -> None:
        look_at = np.asarray(cam.look_at, float)
        pose = np.append(look_at, np.linalg.norm(np.asarray(cam.position, float) - look_at))
        size = (int(cam.image_width), int(cam.image_height))
        with lock:
            if not first:
                first.append(pose)
                since[0] = time.monotonic()
            elif not (time.monotonic() - since[0] < REFIT_S
                      and (np.allclose(pose, first[0], atol=1e-6) or np.allclose(pose, PAGE_DEFAULT_VIEW, atol=1e-3)
                           or size != fitted_size[0])):
                return
            fitted_size[0] = size
        fit(client)

    client.camera.on_update(on_camera)
    if client.camera.update_timestamp > 0.0:
        on_camera(client.camera)


def is_level(wxyz: np.ndarray) -> bool:
    """Whether a camera with orientation ``wxyz`` (OpenCV axes) looks straight down, north up."""
    R_world_camera = tf.SO3(np.asarray(wxyz, dtype=float)).as_matrix()
    forward, screen_up = R_world_camera[:, 2], -R_world_camera[:, 1]
    cos_tol = math.cos(LEVEL_TOLERANCE)
    return bool(-forward[2] >= cos_tol and screen_up[1] >= cos_tol)


def level(client: viser.ClientHandle) -> None:
    """Turn ``client``'s camera straight down, north up, at the same distance and look-at."""
    cam = client.camera
    look_at = np.asarray(cam.look_at, dtype=float)
    dist = float(np.linalg.norm(np.asarray(cam.position) - look_at))
    with client.atomic():
        cam.position = (look_at[0], look_at[1] - 0.01, look_at[2] + max(dist, 0.1))
        cam.look_at = tuple(look_at)


def ground_m_per_px(cam: viser.CameraHandle) -> float:
    """Ground metres per CSS pixel at the point the camera looks at."""
    dist = float(np.linalg.norm(np.asarray(cam.position) - np.asarray(cam.look_at)))
    return layout.metres_per_pixel(max(dist, 1e-3), float(cam.fov), float(max(cam.image_height, 1)))


class CameraWatch:
    """Keeps each page's camera level (unless tilt is allowed) and reports zoom changes.

    Parameters
    ----------
    state : holds ``allow_tilt`` and ``m_per_px`` (the last reported zoom).
    on_zoom : called (from a viser thread) when the zoom changed by `RELAYOUT_ZOOM`.
    """

    def __init__(self, state: AppState, on_zoom: Callable[[], None],
                 guard: Callable[[Callable[..., None]], Callable[..., None]] = lambda f: f) -> None:
        self.state = state
        self.on_zoom = on_zoom
        self._guard = guard
        self._watched: set[int] = set()
        #: Clients being panned by a drag: their camera updates are expected, not re-levelled.
        self.relevels = 0

    def attach(self, client: viser.ClientHandle) -> None:
        """Watch ``client``'s camera (once, however often this is called)."""
        if client.client_id in self._watched:
            return
        self._watched.add(client.client_id)
        on_update = self._guard(lambda cam: self._on_update(client, cam))
        client.camera.on_update(on_update)
        # The page's report of a fit just sent can arrive before the line above (a page that
        # then stays still never reports again): take its camera now if it is level, that is
        # if the report came; otherwise the report is still on its way.
        if client.camera.update_timestamp > 0.0 and is_level(client.camera.wxyz):
            on_update(client.camera)

    def _on_update(self, client: viser.ClientHandle, cam: viser.CameraHandle) -> None:
        if cam.update_timestamp == 0.0:
            return
        if not self.state.allow_tilt and not is_level(cam.wxyz):
            self.relevels += 1
            level(client)
            return
        mpp = ground_m_per_px(cam)
        with self.state.lock:
            old = self.state.m_per_px
            if old is not None and abs(math.log(mpp / old)) < math.log(RELAYOUT_ZOOM):
                return
            self.state.m_per_px = mpp
        self.on_zoom()
