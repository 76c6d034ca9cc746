"""The globloc browser tool: load a map and scans, search, pick a pose, export it.

`GloblocApp` holds one `app.session.Session` per browser tab: each tab has its own map,
scans, settings, candidates and search, so one tab never changes or cancels another's
work; the prepared maps underneath are shared (`app.maps.SharedMaps`). A tab is known by
an id in its ``sessionStorage`` (`app.tabs`), so a reload shows the tab's state again.

A closed tab costs nothing for long (issue 19): its session is forgotten `DETACHED_S`
after its page went away (a reload comes back well within that), and its memory goes
back to the system; at most `MAX_SESSIONS` tabs are kept, and past that a new page is
told so in one line (tabs without a page go first). The callback threads end when idle
(`app.pool`), and uploads and frames are checked as they arrive (`app.wire`). The
kernels load in the background meanwhile (`app.warmup`). Run it with
``globloc serve [--map MAP.yaml] [--scan FILE ...]``.
"""

from __future__ import annotations

import contextlib
import ctypes
import gc
import logging
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import viser

from localizer import LaserScan, OccupancyMap, PreparedMap, load_map
from localizer.scans import read_scans

from . import guard, tabs, wire
from . import scene as draw
from .maps import SharedMaps
from .pool import Pool, call_later, use_pool
from .session import Session
from .state import AppState
from .warmup import start_warm_up

if TYPE_CHECKING:
    from localizer.fileio import Guard
    from localizer.ros import RosLink
    from localizer.ros.watch import WatchLink

    from .panels.ros import RosPanel
    from .panels.search import SearchPanel

_log = logging.getLogger(__name__)

#: A tab whose page went away is kept this long for a reload [s], then forgotten.
DETACHED_S = 45.0
#: At most this many tabs without a page are kept (the oldest go first).
DETACHED_KEPT = 8
#: At most this many tabs have a session (with or without a page); past it a new page is refused.
MAX_SESSIONS = 16
#: What a page past `MAX_SESSIONS` is told.
TOO_MANY = ("Too many open tabs: this server keeps {n}. Close a tab, then reload this page "
            "(a closed tab is released within a minute).")
#: How long a reloaded page waits for its old page's disconnect [s].
RELOAD_WAIT_S = 3.0


@dataclass(frozen=True)
class Inputs:
    """What every new tab starts with: the ``serve`` map and scans."""

    prepared: PreparedMap
    scans: tuple[LaserScan, ...]
    scan_name: str
    scan_warnings: tuple[str, ...]

    def state(self) -> AppState:
        """A fresh state for a new tab."""
        return AppState(self.prepared, self.scans, self.scan_name, self.scan_warnings)


