"""The **Watch** folder of ``globloc serve --ros``: the lost-robot watchdog on the live robot.

It shows what the server's one `localizer.ros.watch.WatchLink` says, refreshed twice a
second: the state and its reason in words, the score and the evidence against the
threshold, the false-alarm rate promised, where the stack's pose comes from. When the
watchdog proposes a pose it draws, on the map, the stack's pose (red) and the proposal
(green) with the search's scans at both, and **Send proposal to /initialpose** publishes
the proposal (carried by the odometry to now) once, through `WatchLink.send_proposal`:
only that click publishes anything from this folder. The watchdog runs only for a
calibrated ``--map`` (`start_watch`); otherwise the folder says why, in one line.
"""

from __future__ import annotations

import math
import threading
from pathlib import Path
from typing import Any

import numpy as np
import viser

from localizer import LocalizerError, PreparedMap
from localizer.api import scan_endpoints_in_map
from localizer.errors import format_error
from localizer.geometry import Pose, compose, invert, transform_points
from localizer.ros import RosLink
from localizer.ros.watch import WatchLink
from localizer.ros.watch_view import WatchView
from localizer.watch_limits import promise

from .host import Host

#: Just above the Robot folder: when the robot is lost, this is what to look at.
ORDER = 2.45
STACK_RGB = (220, 40, 40)
PROPOSAL_RGB = (0, 160, 60)
_STATE_WORD = {"tracking": "✓ tracking", "doubtful": "⚠ DOUBTFUL", "lost": "✗ LOST"}


def start_watch(link: RosLink, prepared: PreparedMap, map_path: Path | None) -> tuple[WatchLink | None, str]:
    """The watchdog over ``link`` for the calibrated ``map_path``; else ``None`` and why not, in one line."""
    from localizer.calibrate_io import find_profile
    from localizer.watch import Watchdog

    if map_path is None:
        return None, ("Not watching: the watchdog needs a calibrated map file; start with globloc serve --ros "
                      "--map MAP.yaml.")
    try:
        profile = find_profile(prepared).profile
        if profile is None:
            return None, (f"Not watching: {map_path} is not calibrated: run globloc calibrate --map {map_path} "
                          "--log MAPPING_LOG --beside.")
        return WatchLink(link, Watchdog(prepared, profile), map_path.name), ""
    except LocalizerError as err:  # a profile that cannot set the thresholds: the page still serves
        return None, f"Not watching: {format_error(err)}"


def view_markdown(v: WatchView, topic: str) -> str:
    """The folder's text for ``v``."""
    lines = [f"**{_STATE_WORD.get(v.state, v.state)}**: {v.reason}.", "",
             f"- score {v.score:.1f}; evidence {v.statistic:.1f} against the threshold {v.threshold:.1f} "
             f"(doubtful from {v.doubtful_level:.1f})",
             f"- promised: {promise(v.false_alarms_per_hour, v.rate_hz)}",
             f"- the stack's pose: {v.pose_source}",
             f"- {v.map_note}",
             f"- {v.steps} scans, {v.scored} scored, {v.searches} search(es); sent to {topic}: {v.published}"]
    if v.note:
        lines.append(f"- **note:** {v.note}")
    p = v.proposal_now
    if v.proposal is not None and p is not None:
        last = "Proposal" if v.state != "tracking" else "Last proposal"
        lines += ["", f"**{last}:** x {p[0]:.3f} m, y {p[1]:.3f} m, yaw {math.degrees(p[2]):.1f}° now (carried by "
                      f"the odometry since its scan): {v.proposal.reason}. On the map, at that scan's time: green the "
                      "proposal, red the stack's pose, with the scans at both."]
    return "\n".join(lines)


def _drawn_scans(v: WatchView) -> tuple[list[Any], list[Pose] | None]:
    """The search's scans and their bases relative to the last (a drive), or the last scan alone."""
    assert v.proposal_search is not None
    scans = list(v.proposal_search.scans)
    last = scans[-1].odom_pose
    if len(scans) > 1 and last is not None and all(s.odom_pose is not None for s in scans):
        return scans, [compose(invert(last), s.odom_pose) for s in scans if s.odom_pose is not None]
    return scans[-1:], None


