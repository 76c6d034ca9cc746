"""The **Candidates** panel: the ambiguity warning, the list and table, the drawn scale,
and **Set pose** (a manual guess, refined with `localizer.refine_pose`).

It draws the candidates, the selection and the scan overlay at the selected candidate.
"""

from __future__ import annotations

import math
from typing import Any

import viser

from localizer import LocalizerError, Pose, refine_pose, scan_endpoints_in_map

from .. import scene as draw
from .host import Host, set_value

NO_CANDIDATES = "No candidates yet: run the search."


def _fmt(v: float, digits: int = 3) -> str:
    return f"{v:.{digits}f}" if math.isfinite(v) else "-"


class CandidatesPanel:
    """The candidates' widgets and their drawing in the scene."""

    def __init__(self, host: Host, gui: viser.GuiApi) -> None:
        self.host = host
        with gui.add_folder("Candidates"):
            self.md_warn = gui.add_markdown("", visible=False)
            self.dd_cand = gui.add_dropdown("Candidate", ("-",), hint="or click one in the map")
            self.md_table = gui.add_markdown(NO_CANDIDATES)
            self.num_scale = gui.add_number(
                "Uncertainty drawn ×", 1.0, min=1.0, max=200.0, step=1.0,
                hint="magnifies the 95 % x-y ellipses and ±2σ yaw wedges (1 = true size)")
            self.btn_manual = gui.add_button("Set pose (2 clicks)",
                                             hint="like RViz's 2D Pose Estimate, then refined")
        self.dd_cand.on_update(self._on_choice)
        self.num_scale.on_update(lambda _: self.draw_candidates())
        self.btn_manual.on_click(self._on_manual)

    # ------------------------------------------------------------------ showing
    def show_candidates(self) -> None:
        """Show the state's candidates: list, ambiguity warning, markers, table."""
        state = self.host.state
        with state.lock:
            labels = tuple(draw.candidate_label(k, c) for k, c in enumerate(state.candidates))
            self.dd_cand.options = labels or ("-",)
            self.md_warn.content = f"**⚠ Ambiguous:** {state.ambiguity_note}" if state.ambiguous else ""
            self.md_warn.visible = state.ambiguous
            self.draw_candidates()
            self._update_table()

    def show_selection(self) -> None:
        """Show the state's selection: list value, highlight, scan overlay, table."""
        state = self.host.state
        with state.lock:
            k = state.selected
            if k is not None:
                set_value(self.dd_cand, self.dd_cand.options[k])
            draw.draw_selection(self.host.scene, state.candidates, k, self.host.layout)
            self.draw_scan()
            self._update_table()

    def draw_candidates(self) -> None:
        """Markers, labels and uncertainty of every candidate, at the chosen scale."""
        state = self.host.state
        with state.lock:
            scale = max(float(self.num_scale.value), 1.0)
            draw.draw_candidates(self.host.scene, state.candidates, state.selected, self.host.layout, scale)

    def draw_scan(self) -> None:
        """The used scans' endpoints at the selected candidate (none without a selection)."""
        state = self.host.state
        with state.lock:
            pts = None
            if state.selected is not None and state.used_scans:
                try:
                    pose = state.candidates[state.selected].pose
                    pts = scan_endpoints_in_map(state.used_scans, pose, state.mount)
                except LocalizerError:
                    pts = None
            draw.draw_scan(self.host.scene, pts, state.grid.resolution)

    def _update_table(self) -> None:
        state = self.host.state
        if not state.candidates:
            self.md_table.content = NO_CANDIDATES
            return
        rows = ["| | x | y | yaw° | σx | σy | σyaw° | p | inl |", "|" + "---|" * 9]
        for k, c in enumerate(state.candidates):
            sig = c.sigmas or (float("nan"),) * 3
            mark = f"**▶#{k + 1}**" if k == state.selected else f"#{k + 1}"
            rows.append(
                f"| {mark} | {_fmt(c.pose[0], 2)} | {_fmt(c.pose[1], 2)} | "
                f"{_fmt(math.degrees(c.pose[2]), 1)} | {_fmt(sig[0])} | {_fmt(sig[1])} | "
                f"{_fmt(math.degrees(sig[2]), 2)} | {_fmt(c.probability, 3)} | "
                f"{_fmt(c.inlier_fraction, 2)} |"
            )
        self.md_table.content = "\n".join(rows) + "\n\nx, y, σ in m; p: probability; inl: inliers."

    # ------------------------------------------------------------------ callbacks
    def _on_choice(self, ev: viser.GuiEvent[Any]) -> None:
        if ev.client is None:  # set from Python: the selection is already made
            return
        state = self.host.state
        with state.lock:
            options = self.dd_cand.options
            if state.candidates and self.dd_cand.value in options:
                k = options.index(self.dd_cand.value)
                if k != state.selected:
                    self.host.select(k)

    def _on_manual(self, ev: viser.GuiEvent[Any]) -> None:
        self.host.set_mode("pose", ev.client)

    def add_manual(self, guess: Pose, client: viser.ClientHandle | None) -> None:
        """Refine a clicked pose on the used scans, add it as a candidate and select it."""
        state = self.host.state
        try:
            job = state.search_job()  # the map, scans, mount and settings of one moment
            cand = refine_pose(job.prepared, job.scans, guess, job.settings, T_base_lidar=job.T_base_lidar)
        except LocalizerError as err:
            self.host.notify(client, "Pose not refined", str(err))
            return
        with state.lock:
            if not state.is_current(job):
                self.host.notify(client, "Pose not refined", "the map changed meanwhile: set the pose again")
                return
            state.add_candidate(cand)
            self.host.refresh_candidates()
