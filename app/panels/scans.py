"""The **Scans** folder: scan upload, bag topic, the scan range used and the lidar mount.

Scans are read with `localizer.scans.read_scans`; what the reader warns about (doubtful
but usable input) is shown as a yellow notification. The mount says where it came from
(the file, or typed in). The folder stays open or closed as the user left it; its title
names the scans.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import viser

from localizer import DriveConfig, LaserScan, LocalizerError, check_lidar_pose
from localizer.drive import odometry_distance, shows_motion
from localizer.scans import ScanRead, Upload, list_scan_topics, read_scans

from .. import guard
from ..messages import Message, from_error
from .host import ORDER, Host, set_value
from .section import Section


class ScansPanel:
    """The scans' widgets; the overlay itself is drawn by the `Host` (it needs a candidate)."""

    def __init__(self, host: Host, gui: viser.GuiApi) -> None:
        self.host = host
        self.gui = gui
        self.section: Section | None = None
        self.section = Section(gui, ORDER["scans"], self._label(), self._build,
                               expanded=not host.state.scans)

    def _label(self) -> str:
        state = self.host.state
        if not state.scans:
            return "Scans · none yet: upload a scan file"
        name = state.scan_name if len(state.scan_name) <= 28 else Path(state.scan_name).name[:28] + "…"
        return f"Scans · {name}, {len(state.scans)} scan" + ("s" if len(state.scans) != 1 else "")

    def _build(self) -> None:
        gui = self.gui
        self.md_scans = gui.add_markdown("")
        self.up_scan = gui.add_upload_button(
            "Upload scans", hint="ros2 topic echo YAML, ROS 1/2 bag (.bag/.db3/.mcap), CARMEN log")
        self.dd_topic = gui.add_dropdown("Topic", ("-",), visible=False, hint="LaserScan topic of the bag")
        self.num_first = gui.add_number("First scan", 1, min=1, step=1,
                                        hint="number of the first scan used, 1-based like the CLI's --span")
        self.num_last = gui.add_number("Last scan", 1, min=1, step=1,
                                       hint="number of the last scan used (inclusive), 1-based like --span")
        self.md_range = gui.add_markdown("")
        self.num_lx = gui.add_number("Lidar x [m]", 0.0, step=0.01, hint="lidar mount in the base frame")
        self.num_ly = gui.add_number("Lidar y [m]", 0.0, step=0.01)
        self.num_lyaw = gui.add_number("Lidar yaw [°]", 0.0, step=0.1)
        self.md_mount = gui.add_markdown("")
        g = self.host.guard
        self.up_scan.on_upload(g(self._on_scan_upload))
        self.dd_topic.on_update(g(self._on_topic))
        self.num_first.on_update(g(self._on_range_edit))
        self.num_last.on_update(g(self._on_range_edit))
        for handle in (self.num_lx, self.num_ly, self.num_lyaw):
            handle.on_update(g(self._on_mount_edit))
        if self._topics:
            self.dd_topic.options = tuple(self._topics)
            self.dd_topic.visible = True
        self.show_scans(redraw=False)

    _topics: tuple[str, ...] = ()

    # ------------------------------------------------------------------ showing
    def show_scans(self, redraw: bool = True) -> None:
        """Show the state's scans: range limits and values, the mount and where it came from."""
        state = self.host.state
        with state.lock:
            for handle in (self.num_first, self.num_last):
                handle.max = max(len(state.scans), 1)
            mx, my, myaw = state.mount
            set_value(self.num_lx, round(mx, 4))
            set_value(self.num_ly, round(my, 4))
            set_value(self.num_lyaw, round(math.degrees(myaw), 3))
            self._show_mount()
            self._show_range(redraw)
            if self.section is not None:  # None while the folder is built the first time
                self.section.label = self._label()

    def _show_mount(self) -> None:
        state = self.host.state
        mx, my, myaw = state.mount
        self.md_mount.content = (f"Lidar mount x {mx:.3f} m, y {my:.3f} m, yaw {math.degrees(myaw):.1f}°: "
                                 f"{guard.md(state.mount_source)}.")

    def _show_range(self, redraw: bool = True) -> None:
        state = self.host.state
        with state.lock:
            lo, hi = state.first + 1, state.last + 1  # shown 1-based, as the CLI's --span
            set_value(self.num_first, lo)
            set_value(self.num_last, hi)
            n = len(state.scans)
            self.md_range.content = f"Scans are numbered **1..{n}**, as in `--span {lo}..{hi}`." if n else ""
            if n == 0:
                self.md_scans.content = "No scans: upload a scan file."
            else:
                used = state.used_scans
                beams = sum(int(s.valid.sum()) for s in used)
                drive = ""
                if shows_motion(used):
                    drive = " " + self._drive_text(used, hi)
                self.md_scans.content = (f"**{guard.md(state.scan_name)}**: {n} scan(s); "
                                         f"using {lo}..{hi} ({beams} valid beams).{drive}")
            if redraw:
                self.host.redraw_scan()

    def _drive_text(self, used: list[LaserScan], hi: int) -> str:
        """What a drive's span means, and, before Run, why the search would refuse it."""
        state = self.host.state
        distance = odometry_distance(used)
        try:
            limit = state.settings().drive.max_distance_m
        except LocalizerError:
            limit = DriveConfig().max_distance_m
        source = guard.md(used[-1].odom_source)
        if distance > limit:
            return (f"**⚠ Their odometry ({source}) spans {distance:.1f} m, more than the {limit:g} m it is "
                    "trusted over: the search will refuse it. Pick a shorter span (First/Last scan).**")
        return (f"Their odometry ({source}) shows a drive of {distance:.1f} m: they are searched as one, "
                f"for the pose at scan {hi}.")

    def set_range(self, first: int, last: int) -> None:
        """Use scans ``first..last`` (0-based file indices, inclusive, clamped to what is loaded)."""
        with self.host.state.lock:
            self.host.state.set_scan_range(first, last)
            self._show_range()

    # ------------------------------------------------------------------ callbacks
    def _on_range_edit(self, ev: viser.GuiEvent[Any]) -> None:
        if ev.client is not None:  # set from Python: the state has it already
            n = max(len(self.host.state.scans), 1)  # the fields are 1-based
            self.set_range(guard.bounded_int(self.num_first.value, 1, n, 1) - 1,
                           guard.bounded_int(self.num_last.value, 1, n, 1) - 1)

    def _on_mount_edit(self, ev: viser.GuiEvent[Any]) -> None:
        if ev.client is None:
            return
        with self.host.state.lock:
            try:
                mount = check_lidar_pose("lidar mount", (self.num_lx.value, self.num_ly.value,
                                                         math.radians(float(self.num_lyaw.value))))
            except (LocalizerError, ValueError, OverflowError) as err:
                self.show_scans(redraw=False)  # the widgets show the mount in use again
                self.host.tell(ev.client, from_error("Lidar mount rejected", err) if isinstance(err, LocalizerError)
                               else Message("Lidar mount rejected", "The mount must be three numbers."))
                return
            self.host.state.set_mount(mount)
            self._show_mount()
            self.host.redraw_scan()

    def _on_scan_upload(self, ev: viser.GuiEvent[Any]) -> None:
        self.upload_scans(self.up_scan.value.name, self.up_scan.value.content, ev.client)

    def _on_topic(self, ev: viser.GuiEvent[Any]) -> None:
        if ev.client is not None:
            self.choose_topic(str(self.dd_topic.value), ev.client)

    # ------------------------------------------------------------------ reading
    def upload_scans(self, name: str, content: bytes, client: viser.ClientHandle | None) -> None:
        """Read an uploaded scan file (the bag's first LaserScan topic until one is picked)."""
        upload = Upload(name, content)
        try:
            topics = list_scan_topics(upload)
            read = read_scans(upload, topics[0] if topics else None)
        except LocalizerError as err:
            self.host.tell(client, from_error("Scan file rejected", err))
            return
        state = self.host.state
        with state.lock:
            state.scan_upload = upload
            self._topics = tuple(topics)
            self.dd_topic.options = self._topics or ("-",)  # set: `_on_topic` ignores it (no client)
            self.dd_topic.visible = bool(topics)
            self._use(read, f"{name} {topics[0]}" if topics else name)
            if topics:
                set_value(self.dd_topic, topics[0])
        self.host.notify(client, "Scans loaded", f"{name}: {len(state.scans)} scan(s), using "
                         f"{state.first + 1}..{state.last + 1}.", color="green")
        self._warn(read, client)

    def choose_topic(self, topic: str, client: viser.ClientHandle | None) -> None:
        """Read the uploaded bag again, from ``topic``."""
        upload = self.host.state.scan_upload
        if upload is None:
            return
        try:
            read = read_scans(upload, topic)
        except LocalizerError as err:
            self.host.tell(client, from_error("Topic not read", err))
            return
        self._use(read, f"{upload.name} {topic}")
        self._warn(read, client)

    def _use(self, read: ScanRead, name: str) -> None:
        with self.host.state.lock:
            self.host.state.set_scans(read, name, read.warnings)
            self.show_scans()

    def _warn(self, read: ScanRead, client: viser.ClientHandle | None) -> None:
        for warning in read.warnings:
            self.host.tell(client, Message("Scan warning", warning, color="yellow"))
