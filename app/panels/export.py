"""The **Export** folder: download the selected pose as ``PoseWithCovarianceStamped`` YAML.

The YAML comes from `localizer.export` (through `AppState.export_yaml`) and is written
exactly; the folder shows the pose in short, a warning when nav2's AMCL would misread
the map (an origin yaw other than 0), and in a closed **Details** fold the
``ros2 topic pub`` command and the nav2 AMCL parameters, all rounded as the YAML is
(`localizer.export.round_pose`: 1 mm and 0.0001 rad).
A **Send to robot** button will sit next to **Export pose** here.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import viser

from localizer import ExportError, LocalizerError, OutputError
from localizer.errors import format_error, one_line
from localizer.export import amcl_initial_pose_yaml, ros2_pub_command, round_pose, write_pose_yaml
from localizer.fileio import Guard, check_target

from .. import compat, guard, verdicts
from ..messages import Message, from_error, no_covariance, plain_text
from .copy import copy_block
from .host import ORDER, Host

EXPORT_NAME = "initialpose.yaml"


def origin_yaw_warning(origin_yaw: float) -> str:
    """The nav2 warning for a map whose origin yaw is not 0 (empty when it is 0)."""
    if abs(origin_yaw) < 1e-9:
        return ""
    return (f"**⚠ nav2's AMCL ignores the map origin's yaw** (here {origin_yaw:.3f} rad = "
            f"{math.degrees(origin_yaw):.1f}°): it places the map unrotated, so this pose will be off "
            "there. RViz and map_server use the yaw, as globloc does. Re-save the map with yaw 0 "
            "for AMCL.")


class ExportPanel:
    """The export button and text.

    Parameters
    ----------
    host : the app.
    gui : where the widgets go.
    out : when set, every export is also written there atomically.
    out_guard : what that write may replace (``serve``'s inputs never; a foreign file only
        with ``--force``), checked at each export as ``serve`` checked it at startup.
    """

    def __init__(self, host: Host, gui: viser.GuiApi, out: Path | None = None, out_guard: Guard | None = None) -> None:
        self.host = host
        self.gui = gui
        self.out = out
        self.out_guard = out_guard
        #: The confirmation open now (a doubted pose), if any.
        self.modal: compat.GuiModalHandle | None = None
        with gui.add_folder("Export", order=ORDER["export"]):
            # The row where "Send to robot" will go, next to Export pose.
            self.btn_export = gui.add_button("Export pose", color="blue",
                                             hint=f"download {EXPORT_NAME} (PoseWithCovarianceStamped); key Enter")
            self.md_summary = gui.add_markdown("")
            self.md_yaw = gui.add_markdown("", visible=False)
            self.fold = gui.add_folder("Details: ros2 command, nav2 AMCL parameters", expand_by_default=False)
            with self.fold:
                self.html_copy = gui.add_html("")  # copy buttons (`app.panels.copy`)
                self.md_export = gui.add_markdown("")
        self.btn_export.on_click(host.guard(self._on_export))

    def show(self) -> None:
        """Show how to use the selected pose, or why there is nothing to export."""
        state = self.host.state
        with state.lock:
            warning = origin_yaw_warning(state.grid.origin[2])
            self.md_yaw.content, self.md_yaw.visible = warning, bool(warning)
            try:
                k, cand, text = state.export_yaml()
            except ExportError as err:
                message = self._refusal(err)
                self.md_summary.content = f"Nothing to export: {message.text}"
                self.md_export.content = guard.md_code(message.detail)
                self.html_copy.content = ""
                self.btn_export.disabled = True
                return
            except LocalizerError:
                self.md_summary.content = "Nothing to export yet: select a candidate."
                self.md_export.content = ""
                self.html_copy.content = ""
                self.btn_export.disabled = True
                return
        self.btn_export.disabled = False
        x, y, yaw = cand.pose
        self.md_summary.content = (f"Candidate #{k + 1}: x {x:.3f} m, y {y:.3f} m, yaw {math.degrees(yaw):.1f}° "
                                   f"→ `{EXPORT_NAME}`.")
        snippet = amcl_initial_pose_yaml(round_pose(cand.pose))
        self.html_copy.content = (copy_block("Copy ros2 topic pub command", ros2_pub_command(text))
                                  + copy_block("Copy nav2 AMCL snippet", snippet))
        self.md_export.content = (  # fenced so that no frame id or text in them can end the block
            f"Publish it once:\n\n{guard.md_code(ros2_pub_command(text), 'bash')}\n\n"
            f"or start nav2 AMCL there (`nav2_params.yaml`):\n\n"
            f"{guard.md_code(snippet.rstrip(), 'yaml')}"
        )

    def _confirm(self, why: str, client: viser.ClientHandle) -> None:
        """Ask in the page before exporting a doubted pose: Export anyway, or Cancel."""
        if self.modal is not None and not self.modal.closed:
            return
        k = self.host.state.selected
        modal = self.gui.add_modal("Export a pose the search doubts?")
        with modal:
            self.gui.add_markdown(f"{guard.md(why, 1200)}\n\nExport candidate #{(k or 0) + 1} anyway?")
            yes = self.gui.add_button("Export anyway", color="yellow")
            no = self.gui.add_button("Cancel")
        self.modal = modal

        def answer(ok: bool) -> None:
            if not modal.closed:
                modal.close()
            if ok:
                self.export(client, confirmed=True)

        yes.on_click(self.host.guard(lambda _: answer(True)))
        no.on_click(self.host.guard(lambda _: answer(False)))

    def _refusal(self, err: ExportError) -> Message:
        """Why the selection cannot be exported, in plain words (no covariance, mostly)."""
        state = self.host.state
        k = state.selected
        if k is not None and 0 <= k < len(state.candidates):
            cand = state.candidates[k]
            if cand.covariance is None or not cand.covariance_ok:
                return no_covariance(k, cand)
        return from_error("Export failed", err)

    def _on_export(self, ev: viser.GuiEvent[Any]) -> None:
        self.export(ev.client)

    def doubt(self) -> str:
        """Why the tool itself doubts the selected pose ("" when it does not).

        The search's verdict (not this map, ambiguous), for a candidate of that search; the
        fit word, for a pose set by hand.
        """
        state = self.host.state
        k, verdict = state.selected, state.verdict
        if k is None or not 0 <= k < len(state.candidates):
            return ""
        cand = state.candidates[k]
        if not math.isfinite(cand.probability):  # set by hand: its own fit
            try:
                profile = verdict.profile if verdict is not None else None
                word = verdicts.fit_word(cand, state.settings().hypotheses, profile)
            except LocalizerError:
                return ""
            return f"the scan fits badly at this pose ({word})" if word.startswith("✗") else ""
        if verdict is None or not (verdict.consistency or verdict.ambiguity):
            return ""
        return "; ".join(plain_text(line) for line in verdict.lines() if line.startswith("**⚠"))

    def export(self, client: viser.ClientHandle | None, confirmed: bool = False) -> None:
        """What **Export pose** (or Enter) does: download the YAML (and save it to ``out``).

        A pose the tool itself doubts (`doubt`) is exported only once the user confirms it
        in the page, as the CLI's ``--out`` prints its warning in the hint's line.
        """
        state = self.host.state
        with state.lock:
            why = "" if confirmed else self.doubt()
            if why and client is not None:
                self._confirm(why, client)
                return
            try:
                k, _, text = state.export_yaml()
                if self.out is not None:  # the file may have changed since startup: check it again
                    check_target(self.out, guard=self.out_guard)
                    write_pose_yaml(self.out, text)
            except OutputError as err:  # --out refused: its own line, not "nothing to export"
                self.host.tell(client, Message("Pose not saved", f"Could not write {one_line(str(err))}"))
                return
            except ExportError as err:
                self.host.tell(client, self._refusal(err))
                return
            except LocalizerError as err:
                self.host.tell(client, Message("Nothing to export", "Select a candidate first.", format_error(err)))
                return
            self.show()
        if client is not None:
            client.send_file_download(EXPORT_NAME, text.encode(), save_immediately=True)
        where = f" and saved to {self.out}" if self.out is not None else ""
        self.host.notify(client, "Pose exported", f"Candidate #{k + 1}: {EXPORT_NAME} downloaded{where}.", "green")
