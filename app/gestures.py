"""Clicks and drags on the map: select, the two-click gestures, drag to pan or to set.

A click selects the nearest candidate, or goes on with the gesture under way (a box's
corners, a pose's position then heading). A left-drag on the map image depends on the
mode:

- select: it pans the view (viser does not orbit on a drag a node takes: the view stays
  top-down);
- pose: RViz's 2D Pose Estimate: press at the position, drag toward the heading, with a
  preview arrow, release to refine and add;
- box: press at one corner, drag to the other, with a preview box.

Drag callbacks are ``async`` so viser runs them in order on its event loop; the slow
part of a pose (the refine) runs in a thread.
"""

from __future__ import annotations

import threading
from typing import TYPE_CHECKING, Any

import numpy as np
import viser

from . import scene as draw
from .camera import ground_m_per_px

if TYPE_CHECKING:
    from .session import Session


class Gestures:
    """The scene's click and drag handling for one app."""

    def __init__(self, app: Session) -> None:
        self.app = app
        self._targets: list[Any] = []
        #: Per client id: camera position and pointer (normalised) when a pan started.
        self._pans: dict[int, tuple[np.ndarray, np.ndarray, float]] = {}
        self._drag_start: tuple[float, float] | None = None

    # ------------------------------------------------------------------ wiring
    def attach(self, handles: list[Any]) -> None:
        """Take left-drags on ``handles`` (the map images), unless tilt is allowed."""
        self._targets = list(handles)
        if not self.app.state.allow_tilt:
            for h in self._targets:
                h.remove_drag_callback()
                h.on_drag("left")(self.app.guard(self._on_drag))

    def set_tilt(self, allow: bool) -> None:
        """With tilt allowed a left-drag orbits the camera (viser's own), else it pans."""
        for h in self._targets:
            h.remove_drag_callback()
            if not allow:
                h.on_drag("left")(self.app.guard(self._on_drag))

    # ------------------------------------------------------------------ clicks
    def on_click(self, ev: viser.SceneClickEvent) -> None:
        """A click in the scene: where it meets the map, then what the mode does with it."""
        point = draw.ground_point(ev.ray_origin, ev.ray_direction)
        if point is not None:
            self.click(point, ev.client)

    def click(self, point: tuple[float, float], client: viser.ClientHandle | None) -> None:
        """A click on the map at ``point`` (map frame)."""
        app, state = self.app, self.app.state
        x, y = point
        text = f"Clicked x = {x:.3f} m, y = {y:.3f} m."
        with state.lock:
            click = state.click(x, y, pick_radius=2.0 * app.layout.marker)
            app.map_panel.show_click(text)
            if click.kind == "first":
                hint = "then the opposite corner" if state.mode == "box" else "then where it faces"
                draw.draw_click_marker(app.scene, (x, y), app.layout, hint)
                app.show_prompt()
                return
            if click.kind == "select":
                if click.index is not None:
                    app.refresh_selection()
                return
            draw.draw_click_marker(app.scene, None, app.layout)
            app.show_prompt()
            if click.kind == "box":
                if click.region is None:
                    app.notify(client, "Box ignored", "The two corners must differ in x and in y.")
                else:
                    app.search_panel.show_region()
                return
        if click.guess is not None:  # refine outside the lock: it takes a moment
            app.candidates_panel.add_manual(click.guess, client)

    # ------------------------------------------------------------------ drags
    async def _on_drag(self, ev: viser.SceneNodeDragEvent[Any]) -> None:
        mode = self.app.state.mode
        if mode == "select":
            self._pan(ev)
            return
        start = (float(ev.start_position[0]), float(ev.start_position[1]))
        end = (float(ev.end_position[0]), float(ev.end_position[1]))
        scene, lay = self.app.scene, self.app.layout
        if ev.phase == "start":
            self._drag_start = start
            return
        if self._drag_start is None:
            return
        if ev.phase == "update":
            if mode == "pose":
                draw.draw_pose_preview(scene, self._drag_start, end, lay)
            else:
                (x0, y0), (x1, y1) = self._drag_start, end
                draw.draw_region(scene, (min(x0, x1), min(y0, y1), max(x0, x1), max(y0, y1)), "/click/box")
            return
        first, self._drag_start = self._drag_start, None
        draw.draw_pose_preview(scene, None, end, lay)
        scene.remove_by_name("/click/box")
        client = ev.client

        def finish() -> None:  # two clicks: the drag's start and its end
            with self.app.state.lock:
                if self.app.state.mode != mode:
                    return
                self.app.state.first_click = None
            self.click(first, client)
            self.click(end, client)

        threading.Thread(target=self.app.guard(finish), name="globloc-gesture", daemon=True).start()

    def _pan(self, ev: viser.SceneNodeDragEvent[Any]) -> None:
        """Grab-pan: the map point under the pointer at the start stays under it."""
        cam = ev.client.camera
        key = ev.client.client_id
        pointer = np.asarray(ev.end_screen_pos, dtype=float)
        if ev.phase == "start":
            self._pans[key] = (np.asarray(cam.position, dtype=float), pointer, ground_m_per_px(cam))
            return
        if key not in self._pans:
            return
        position0, pointer0, mpp = self._pans[key]
        du, dv = (pointer - pointer0) * np.array([cam.image_width, cam.image_height])
        cam.position = position0 - np.array([du * mpp, -dv * mpp, 0.0])
        if ev.phase == "end":
            del self._pans[key]
