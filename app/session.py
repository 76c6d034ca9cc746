"""One browser tab: its own map, scans, settings, candidates and search, and its panels.

A `Session` is the panels' `app.panels.host.Host`. Its `app.state.AppState` and its two
`app.worker.SearchWorker` (the search, and the map's calibration from a log) are the tab's
own, so nothing one tab does changes or cancels another's; `app.server.GloblocApp` keeps
one session per tab and shares only the prepared maps underneath (`app.maps.SharedMaps`).

`attach` builds the panels on one page (its client-scoped ``gui`` and ``scene``); a
reload of the tab attaches the same session to the new page, which then shows the
state again. `detach` (the page went away) cancels the tab's search. Every callback of
the page runs through `guard`: a bug becomes a one-line notification, never a dead page.
Scene changes happen under the state's lock.
"""

from __future__ import annotations

import functools
import inspect
import logging
import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol, TypeVar

import numpy as np
import viser

from localizer import Hypotheses, LocalizerError, OccupancyMap, scan_endpoints_in_map
from localizer.errors import format_error

from . import camera, compat, guard
from . import scene as draw
from .gestures import Gestures
from .messages import Color, Message, from_error, plain_text
from .panels.candidates import CandidatesPanel
from .panels.export import ExportPanel
from .panels.keys import Keys
from .panels.map import MapPanel
from .panels.messages import MessageArea
from .panels.scans import ScansPanel
from .panels.search import SearchPanel
from .state import AppState
from .worker import SearchWorker

if TYPE_CHECKING:
    from localizer.fileio import Guard
    from localizer.profile import MapProfile
    from localizer.ros import RosLink
    from localizer.ros.watch import WatchLink

    from .maps import SharedMaps
    from .panels.calibrate import CalibratePanel
    from .panels.ros import RosPanel
    from .panels.watch import WatchPanel

_log = logging.getLogger(__name__)
F = TypeVar("F", bound=Callable[..., Any])


class Hub(Protocol):
    """What a session uses of the server that holds it."""

    server: viser.ViserServer
    out: Path | None
    out_guard: Guard | None
    maps: SharedMaps
    ros: RosLink | None
    follow_robot_map: bool
    watch_link: WatchLink | None
    watch_note: str


