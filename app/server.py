"""The globloc browser tool: load a map and scans, search, pick a pose, export it.

`GloblocApp` wires an `app.state.AppState` to the panels of `app.panels` (Run and its
status, Candidates, Export, then the Map, Scans and Search settings folders), the keys,
the scene's clicks and drags (`app.gestures`), the camera (`app.camera`) and the
background search (`app.worker`); the kernels load in the background meanwhile
(`app.warmup`). A library error shows as a plain notification, with its detail in the
page, and keeps the last good state. Scene changes happen under the state's lock; the
server holds everything the page shows, so a reloaded page shows it all again. Run it
with ``globloc serve [--map MAP.yaml] [--scan FILE ...]``.
"""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import viser

from localizer import Hypotheses, LocalizerError, OccupancyMap, load_map, prepare, scan_endpoints_in_map
from localizer.ros import RosLink
from localizer.scans import read_scans

from . import camera, compat
from . import scene as draw
from .gestures import Gestures
from .messages import Color, Message, plain_text
from .panels.candidates import CandidatesPanel
from .panels.export import ExportPanel
from .panels.keys import Keys
from .panels.map import MapPanel
from .panels.messages import MessageArea
from .panels.ros import RosPanel, waiting_map
from .panels.scans import ScansPanel
from .panels.search import SearchPanel
from .state import AppState
from .warmup import start_warm_up
from .worker import SearchWorker


class GloblocApp:
    """The page for one viser server (shared by all its clients): state, panels, worker.

    It is the panels' `app.panels.host.Host`: what concerns more than one panel (a new
    map, new candidates, a selection, a click gesture) goes through its methods.

    Parameters
    ----------
    server : the viser server to build on.
    state : the map and scans shown at start.
    out : when set, every export is also written there atomically.
    """

    ros_panel: RosPanel | None = None  # `serve --ros`: the robot's folder (`app.panels.ros`)

    def __init__(self, server: viser.ViserServer, state: AppState, out: Path | None = None) -> None:
        self.server = server
        self.state = state
        self.worker: SearchWorker[Hypotheses] = SearchWorker()
        start_warm_up()
        server.gui.configure_theme(show_share_button=False, control_width="large")
        server.scene.configure_environment_map(None)
        server.scene.set_up_direction("+z")
        gui = server.gui
        self.gestures = Gestures(self)
        self.watch = camera.CameraWatch(state, self._on_zoom)
        self.search_panel = SearchPanel(self, gui)
        self.messages = MessageArea(gui)
        self.candidates_panel = CandidatesPanel(self, gui)
        self.export_panel = ExportPanel(self, gui, out)
        self.map_panel = MapPanel(self, gui)
        self.scans_panel = ScansPanel(self, gui)
        self.keys = Keys(self, gui, self.export_panel.export)
        server.scene.on_click()(self.gestures.on_click)
        server.on_client_connect(self._on_connect)
        self.map_panel.show_map()
        self.refresh_candidates()

    @property
    def scene(self) -> viser.SceneApi:
        """The scene the panels draw in."""
        return self.server.scene

    @property
    def layout(self) -> draw.MapLayout:
        """Where the current map lies in the scene."""
        return self.map_panel.layout

    # ------------------------------------------------------------------ messages
    def notify(self, client: viser.ClientHandle | None, title: str, body: str, color: Color = "red") -> None:
        """Show a plain-text notification to ``client``, or to every page when ``None``."""
        clients = [client] if client is not None else list(self.server.get_clients().values())
        for c in clients:
            c.add_notification(plain_text(title), plain_text(body), color=color, auto_close_seconds=8.0)

    def tell(self, client: viser.ClientHandle | None, message: Message) -> None:
        """Notify ``message`` and keep it, with its detail folded, under Run search."""
        self.notify(client, message.title, message.notice_body, message.color)
        if message.color in ("red", "yellow"):
            self.messages.show(message)

    def forget_uploads(self) -> None:
        """Drop finished upload acks now and once more in a moment (`app.compat`)."""
        compat.forget_upload_acks(self.server)
        later = threading.Timer(2.0, compat.forget_upload_acks, (self.server,))
        later.daemon = True
        later.start()

    # ------------------------------------------------------------------ transitions
    def set_map(self, grid: OccupancyMap) -> None:
        """Replace the map; raises `MapError` (state unchanged) when it cannot be searched."""
        prepared = prepare(grid)
        with self.state.lock:
            # Under the lock, so a Run either snapshots the old map and is cancelled
            # here, or snapshots the new one (see `SearchPanel.run`).
            self.worker.cancel()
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
            self.candidates_panel.draw_candidates()

    # ------------------------------------------------------------------ camera
    def reset_camera(self, clients: Sequence[viser.ClientHandle] | None = None) -> None:
        """Top-down on the whole map: the default for new pages, and now for ``clients``."""
        camera.fit_top_down(self.server, self.layout, clients)

    def zoom_to_selected(self, clients: Sequence[viser.ClientHandle] | None = None) -> None:
        """Top-down on the selected candidate, wide enough for most of its scan."""
        with self.state.lock:
            k, scans = self.state.selected, self.state.used_scans
            if k is None:
                self.notify(clients[0] if clients else None, "Nothing selected", "Select a candidate first.")
                return
            x, y, yaw = self.state.candidates[k].pose
            reach = 5.0
            if scans:
                try:
                    pts = scan_endpoints_in_map(scans, (x, y, yaw), self.state.mount)
                    reach = float(np.clip(np.percentile(np.hypot(pts[:, 0] - x, pts[:, 1] - y), 80), 3.0, 30.0))
                except LocalizerError:
                    pass
        camera.fit_bounds(self.server, (x - reach, y - reach, x + reach, y + reach), clients)

    def set_tilt(self, allow: bool) -> None:
        """Let the camera tilt (left-drag orbits), or keep it top-down (left-drag pans)."""
        with self.state.lock:
            self.state.allow_tilt = allow
            self.gestures.set_tilt(allow)
        if not allow:
            for c in self.server.get_clients().values():
                camera.level(c)

    def on_map_drawn(self) -> None:
        """New map images: they take the left-drags."""
        self.gestures.attach(self.map_panel.drag_targets)

    def _on_connect(self, client: viser.ClientHandle) -> None:
        def first_look(c: viser.ClientHandle) -> None:
            self.reset_camera([c])
            self.watch.attach(c)  # after the first fit: the camera before it is viser's default

        camera.fit_when_ready(client, first_look)