class GloblocApp:
    """The server and its tabs' sessions.

    Parameters
    ----------
    server : the viser server to build on.
    inputs : what a new tab starts with.
    out : when set, every export of every tab is also written there atomically.
    out_guard : what a write to ``out`` may replace (``serve --force``, its inputs).
    ros : a running node (``serve --ros``): each tab gets a Robot folder over it.
    follow_robot_map : each tab takes the maps the robot publishes.
    """

    def __init__(self, server: viser.ViserServer, inputs: Inputs, out: Path | None = None,
                 ros: RosLink | None = None, follow_robot_map: bool = False, out_guard: Guard | None = None) -> None:
        self.server = server
        self.inputs = inputs
        self.out = out
        self.out_guard = out_guard
        self.ros = ros
        self.follow_robot_map = follow_robot_map
        self.watch_link: WatchLink | None = None  # the lost-robot watchdog (`app.panels.watch.start_watch`)
        self.watch_note = ""
        self.maps = SharedMaps()
        self.sessions: dict[str, Session] = {}
        self._by_client: dict[int, Session] = {}
        self._detached_at: dict[str, float] = {}
        self._lock = threading.RLock()
        self._newest: Session | None = None
        self._connected = threading.Condition(self._lock)
        self.pool = Pool()
        use_pool(server, self.pool)
        wire.quiet_bad_frames(server)
        start_warm_up()
        server.gui.configure_theme(show_share_button=False, control_width="large")
        server.scene.configure_environment_map(None)
        server.scene.set_up_direction("+z")
        # A new page starts looking at the serve map from above (its tab then fits its own).
        position, look_at = draw.top_down_camera(draw.map_layout(inputs.prepared.grid))
        server.initial_camera.position, server.initial_camera.look_at = position, look_at
        server.initial_camera.far = max(1000.0, 4.0 * position[2])
        server.on_client_connect(self._on_connect)
        server.on_client_disconnect(self._on_disconnect)

    # ------------------------------------------------------------------ tabs
    def _on_connect(self, client: viser.ClientHandle) -> None:
        try:
            tab = tabs.tab_id(client)
            session = self._reclaim(tab) if tab is not None else None
            if session is None:
                if not self._make_room():
                    client.add_notification("globloc", TOO_MANY.format(n=MAX_SESSIONS), color="red",
                                            with_close_button=False)
                    return
                tab = tab if tab is not None and tab not in self.sessions else tabs.new_id()
                tabs.set_tab_id(client, tab)
                session = Session(self, self.inputs.state(), tab)
            with self._lock:
                self.sessions[session.tab] = session
                self._detached_at.pop(session.tab, None)
                self._by_client[client.client_id] = session
            session.attach(client)
            wire.guard_uploads(client, upload_limits(session),
                               lambda line: session.notify(client, "Upload refused", line))
            with self._connected:
                self._newest = session
                self._connected.notify_all()
        except Exception as err:  # never leave a page without a word
            _log.warning("globloc: a page could not be set up: %s", guard.one_line(str(err)), exc_info=True)
            client.add_notification("globloc", "This page could not be set up; reload it.", color="red")

    def _reclaim(self, tab: str) -> Session | None:
        """The tab's session, if no other live page holds it (a reload's old page may still)."""
        deadline = time.monotonic() + RELOAD_WAIT_S
        while True:
            with self._lock:
                session = self.sessions.get(tab)
                if session is None:
                    return None
                live = session.client is not None and session.client.client_id in self.server.get_clients()
                if not live:
                    return session
            if time.monotonic() > deadline:
                return None  # a duplicated tab: the copy gets a session of its own
            time.sleep(0.1)

    def _on_disconnect(self, client: viser.ClientHandle) -> None:
        with self._lock:
            session = self._by_client.pop(client.client_id, None)
            if session is None or session.client is not client:
                return  # a page the session has left already (a reload attached it anew)
            session.detach()
            self._detached_at[session.tab] = time.monotonic()
        self._forget_old()
        call_later(self.server, DETACHED_S + 0.5, self._forget_old)

    def _make_room(self) -> bool:
        """Whether a new session may start: forgets the oldest pageless tabs past `MAX_SESSIONS`."""
        with self._lock:
            old = sorted(self._detached_at, key=self._detached_at.__getitem__)
            drop = old[:max(0, len(self.sessions) + 1 - MAX_SESSIONS)]
        self._forget(drop)
        with self._lock:
            return len(self.sessions) < MAX_SESSIONS

    def _forget_old(self) -> None:
        """Forget the tabs without a page for `DETACHED_S`, and the oldest past `DETACHED_KEPT`."""
        now = time.monotonic()
        with self._lock:
            old = sorted(self._detached_at, key=self._detached_at.__getitem__)
            drop = [tab for k, tab in enumerate(old)
                    if now - self._detached_at[tab] >= DETACHED_S or len(old) - k > DETACHED_KEPT]
        self._forget(drop)

    def _forget(self, drop: Sequence[str]) -> None:
        gone = []
        with self._lock:
            for tab in drop:
                if self._detached_at.pop(tab, None) is not None:  # still without a page
                    session = self.sessions.pop(tab, None)
                    if session is not None:
                        session.forget()
                        gone.append(session)
                        if self._newest is session:
                            self._newest = None
        if gone:
            del gone
            release_memory()

    def session_of(self, client: viser.ClientHandle) -> Session:
        """The session of ``client``'s tab; raises `KeyError` before it is set up."""
        with self._lock:
            return self._by_client[client.client_id]

    def newest(self, timeout: float = 30.0) -> Session:
        """The session of the page that connected last, waiting up to ``timeout`` s for one.

        For scripts and tests that drive one page; raises `TimeoutError`.
        """
        with self._connected:
            if not self._connected.wait_for(lambda: self._newest is not None, timeout):
                raise TimeoutError(f"no page connected within {timeout} s")
            assert self._newest is not None
            return self._newest

    # Single-page scripts and tests read the newest tab's session through these three.
    @property
    def state(self) -> AppState:
        """The newest tab's state (`newest`)."""
        return self.newest().state

    @property
    def ros_panel(self) -> RosPanel | None:
        """The newest tab's Robot folder (``serve --ros``)."""
        return self.newest().ros_panel

    @property
    def search_panel(self) -> SearchPanel:
        """The newest tab's Run search and settings."""
        return self.newest().search_panel


