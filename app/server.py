"""The globloc browser tool: load a map and scans, search, pick a pose, export it.

`GloblocApp` wires an `app.state.AppState` to the panels of `app.panels` (Map, Scans,
Search, Candidates, Export), the background search (`app.worker`), the scene click and
the camera; the kernels load in the background meanwhile (`app.warmup`). A library error
shows as a notification and keeps the last good state. Scene changes happen under the
state's lock. Run it with ``globloc serve [--map MAP.yaml] [--scan FILE ...]``.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Sequence
from pathlib import Path

import viser

from localizer import Hypotheses, OccupancyMap, load_map, prepare
from localizer.scans import read_scans

from . import camera
from . import scene as draw
from .panels.candidates import CandidatesPanel
from .panels.export import ExportPanel
from .panels.host import Color
from .panels.map import MapPanel
from .panels.scans import ScansPanel
from .panels.search import SearchPanel
from .state import MODES, AppState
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

    def __init__(self, server: viser.ViserServer, state: AppState, out: Path | None = None) -> None:
        self.server = server
        self.state = state
        self.worker: SearchWorker[Hypotheses] = SearchWorker()
        start_warm_up()
        server.gui.configure_theme(show_share_button=False, control_width="large")
        server.scene.configure_environment_map(None)
        server.scene.set_up_direction("+z")
        gui = server.gui
        self.map_panel = MapPanel(self, gui)
        self.scans_panel = ScansPanel(self, gui)
        self.search_panel = SearchPanel(self, gui)
        self.candidates_panel = CandidatesPanel(self, gui)
        self.export_panel = ExportPanel(self, gui, out)
        server.scene.on_click()(self._on_scene_click)
        server.on_client_connect(self._on_connect)
        self.map_panel.show_map()
        self.scans_panel.show_scans()

    @property
    def scene(self) -> viser.SceneApi:
        """The scene the panels draw in."""
        return self.server.scene

    @property
    def layout(self) -> draw.MapLayout:
        """Where the current map lies in the scene."""
        return self.map_panel.layout

    def notify(self, client: viser.ClientHandle | None, title: str, body: str, color: Color = "red") -> None:
        """Show a notification to ``client``, or to every page when ``None``."""
        clients = [client] if client is not None else list(self.server.get_clients().values())
        for c in clients:
            c.add_notification(title, body, color=color, auto_close_seconds=8.0)

    # ------------------------------------------------------------------ transitions
    def set_map(self, grid: OccupancyMap) -> None:
        """Replace the map; raises `MapError` (state unchanged) when it cannot be searched."""
        prepared = prepare(grid)
        with self.state.lock:
            # Under the lock, so a Run either snapshots the old map and is cancelled
            # here, or snapshots the new one (see `SearchPanel.run`).
            self.worker.cancel()
            self.state.set_map(prepared)
            self.search_panel.show_region()
            self.refresh_candidates()
            self.map_panel.show_map()

    def set_mode(self, mode: str, client: viser.ClientHandle | None) -> None:
        """Start a click gesture (`app.state.MODES`); a pose needs scans."""
        with self.state.lock:
            ok = self.state.set_mode(mode)
            draw.draw_click_marker(self.scene, None, self.layout)
            if not ok:
                self.notify(client, "No scans", "upload scans before setting a pose")
                return
            self.map_panel.show_click(f"**{MODES[mode].capitalize()}.**")

    def select(self, k: int | None) -> None:
        """Select candidate ``k`` (0-based): highlight, scan overlay, table, export text."""
        with self.state.lock:
            if self.state.select(k):
                self._show_selection()

    def refresh_candidates(self) -> None:
        """Show the state's candidates and selection after they changed."""
        with self.state.lock:
            self.candidates_panel.show_candidates()
            self._show_selection()

    def _show_selection(self) -> None:
        self.candidates_panel.show_selection()
        self.export_panel.show()

    def redraw_scan(self) -> None:
        """Draw the used scans at the selected candidate."""
        self.candidates_panel.draw_scan()

    # ------------------------------------------------------------------ scene
    def _on_scene_click(self, ev: viser.SceneClickEvent) -> None:
        point = draw.ground_point(ev.ray_origin, ev.ray_direction)
        if point is None:
            return
        x, y = point
        text = f"Clicked x = {x:.3f} m, y = {y:.3f} m."
        with self.state.lock:
            click = self.state.click(x, y, pick_radius=2.0 * self.layout.marker)
            if click.kind == "first":
                draw.draw_click_marker(self.scene, (x, y), self.layout)
                step = "second corner" if self.state.mode == "box" else "a point the robot faces"
                self.map_panel.show_click(f"{text} **Now click {step}.**")
                return
            self.map_panel.show_click(text)
            if click.kind == "select":
                if click.index is not None:
                    self._show_selection()
                return
            draw.draw_click_marker(self.scene, None, self.layout)
            if click.kind == "box":
                if click.region is None:
                    self.notify(ev.client, "Box ignored", "the two corners must differ in x and y")
                else:
                    self.search_panel.show_region()
            elif click.guess is not None:
                self.candidates_panel.add_manual(click.guess, ev.client)

    def reset_camera(self, clients: Sequence[viser.ClientHandle] | None = None) -> None:
        """Top-down on the whole map: the default for new pages, and now for ``clients``."""
        camera.fit_top_down(self.server, self.layout, clients)

    def _on_connect(self, client: viser.ClientHandle) -> None:
        camera.fit_when_ready(client, lambda c: self.reset_camera([c]))


def start(map_path: Path, scans: Sequence[Path], topic: str | None = None, host: str = "127.0.0.1",
          port: int = 8080, out: Path | None = None) -> GloblocApp:
    """Load the inputs and start the server without blocking; raises `LocalizerError`."""
    grid = load_map(map_path)
    reads = [read_scans(path, topic=topic) for path in scans]
    state = AppState(grid, [s for r in reads for s in r], ", ".join(Path(p).name for p in scans),
                     [w for r in reads for w in r.warnings])
    server = viser.ViserServer(host=host, port=port, verbose=False)
    try:
        return GloblocApp(server, state, out=out)
    except BaseException:
        server.stop()
        raise


def serve(map_path: Path, scans: list[Path], topic: str | None = None, host: str = "127.0.0.1",
          port: int = 8080, out: Path | None = None) -> None:
    """Run the browser tool until Ctrl-C; prints the URL with the port actually bound."""
    app = start(map_path, scans, topic, host, port, out)
    for warning in app.state.scan_warnings:
        print(f"globloc: warning: {warning}", file=sys.stderr, flush=True)
    print(f"globloc: open http://{host}:{app.server.get_port()} (Ctrl-C to stop)", flush=True)
    try:
        while True:
            time.sleep(3600.0)
    finally:
        app.server.stop()


__all__ = ["GloblocApp", "serve", "start"]