def start(map_path: Path | None, scans: Sequence[Path], topic: str | None = None, host: str = "127.0.0.1",
          port: int = 8080, out: Path | None = None, ros: RosLink | None = None) -> GloblocApp:
    """Load the inputs and start the server without blocking; raises `LocalizerError`.

    With ``ros`` (a running node) the page gets the Robot folder; without ``map_path`` it
    waits for the robot's map.
    """
    grid = load_map(map_path) if map_path is not None else waiting_map()
    reads = [read_scans(path, topic=topic) for path in scans]
    state = AppState(grid, [s for r in reads for s in r], ", ".join(Path(p).name for p in scans),
                     [w for r in reads for w in r.warnings])
    server = viser.ViserServer(host=host, port=port, verbose=False)
    try:
        app = GloblocApp(server, state, out=out)
        if ros is not None:
            app.ros_panel = RosPanel(app, server.gui, ros, app.scans_panel.show_scans, follow_map=map_path is None)
        return app
    except BaseException:
        server.stop()
        raise


def serve(map_path: Path | None, scans: list[Path], topic: str | None = None, host: str = "127.0.0.1",
          port: int = 8080, out: Path | None = None, ros: RosLink | None = None) -> None:
    """Run the browser tool until Ctrl-C; prints the URL with the port actually bound."""
    app = start(map_path, scans, topic, host, port, out, ros)
    for warning in app.state.scan_warnings:
        print(f"globloc: warning: {warning}", file=sys.stderr, flush=True)
    print(f"globloc: open http://{host}:{app.server.get_port()} (Ctrl-C to stop)", flush=True)
    try:
        while True:
            time.sleep(3600.0)
    finally:
        app.server.stop()
        if ros is not None:
            ros.close()


__all__ = ["GloblocApp", "serve", "start"]