def upload_limits(session: Session) -> dict[str, str]:
    """Which `localizer.limits` limit each of the tab's upload buttons has (others: ``file_bytes``)."""
    return {session.map_panel.up_yaml._impl.uuid: "record_bytes",
            session.map_panel.up_image._impl.uuid: "image_bytes"}


def release_memory() -> None:
    """Collect what forgotten tabs held and give the freed heap back to the system.

    A session's objects hold each other (panels, handles, callbacks), so they wait for
    the cycle collector; glibc then keeps the freed pages unless asked (``malloc_trim``).
    """
    gc.collect()
    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):  # not glibc
            ctypes.CDLL(None).malloc_trim(0)


def start(map_path: Path | None, scans: Sequence[Path], topic: str | None = None, host: str = "127.0.0.1",
          port: int = 8080, out: Path | None = None, ros: RosLink | None = None,
          out_guard: Guard | None = None) -> GloblocApp:
    """Load the inputs and start the server without blocking; raises `LocalizerError`.

    With ``ros`` (a running node) each tab gets the Robot folder; without ``map_path``
    the tabs wait for the robot's map. Every write to ``out`` is checked by ``out_guard``
    (default: `localizer.cli.pose_guard` of these inputs, without ``--force``).
    """
    from localizer.cli import pose_guard

    from .panels.ros import waiting_map

    if out is not None and out_guard is None:
        out_guard = pose_guard(map_path, scans, False)

    grid: OccupancyMap = load_map(map_path) if map_path is not None else waiting_map()
    guard.check_map(grid)
    reads = [read_scans(path, topic=topic) for path in scans]
    maps = SharedMaps()
    inputs = Inputs(maps.prepare(grid), tuple(s for r in reads for s in r), ", ".join(Path(p).name for p in scans),
                    tuple(w for r in reads for w in r.warnings))
    server = viser.ViserServer(host=host, port=port, verbose=False)
    try:
        app = GloblocApp(server, inputs, out=out, ros=ros, follow_robot_map=ros is not None and map_path is None,
                         out_guard=out_guard)
        app.maps = maps
        if ros is not None:
            from .panels.watch import start_watch

            app.watch_link, app.watch_note = start_watch(ros, inputs.prepared, map_path)
        return app
    except BaseException:
        server.stop()
        raise


def serve(map_path: Path | None, scans: list[Path], topic: str | None = None, host: str = "127.0.0.1",
          port: int = 8080, out: Path | None = None, ros: RosLink | None = None,
          out_guard: Guard | None = None) -> None:
    """Run the browser tool until Ctrl-C; prints the URL with the port actually bound."""
    app = start(map_path, scans, topic, host, port, out, ros, out_guard)
    for warning in app.inputs.scan_warnings:
        print(f"globloc: warning: {guard.one_line(warning)}", file=sys.stderr, flush=True)
    print(f"globloc: open http://{host}:{app.server.get_port()} (Ctrl-C to stop)", flush=True)
    try:
        while True:
            time.sleep(3600.0)
    finally:
        app.server.stop()
        if app.watch_link is not None:
            app.watch_link.close()
        if ros is not None:
            ros.close()


__all__ = ["GloblocApp", "Inputs", "serve", "start"]
