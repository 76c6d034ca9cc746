"""The **Robot (ROS 2)** folder of ``globloc serve --ros``: the connection, the live scans, Send to robot.

It shows what the `localizer.ros.RosLink` node sees, refreshed every second: the ROS
domain, the topics seen, whether a map arrived and its size, the age and rate of the
last scan, and plain hints when something does not arrive (wrong ``ROS_DOMAIN_ID``, no
map_server, a QoS mismatch). **Use last N scans** takes the node's last scans as one
stationary set; **Send to robot** publishes the selected candidate on ``/initialpose``,
and only that click publishes anything. Without ``--map`` the page starts on
`waiting_map` and takes each map the robot publishes.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any

import numpy as np
import viser

from localizer import ExportError, LaserScan, LocalizerError, OccupancyMap
from localizer.drive import odometry_distance, shows_motion
from localizer.ros import RosLink, RosStatus

from .. import guard
from ..messages import Message, from_error
from .host import Host, set_value

#: Just below Export: the robot's side of exporting.
ORDER = 2.5
WAITING = "waiting for /map"


def waiting_map() -> OccupancyMap:
    """The map shown until the robot's arrives: 10 m of unknown inside a wall, named `WAITING`."""
    data = np.full((40, 40), -1, np.int8)
    data[[0, -1], :] = 100
    data[:, [0, -1]] = 100
    data[1:-1, 1:-1][::6, ::6] = 0
    return OccupancyMap(data, 0.25, (0.0, 0.0, 0.0), source=WAITING)


def status_markdown(s: RosStatus) -> str:
    """The status as the folder shows it: one line per item, the hints in bold below."""
    lines = s.lines()
    body = "\n".join(f"- {line}" for line in lines[1:])
    warn = "\n\n".join(f"**⚠ {h}**" for h in s.hints)
    sent = f"\n\nSent to robot: {s.published} time(s)." if s.published else ""
    return f"{lines[0]}.\n\n{body}" + (f"\n\n{warn}" if warn else "") + sent