class WatchPanel:
    """The watchdog's widgets over the server's `WatchLink` (``None``: the folder says ``why_not``)."""

    def __init__(self, host: Host, gui: viser.GuiApi, watch: WatchLink | None, why_not: str, topic: str) -> None:
        self.host, self.watch, self.topic = host, watch, topic
        self._drawn: object = None
        self._stop = threading.Event()
        with gui.add_folder("Watch · lost-robot watchdog", order=ORDER):
            self.md_state = gui.add_markdown(why_not or "Starting the watchdog…")
            self.btn_send = gui.add_button(f"Send proposal to {topic}", color="green", disabled=True,
                                           hint="publish the watchdog's proposal once, carried to where the robot is "
                                                "now")
            self.md_sent = gui.add_markdown("")
        self.btn_send.on_click(host.guard(self._on_send))
        if watch is not None:
            self._thread = threading.Thread(target=self._refresh_loop, name="globloc-watch-panel", daemon=True)
            self._thread.start()

    def refresh(self) -> None:
        """Show the watchdog now; draw the proposal when it is new."""
        if self.watch is None:
            return
        v = self.watch.view()
        text = view_markdown(v, self.topic)
        if self.md_state.content != text:
            self.md_state.content = text
        sendable = v.proposal is not None and v.state != "tracking"  # tracking: the stack's pose fits again
        if self.btn_send.disabled == sendable:
            self.btn_send.disabled = not sendable
        if v.proposal is not None and v.proposal is not self._drawn:
            self._draw(v)

    def _draw(self, v: WatchView) -> None:
        state = self.host.state
        assert self.watch is not None and v.proposal is not None and v.proposal_search is not None
        with state.lock:
            scene = self.host.scene
            scene.remove_by_name("/watch")
            if state.prepared.content_hash != self.watch.dog.prepared.content_hash:
                return  # the page shows another map: the poses would be drawn in the wrong place
            self._drawn = v.proposal
            L = self.host.layout.marker
            scans, bases = _drawn_scans(v)
            for name, pose, rgb in (("stack", v.proposal_search.stack_pose, STACK_RGB),
                                    ("proposal", v.proposal.pose, PROPOSAL_RGB)):
                x, y, yaw = pose
                tip = (x + 2.0 * L * math.cos(yaw), y + 2.0 * L * math.sin(yaw), 0.05)
                scene.add_arrows(f"/watch/{name}/arrow", np.array([[[x, y, 0.05], tip]]), rgb,
                                 shaft_radius=0.1 * L, head_radius=0.3 * L, head_length=0.6 * L)
                scene.add_label(f"/watch/{name}/label", "proposal" if name == "proposal" else "stack's pose",
                                position=(x, y, 0.07), anchor="top-left", font_screen_scale=1.0)
                try:
                    pts = scan_endpoints_in_map(scans, pose, scans[-1].T_base_lidar, bases)
                except LocalizerError:
                    continue
                cloud = np.column_stack([pts, np.full(len(pts), 0.035)]).astype(np.float32)
                scene.add_point_cloud(f"/watch/{name}/scan", cloud, rgb, point_size=max(2.0 * state.grid.resolution,
                                                                                       0.04),
                                      point_shape="circle", precision="float32")
                if bases is not None:
                    path = np.column_stack([transform_points(pose, np.array([b[:2] for b in bases])),
                                            np.full(len(bases), 0.045)]).astype(np.float32)
                    scene.add_line_segments(f"/watch/{name}/path", np.stack([path[:-1], path[1:]], axis=1), rgb,
                                            thickness=3.0, thickness_units="screen")

    def _refresh_loop(self) -> None:
        while not self._stop.wait(0.5):
            try:
                self.refresh()
            except Exception:  # a read racing the page's or the node's shutdown: try again next time
                continue

    def stop(self) -> None:
        """Stop refreshing (the watchdog is closed by the server)."""
        self._stop.set()

    def _on_send(self, ev: viser.GuiEvent[Any]) -> None:
        self.send(ev.client)

    def send(self, client: viser.ClientHandle | None) -> None:
        """What **Send proposal** does: publish it once, and say what happened."""
        if self.watch is None:
            return
        result = self.watch.send_proposal()
        self.md_sent.content = result.text
        self.host.notify(client, "Proposal sent" if result.sent else "Not sent", result.text,
                         "green" if result.sent else "yellow")
