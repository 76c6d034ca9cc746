"""The **Export** panel: download the selected pose as ``PoseWithCovarianceStamped`` YAML.

The YAML comes from `localizer.export` (through `AppState.export_yaml`); the panel also
shows the ``ros2 topic pub`` command and the nav2 AMCL parameters for the same pose.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import viser

from localizer import LocalizerError
from localizer.export import amcl_initial_pose_yaml, ros2_pub_command, write_pose_yaml

from .host import Host

EXPORT_NAME = "initialpose.yaml"


class ExportPanel:
    """The export button and text.

    Parameters
    ----------
    host : the app.
    gui : where the widgets go.
    out : when set, every export is also written there atomically.
    """

    def __init__(self, host: Host, gui: viser.GuiApi, out: Path | None = None) -> None:
        self.host = host
        self.out = out
        with gui.add_folder("Export"):
            self.btn_export = gui.add_button("Export pose", color="blue",
                                             hint="download PoseWithCovarianceStamped YAML")
            self.md_export = gui.add_markdown("")
        self.btn_export.on_click(self._on_export)

    def show(self) -> None:
        """Show how to use the selected pose, or why there is nothing to export."""
        try:
            k, cand, text = self.host.state.export_yaml()
        except LocalizerError as err:
            self.md_export.content = f"Nothing to export: {err}."
            return
        self.md_export.content = (
            f"Candidate #{k + 1}. Publish it once:\n\n"
            f"```bash\n{ros2_pub_command(text)}\n```\n\n"
            f"or start nav2 AMCL there (`nav2_params.yaml`):\n\n"
            f"```yaml\n{amcl_initial_pose_yaml(cand.pose)}```"
        )

    def _on_export(self, ev: viser.GuiEvent[Any]) -> None:
        self.export(ev.client)

    def export(self, client: viser.ClientHandle | None) -> None:
        """What **Export pose** does: download the YAML (and save it to ``out``)."""
        with self.host.state.lock:
            try:
                _, _, text = self.host.state.export_yaml()
                if self.out is not None:
                    write_pose_yaml(self.out, text)
            except LocalizerError as err:
                self.host.notify(client, "Export failed", str(err))
                return
            self.show()
        if client is not None:
            client.send_file_download(EXPORT_NAME, text.encode(), save_immediately=True)
        where = f" and saved to {self.out}" if self.out is not None else ""
        self.host.notify(client, "Pose exported", f"{EXPORT_NAME} downloaded{where}", "green")
