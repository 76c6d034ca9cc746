"""The top-down camera: fit the whole map into each page, once it reports its size.

`app.scene.top_down_camera` computes the view; this module sets it on viser's cameras.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Sequence

import viser

from . import scene as draw


def fit_top_down(
    server: viser.ViserServer, lay: draw.MapLayout, clients: Sequence[viser.ClientHandle] | None = None
) -> None:
    """Look at the whole map from above, on ``clients`` (all pages and new ones when ``None``)."""
    if clients is None:
        position, look_at = draw.top_down_camera(lay)
        initial = server.initial_camera
        initial.position, initial.look_at = position, look_at
        initial.far = max(1000.0, 4.0 * position[2])
    for c in clients if clients is not None else server.get_clients().values():
        cam = c.camera
        if cam.update_timestamp == 0.0:
            continue  # the page has not reported its size yet; `fit_when_ready` will fit it
        position, look_at = draw.top_down_camera(lay, cam.image_width, cam.image_height, fov=cam.fov)
        cam.position, cam.look_at = position, look_at


def fit_when_ready(client: viser.ClientHandle, fit: Callable[[viser.ClientHandle], None]) -> None:
    """Call ``fit(client)`` once, when the new page first reports its camera (and canvas size)."""
    fitted = threading.Event()

    def on_camera(_: viser.CameraHandle) -> None:
        if not fitted.is_set():
            fitted.set()
            fit(client)

    client.camera.on_update(on_camera)