class Session:
    """One tab's state, search worker and panels.

    Parameters
    ----------
    hub : the server (`app.server.GloblocApp`): ``--out``, the shared maps, the robot.
    state : the tab's state (a fresh one from the ``serve`` inputs).
    tab : the tab's id (`app.tabs`).
    """

    def __init__(self, hub: Hub, state: AppState, tab: str) -> None:
        self.hub = hub
        self.state = state
        self.tab = tab
        self.worker: SearchWorker[Hypotheses] = SearchWorker()
        self.calibrator: SearchWorker[MapProfile] = SearchWorker()
        self.client: viser.ClientHandle | None = None
        self._gui: viser.GuiApi | None = None
        self._scene: viser.SceneApi | None = None
        self._server: viser.ViserServer | None = None
        self.ros_panel: RosPanel | None = None
        self.watch_panel: WatchPanel | None = None
        #: How many pages this session was drawn on (1 + reloads).
        self.attached = 0

    # ------------------------------------------------------------------ pages
    def attach(self, client: viser.ClientHandle) -> None:
        """Build the panels on ``client``'s page and draw the state there."""
        self._build(client.gui, client.scene, client, None)

    def attach_server(self, server: viser.ViserServer) -> None:
        """Build the panels on the server's shared gui and scene (every page sees them).

        For scripts and tests that drive one session without a browser; the tool gives
        each tab its own session (`attach`).
        """
        self._build(server.gui, server.scene, None, server)

    def _build(self, gui: viser.GuiApi, scene: viser.SceneApi, client: viser.ClientHandle | None,
               server: viser.ViserServer | None) -> None:
        with self.state.lock:
            self.detach()
            self.client, self._gui, self._scene, self._server = client, gui, scene, server
            self.attached += 1
            self.state.set_mode("select")
            self.gestures = Gestures(self)
            self.watch = camera.CameraWatch(self.state, self._on_zoom, self.guard)
            self.search_panel = SearchPanel(self, gui)
            self.messages = MessageArea(gui)
            self.candidates_panel = CandidatesPanel(self, gui)
            self.export_panel = ExportPanel(self, gui, self.hub.out, self.hub.out_guard)
            self.map_panel = MapPanel(self, gui)
            self.scans_panel = ScansPanel(self, gui)
            self.keys = Keys(self, gui, self.export_panel.export)
            if self.hub.ros is not None:
                from .panels.ros import RosPanel

                self.ros_panel = RosPanel(self, gui, self.hub.ros, self.scans_panel.show_scans,
                                          follow_map=self.hub.follow_robot_map)
                from .panels.watch import WatchPanel

                self.watch_panel = WatchPanel(self, gui, self.hub.watch_link, self.hub.watch_note,
                                              self.hub.ros.config.pose_topic)
            scene.on_click()(self.guard(self.gestures.on_click))
            self.map_panel.show_map()
            self.refresh_candidates()
        if client is not None:
            for title in ("Details", "Why"):  # folds near the bottom: scroll them into view when opened
                compat.scroll_into_view_on_open(client, title)
            camera.fit_when_ready(client, self.guard(self._first_look))

    def detach(self) -> None:
        """The page went away: stop the robot folder's refresh.

        A search runs on to its end: the page may come back, as a reload or a reconnect.
        """
        if self.ros_panel is not None:
            self.ros_panel.stop()
            self.ros_panel = None
        if self.watch_panel is not None:
            self.watch_panel.stop()
            self.watch_panel = None
        self.client = None

    def forget(self) -> None:
        """The tab is gone for good: cancel its search and its calibration."""
        self.detach()
        self.worker.cancel()
        self.calibrator.cancel()

    def _first_look(self, client: viser.ClientHandle) -> None:
        self.reset_camera([client])
        self.watch.attach(client)  # after the first fit: the camera before it is viser's default

    @property
    def server(self) -> viser.ViserServer:
        """The viser server this session's pages connect to."""
        return self.hub.server

    @property
    def scene(self) -> viser.SceneApi:
        """The scene the panels draw in (the page's own)."""
        if self._scene is None:
            raise RuntimeError("the session is not attached to a page")
        return self._scene

    @property
    def calibrate_panel(self) -> CalibratePanel:
        """The Map folder's calibration widgets (the page's of the moment)."""
        return self.map_panel.calibrate

    @property
    def layout(self) -> draw.MapLayout:
        """Where the current map lies in the scene."""
        return self.map_panel.layout

    def pages(self) -> list[viser.ClientHandle]:
        """The pages this session shows on: its tab's, or every page when on the server's gui."""
        if self.client is not None:
            return [self.client]
        return list(self._server.get_clients().values()) if self._server is not None else []

    # ------------------------------------------------------------------ guards
    def guard(self, fn: F) -> F:
        """``fn`` as a page callback: any exception becomes a one-line notification.

        A `LocalizerError` is the user's (a bad value); anything else is a bug, logged
        with its traceback (one line unless ``GLOBLOC_DEBUG`` is set) and reported as
        ``internal error (...)``. Async callbacks stay async (viser awaits them).
        """
        if inspect.iscoroutinefunction(fn):
            @functools.wraps(fn)
            async def run_async(*args: Any, **kwargs: Any) -> Any:
                try:
                    return await fn(*args, **kwargs)
                except Exception as err:
                    self._report(err)
                    return None

            return run_async  # type: ignore[return-value]

        @functools.wraps(fn)
        def run(*args: Any, **kwargs: Any) -> Any:
            try:
                return fn(*args, **kwargs)
            except Exception as err:
                self._report(err)
                return None

        return run  # type: ignore[return-value]

    def _report(self, err: Exception) -> None:
        line = format_error(err)
        if isinstance(err, LocalizerError):
            message = from_error("That did not work", err)
        else:
            _log.warning("globloc: page callback failed: %s", line, exc_info=bool(os.environ.get("GLOBLOC_DEBUG")))
            message = Message("Something went wrong", "The page keeps what it had.", line)
        try:
            self.tell(None, message)
        except Exception:  # the page itself is gone: nothing to tell
            _log.debug("could not report %s", line)

    # ------------------------------------------------------------------ messages
    def notify(self, client: viser.ClientHandle | None, title: str, body: str, color: Color = "red") -> None:
        """Show a one-line, plain-text notification on this tab (``client``, when given)."""
        for c in [client] if client is not None else self.pages():
            c.add_notification(guard.one_line(plain_text(title), 80), guard.one_line(plain_text(body)),
                               color=color, auto_close_seconds=8.0)

    def tell(self, client: viser.ClientHandle | None, message: Message) -> None:
        """Notify ``message`` and keep it, with its detail folded, under Run search."""
        self.notify(client, message.title, message.notice_body, message.color)
        if message.color in ("red", "yellow"):
            self.messages.show(message)

    # ------------------------------------------------------------------ transitions
    def set_map(self, grid: OccupancyMap) -> None:
        """Replace the tab's map; raises `MapError` (state unchanged) when it cannot be used."""
        guard.check_map(grid)
        prepared = self.hub.maps.prepare(grid)
        with self.state.lock:
            # Under the lock, so a Run either snapshots the old map and is cancelled
            # here, or snapshots the new one (see `SearchPanel.run`).
            self.worker.cancel()
            self.calibrator.cancel()  # a profile of the old map would be dropped anyway
            self.state.set_map(prepared)
            self.set_mode("select", None)
            self.map_panel.show_map()
            self.search_panel.show_region()
            self.refresh_candidates()
            self.messages.clear()

    def set_mode(self, mode: str, client: viser.ClientHandle | None) -> None:
        """Start a click gesture (`app.state.MODES`), or leave it (``"select"``, key Esc)."""
        with self.state.lock:
            ok = self.state.set_mode(mode)
            draw.draw_click_marker(self.scene, None, self.layout)
            draw.draw_pose_preview(self.scene, None, (0.0, 0.0), self.layout)
            self.scene.remove_by_name("/click/box")
            self.show_prompt()
        if not ok:
            self.tell(client, Message("No scans", "Upload scans before setting a pose (Scans, below)."))

    def show_prompt(self) -> None:
        """The gesture's prompt next to the button that started it (hidden in select mode)."""
        with self.state.lock:
            text, mode = self.state.prompt(), self.state.mode
            self.candidates_panel.show_prompt(text if mode == "pose" else "")
            self.search_panel.show_prompt(text if mode == "box" else "")

    def select(self, k: int | None) -> None:
        """Select candidate ``k`` (0-based): highlight, labels, scan overlay, table, export text."""
        with self.state.lock:
            if self.state.select(k):
                self.refresh_selection()

    def refresh_candidates(self) -> None:
        """Show the state's candidates and selection after they changed."""
        with self.state.lock:
            self.candidates_panel.show_candidates()
            self.refresh_selection()

    def refresh_selection(self) -> None:
        """Show the state's selection on every panel."""
        with self.state.lock:
            self.candidates_panel.show_selection()
            self.export_panel.show()

    def use_only_first_scan(self, client: viser.ClientHandle | None) -> None:
        """Use the first scan of the last search alone (its stack moved) and search again."""
        with self.state.lock:
            verdict = self.state.verdict
            first = verdict.first_scan if verdict is not None else self.state.first
            self.scans_panel.set_range(first, first)
        self.search_panel.run(client)

    def redraw_scan(self) -> None:
        """Draw the used scans at the selected candidate (or the preview)."""
        self.candidates_panel.draw_scan()

    def _on_zoom(self) -> None:
        with self.state.lock:
            self.map_panel.show_zoom(self.state.m_per_px)
            self.candidates_panel.draw_candidates()

    # ------------------------------------------------------------------ camera
    def reset_camera(self, clients: Sequence[viser.ClientHandle] | None = None) -> None:
        """Top-down on the whole map, on ``clients`` (the tab's page when ``None``)."""
        camera.fit_bounds(self.layout.bounds, self.pages() if clients is None else clients)

    def zoom_to_selected(self, clients: Sequence[viser.ClientHandle] | None = None) -> None:
        """Top-down on the selected candidate, wide enough for most of its scan."""
        with self.state.lock:
            k = self.state.selected
            scans, poses = self.state.overlay()
            if k is None:
                self.notify(clients[0] if clients else None, "Nothing selected", "Select a candidate first.")
                return
            x, y, yaw = self.state.candidates[k].pose
            reach = 5.0
            if scans:
                try:
                    pts = scan_endpoints_in_map(scans, (x, y, yaw), self.state.mount, poses)
                    reach = float(np.clip(np.percentile(np.hypot(pts[:, 0] - x, pts[:, 1] - y), 80), 3.0, 30.0))
                except LocalizerError:
                    pass
        camera.fit_bounds((x - reach, y - reach, x + reach, y + reach), self.pages() if clients is None else clients)

    def set_tilt(self, allow: bool) -> None:
        """Let the camera tilt (left-drag orbits), or keep it top-down (left-drag pans)."""
        with self.state.lock:
            self.state.allow_tilt = allow
            self.gestures.set_tilt(allow)
        if not allow:
            for c in self.pages():
                camera.level(c)

    def on_map_drawn(self) -> None:
        """New map images: they take the left-drags."""
        self.gestures.attach(self.map_panel.drag_targets)
