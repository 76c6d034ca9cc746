"""The Map folder's calibration: whether the map is calibrated, and "Calibrate from a log".

The log is read by the one scan reader (`localizer.scans.read_scans`: a CARMEN log, .gz
too, or a bag, with its map poses from ``/tf`` map -> base or ``/amcl_pose``, or with
odometry only, then tracked on the map: `localizer.calibrate_cli.log_map_poses`), checked
for poses (`localizer.calibrate_poses.check_posable`) on the upload's callback thread, and
calibrated by `localizer.api.calibrate` in the tab's own calibration worker, so the page
stays usable; its progress feeds the bar. **Run search** is disabled while it runs (a
search started then would not use the profile), and a calibration is refused while a
search runs. When it ends the profile is in the cache (`api.calibrate` keeps it), the
folder's line says calibrated, and a result on screen is re-judged with it
(`AppState.set_calibration`): the verdict's words change without a new search.
**Save beside the map** writes ``MAP.globloc-profile.yaml`` next to a map read from a
file, never over a file that globloc did not write (`localizer.fileio.Guard`).
Whatever fails, the map, its previous profile and the result stay as they were; the
reason is a notification and one line under the folder's calibration line until the next try.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import viser

from localizer import ConfigError, LaserScan, LocalizerError, SearchCancelled, Settings
from localizer.api import calibrate
from localizer.calibrate_cli import log_map_poses
from localizer.calibrate_io import Calibration, beside, write_profile
from localizer.calibrate_poses import check_posable
from localizer.profile import MapProfile
from localizer.scans import Upload, list_scan_topics, read_scans
from localizer.scans.odom import MapPoses

from .. import guard, warmup
from ..calibration import learned, status_line
from ..messages import Message, from_error
from ..worker import Progress
from .host import Host, set_value

#: The stage the calibration reports while it waits for the kernels.
WAITING = "waiting for the kernels"


class CalibratePanel:
    """The calibration's widgets, inside the Map folder (`app.panels.map.MapPanel`)."""

    def __init__(self, host: Host, gui: viser.GuiApi) -> None:
        self.host = host
        self.md_status = gui.add_markdown(status_line(host.state.calibration))
        #: Why the last try failed, kept in the folder until the next one (the notification fades).
        self.md_error = gui.add_markdown("", visible=False)
        self.up_log = gui.add_upload_button(
            "Calibrate from a log", hint="the log that built this map: a CARMEN log (.gz too) with its "
                                         "corrected poses, or a bag with /tf map -> base, /amcl_pose or odometry")
        self.progress = gui.add_progress_bar(0.0, visible=False)
        self.md_progress = gui.add_markdown("", visible=False)
        self.btn_cancel = gui.add_button("Cancel calibration", color="red", visible=False)
        self.btn_save = gui.add_button("Save beside the map", visible=False,
                                       hint="writes MAP.globloc-profile.yaml next to the map YAML, to commit with it")
        g = host.guard
        self.up_log.on_upload(g(self._on_log))
        self.btn_cancel.on_click(g(lambda _: self.host.calibrator.cancel()))
        self.btn_save.on_click(g(self._on_save))
        if host.calibrator.running:  # a page that came back during its tab's calibration
            self.show_running()
        self.show()

    #: Whether this page shows a calibration running (Save beside the map waits for its end).
    _busy = False

    # ------------------------------------------------------------------ showing
    def show(self) -> None:
        """The line for the state's calibration, and Save beside the map where it applies."""
        state = self.host.state
        with state.lock:
            cal, path = state.calibration, state.grid.yaml_path
            self.md_status.content = status_line(cal)
            self.btn_save.visible = bool(path) and cal.profile is not None and not cal.where.startswith(
                "beside the map") and not self._busy

    def refuse(self, client: viser.ClientHandle | None, message: Message) -> None:
        """Notify ``message`` and keep it in one line under the folder's calibration line."""
        self.host.notify(client, message.title, message.notice_body, message.color)
        self.md_error.content = f"⚠ **{guard.md(message.title)}:** {guard.md(message.detail or message.text)}"
        self.md_error.visible = True

    def show_running(self) -> None:
        """The bar and Cancel shown, the upload and Save disabled, the last failure's line gone."""
        self._busy = True
        self.md_error.visible = False
        self.up_log.disabled, self.btn_save.visible = True, False
        self.btn_cancel.visible, self.progress.visible, self.md_progress.visible = True, True, True

    def show_progress(self, fraction: float, stage: str) -> None:
        """The bar and its line while the log is measured (80%), then a few scans localized."""
        waiting = stage == WAITING
        f = guard.bounded(fraction, 0.0, 1.0, 0.0)
        self.progress.animated = waiting
        set_value(self.progress, 100.0 if waiting else 100.0 * f)
        what = ("waiting for the kernels" if waiting else "measuring the log's scans at their logged poses"
                if f < 0.8 else "localizing a few of them globally")
        self.md_progress.content = f"Calibrating: {what} ({f:.0%})."

    def show_ended(self) -> None:
        """The upload enabled again, the bar and Cancel hidden."""
        self._busy = False
        self.up_log.disabled = False
        self.btn_cancel.visible, self.progress.visible, self.md_progress.visible = False, False, False
        self.progress.animated = False
        self.show()

    # ------------------------------------------------------------------ calibrating
    def _on_log(self, ev: viser.GuiEvent[Any]) -> None:
        self.upload_log(self.up_log.value.name, self.up_log.value.content, ev.client)

    def upload_log(self, name: str, content: bytes, client: viser.ClientHandle | None) -> None:
        """Read an uploaded mapping log and calibrate the map from it in the background."""
        upload = Upload(name, content)
        try:
            topics = list_scan_topics(upload)
            read = read_scans(upload, topics[0] if topics else None)
            scans = list(read)
            map_poses = log_map_poses(upload, read, scans, track=False)
            check_posable(scans, name, map_poses)
            settings = self.host.state.inputs.settings(None)  # the model as set; the whole map for the global part
        except LocalizerError as err:
            self.refuse(client, from_error("Log rejected" if not isinstance(err, ConfigError) else
                                           "Settings rejected", err))
            return
        host, state = self.host, self.host.state
        with state.lock:  # with Run search's check under the same lock: never both at once
            if host.worker.running:
                message = Message("Search running", "Calibrate the map once the search has ended.", color="yellow")
            elif not self._start(scans, name, settings, map_poses):
                message = Message("Calibration running", "Wait for it or press Cancel calibration.", color="yellow")
            else:
                return
        self.refuse(client, message)

    def _start(self, scans: list[LaserScan], source: str, settings: Settings, map_poses: MapPoses | None) -> bool:
        """Start calibrating the state's map from ``scans``; returns whether it started (lock held)."""
        host, state = self.host, self.host.state
        prepared, generation = state.prepared, state.generation

        def work(progress: Progress) -> MapProfile:
            while not warmup.KERNELS_WARM.wait(0.25):
                if not progress(0.0, WAITING):
                    raise SearchCancelled("calibration cancelled")

            def report(fraction: float) -> None:
                if not progress(fraction, "calibrating"):
                    raise SearchCancelled("calibration cancelled")

            return calibrate(prepared, scans, settings, source=source, progress=report, map_poses=map_poses)

        def on_done(profile: MapProfile) -> None:
            calibration = learned(prepared, Calibration(profile, map_path=prepared.grid.yaml_path))
            with state.lock:
                current = state.set_calibration(calibration, generation)
                self._ended()
                if current:
                    host.refresh_candidates()
            if not current:
                host.calibrate_panel.refuse(None, Message(
                    "Calibration dropped", "The map changed while it was calibrated: calibrate the new map from "
                    "its own log.", color="yellow"))
                return
            rejudged = " The result on screen is judged by it now." if state.result is not None else ""
            host.notify(None, "Map calibrated", f"{profile.source}: {profile.n_used} of {profile.n_log} scans fit "
                        f"at their logged poses; the verdicts compare a scan with them.{rejudged}", color="green")

        def on_error(message: str) -> None:
            with state.lock:
                self._ended()
            host.calibrate_panel.refuse(None, Message("Calibration failed", "The map keeps the calibration it had.",
                                                      message))

        def on_cancelled() -> None:
            with state.lock:
                self._ended()
            host.notify(None, "Calibration cancelled", "The map keeps the calibration it had.", color="yellow")

        g = host.guard
        if host.calibrator.running:
            return False
        self.show_progress(0.0, "starting")  # before the worker runs: its first report must not be overwritten
        if not host.calibrator.start(work, g(lambda f, stage: host.calibrate_panel.show_progress(f, stage)),
                                     g(on_done), g(on_error), g(on_cancelled)):
            return False
        host.search_panel.show_calibrating(True)
        self.show_running()
        return True

    def _ended(self) -> None:
        """The tab's panels of the moment (a page may have reconnected) after the calibration."""
        self.host.search_panel.show_calibrating(False)
        self.host.calibrate_panel.show_ended()

    # ------------------------------------------------------------------ saving
    def _on_save(self, ev: viser.GuiEvent[Any]) -> None:
        self.save_beside(ev.client)

    def save_beside(self, client: viser.ClientHandle | None) -> None:
        """Write the profile beside the map's YAML (as ``globloc calibrate --beside``)."""
        from localizer.cli import input_files
        from localizer.fileio import Guard, is_profile_yaml

        state = self.host.state
        with state.lock:
            cal, path, generation = state.calibration, state.grid.yaml_path, state.generation
        if cal.profile is None or not path:
            self.refuse(client, Message("Nothing to save", "Calibrate a map read from a file first."))
            return
        target = beside(path)
        try:
            write_profile(target, cal.profile, Guard(is_profile_yaml, "profile", input_files(Path(path), None)))
        except LocalizerError as err:
            self.refuse(client, from_error("Profile not saved", err))
            return
        except OSError as err:
            self.refuse(client, Message("Profile not saved", "The file could not be written.",
                                        guard.one_line(f"{target}: {err.strerror or err}")))
            return
        with state.lock:
            state.set_calibration(Calibration(cal.profile, f"beside the map: {target}", map_path=path), generation)
            self.show()
            self.host.refresh_candidates()
        self.host.notify(client, "Profile saved", f"{target.name}, beside the map: commit it with the map; "
                         "globloc finds it there by itself.", color="green")