class RosPanel:
    """The robot's widgets over one running `RosLink`.

    Parameters
    ----------
    host : the app.
    gui : where the widgets go.
    link : the running node.
    on_scans : called after the scans changed (the Scans folder shows them).
    follow_map : take every map the robot publishes (``serve --ros`` without ``--map``).
    """

    def __init__(self, host: Host, gui: viser.GuiApi, link: RosLink, on_scans: Callable[[], None],
                 follow_map: bool) -> None:
        self.host = host
        self.link = link
        self.on_scans = on_scans
        self.follow_map = follow_map
        self._generation = 0
        self._stop = threading.Event()
        with gui.add_folder(f"Robot · ROS 2 domain {link.domain_id}", order=ORDER):
            self.md_status = gui.add_markdown("Connecting…")
            self.num_take = gui.add_number("Scans to take", link.config.keep, min=1, max=link.config.keep, step=1,
                                           hint="the last N scans, taken as one stationary set")
            self.btn_take = gui.add_button("Use last scans", hint="the robot must stand still while they were taken")
            self.num_seconds = gui.add_number("Drive seconds", 10.0, min=1.0, max=600.0, step=1.0,
                                              hint=f"the last N seconds of scans, placed by {link.config.odom_topic}")
            self.btn_drive = gui.add_button("Use the last N seconds",
                                            hint="a short drive: tells apart places one scan cannot (a corridor)")
            self.btn_send = gui.add_button("Send to robot", color="green",
                                           hint=f"publish the selected candidate once on {link.config.pose_topic}")
            self.md_sent = gui.add_markdown("")
        self.btn_take.on_click(host.guard(self._on_take))
        self.btn_drive.on_click(host.guard(self._on_drive))
        self.btn_send.on_click(host.guard(self._on_send))
        self._thread = threading.Thread(target=self._watch, name="globloc-ros-panel", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------ status
    def refresh(self) -> None:
        """Show the node's status now, and take a new map when following the robot's."""
        status = self.link.status()
        text = status_markdown(status)
        if self.md_status.content != text:
            self.md_status.content = text
        generation = self.link.map_generation
        grid = self.link.map()
        if self.follow_map and grid is not None and generation != self._generation:
            self._generation = generation
            try:
                self.host.set_map(grid)
            except LocalizerError as err:
                self.host.tell(None, from_error("Robot map not used", err))
                return
            rows, cols = grid.shape
            self.host.notify(None, "Map from the robot", f"{cols} x {rows} cells at {grid.resolution:g} m.", "green")

    def _watch(self) -> None:
        while not self._stop.wait(1.0 if self._generation else 0.25):
            try:
                self.refresh()
            except Exception:  # a status read racing the node's shutdown: try again next time
                continue

    def stop(self) -> None:
        """Stop refreshing (the node is closed by its owner)."""
        self._stop.set()

    # ------------------------------------------------------------------ actions
    def _on_take(self, ev: viser.GuiEvent[Any]) -> None:
        self.take_scans(guard.bounded_int(self.num_take.value, 1, 10**6, 1), ev.client)

    def take_scans(self, n: int, client: viser.ClientHandle | None) -> None:
        """Use the robot's last ``n`` scans (with the mount ``/tf_static`` gives)."""
        scans = self.link.scans(max(n, 1))
        if not self._use(scans, f"{len(scans)} live scan(s) from {scans[0].source if scans else ''}", client):
            return
        set_value(self.num_take, len(scans))
        self.host.notify(client, "Scans taken", f"{len(scans)} scan(s) from the robot; now Run search.", "green")

    def _on_drive(self, ev: viser.GuiEvent[Any]) -> None:
        self.take_drive(guard.bounded(self.num_seconds.value, 1.0, 600.0, 10.0), ev.client)

    def take_drive(self, seconds: float, client: viser.ClientHandle | None) -> None:
        """Use the robot's scans of the last ``seconds``, all of them: a drive when its odometry
        shows motion (else a stationary set, checked as one).
        """
        scans = self.link.scans_since(seconds)
        name = f"{len(scans)} live scan(s) over {seconds:g} s from {scans[0].source if scans else ''}"
        if not self._use(scans, name, client, whole=True):
            return
        if shows_motion(scans):
            text = (f"{len(scans)} scans over {odometry_distance(scans):.1f} m, odometry from "
                    f"{scans[-1].odom_source}; now Run search.")
        elif any(s.odom_pose is None for s in scans):
            text = (f"{len(scans)} scans, but no odometry on {self.link.config.odom_topic} for them: they are "
                    "searched as taken standing still.")
        else:
            text = f"{len(scans)} scans; the odometry shows no motion: they are searched as one stationary set."
        self.host.notify(client, "Scans taken", text, "green")

    def _use(self, scans: list[LaserScan], name: str, client: viser.ClientHandle | None, whole: bool = False) -> bool:
        """Show ``scans`` as the page's scans (all of them used with ``whole``); say so when none came."""
        if not scans:
            self.host.tell(client, Message("No scans yet", f"Nothing arrived on {self.link.status().scan_topic} "
                                                           "yet: see the hints in the Robot folder."))
            return False
        state = self.host.state
        with state.lock:
            state.set_scans(scans, name)
            if whole:
                state.set_scan_range(0, len(scans) - 1)
            self.on_scans()
        return True

    def _on_send(self, ev: viser.GuiEvent[Any]) -> None:
        self.send(ev.client)

    def send(self, client: viser.ClientHandle | None) -> None:
        """What **Send to robot** does: publish the selected candidate once, and say what happened."""
        state = self.host.state
        with state.lock:
            try:
                k, cand, _ = state.export_yaml()  # the same checks as Export pose
            except ExportError as err:
                self.host.tell(client, from_error("Not sent", err))
                return
            except LocalizerError as err:
                self.host.tell(client, Message("Nothing to send", "Select a candidate first.", str(err)))
                return
            frame = state.grid.frame_id
        try:
            result = self.link.send_pose(cand, frame)
        except LocalizerError as err:
            self.host.tell(client, from_error("Not sent", err))
            return
        self.md_sent.content = f"Candidate #{k + 1}: {result.text}"
        self.host.notify(client, "Sent to robot" if result.sent else "Not sent", result.text,
                         "green" if result.sent else "yellow")
