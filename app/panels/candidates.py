"""The **Candidates** folder: the verdict, the list and table, **Set pose** (a manual
guess, refined with `localizer.api.measure_at`) and the view buttons; and, below **Export**,
the **Legend** folder: the drawn scale and what the colours mean.

It draws the candidates with their labels laid out clear of each other and of the
markers (`app.layout.layout_labels`, at the zoom the page reports), the uncertainty at
an automatic scale that keeps every ellipse at least 8 px across (or at true size), the
selection and the scan at the selected candidate (or a preview at the map centre).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import viser

from localizer import LocalizerError, Pose, Settings, scan_endpoints_in_map
from localizer.api import beam_fit, measure_at
from localizer.geometry import transform_points

from .. import guard, layout, legend, verdicts
from .. import scene as draw
from ..messages import from_error, merged
from .host import ORDER, Host, set_value

NO_CANDIDATES = "No candidates yet: press **Run search**, or set a pose by hand."
ZOOM, WHOLE = "Zoom to selected", "Whole map"


def _fmt(v: float, digits: int = 3) -> str:
    return f"{v:.{digits}f}" if math.isfinite(v) else "-"


def default_m_per_px(lay: draw.MapLayout) -> float:
    """Metres per pixel of the whole-map view on a 1280 x 800 page (before a page reports)."""
    (_, _, h), _ = draw.top_down_camera(lay)
    return layout.metres_per_pixel(h, math.radians(75.0), 800)


class CandidatesPanel:
    """The candidates' widgets and their drawing in the scene."""

    def __init__(self, host: Host, gui: viser.GuiApi) -> None:
        self.host = host
        #: The uncertainty scale drawn now (1 = true size).
        self.scale = 1.0
        with gui.add_folder("Candidates", order=ORDER["candidates"]):
            self.md_warn = gui.add_markdown("", visible=False)
            self.fold_why = gui.add_folder("Why: the search's own figures", expand_by_default=False, visible=False)
            with self.fold_why:
                self.md_why = gui.add_markdown("")
            self.btn_first = gui.add_button("Use only the first scan", color="yellow", visible=False,
                                            hint="search again with the first scan used alone")
            self.dd_cand = gui.add_dropdown("Candidate", ("-",), visible=False,
                                            hint="keys 1-9, or click one in the map")
            self.md_table = gui.add_markdown(NO_CANDIDATES)
        # Below Export: a pose of one's own, the view and what the drawing means, so that Export
        # stays in view under the longest verdict at 1366 x 768.
        self.btn_manual = gui.add_button("Set pose (2 clicks)", order=ORDER["view"],
                                         hint="like RViz's 2D Pose Estimate, then refined")
        self.html_prompt = gui.add_html("", order=ORDER["view"] + 0.01, visible=False)
        self.bg_view = gui.add_button_group("View", (ZOOM, WHOLE), order=ORDER["view"] + 0.02,
                                            hint="key Z zooms to the selected candidate")
        self.fold_legend = gui.add_folder("Legend: colours and scale", order=ORDER["legend"], visible=False)
        with self.fold_legend:
            self.md_scale = gui.add_markdown("", visible=False)
            self.cb_true = gui.add_checkbox("True size", host.state.true_size, visible=False,
                                            hint="draw the ellipses and wedges at their real size")
            self.html_legend = gui.add_html(legend.candidates_legend(), visible=False)
        g = host.guard
        self.dd_cand.on_update(g(self._on_choice))
        self.btn_first.on_click(g(lambda ev: self.host.use_only_first_scan(ev.client)))
        self.cb_true.on_update(g(self._on_true_size))
        self.btn_manual.on_click(g(lambda ev: self.host.set_mode("pose", ev.client)))
        self.bg_view.on_click(g(self._on_view))

    # ------------------------------------------------------------------ showing
    def show_candidates(self) -> None:
        """Show the state's candidates: list, ambiguity warning, markers, table."""
        state = self.host.state
        with state.lock:
            labels = tuple(draw.candidate_label(k, c) for k, c in enumerate(state.candidates))
            self.dd_cand.options = labels or ("-",)
            has = bool(state.candidates)
            for handle in (self.dd_cand, self.md_scale, self.cb_true, self.html_legend, self.fold_legend):
                handle.visible = has
            verdict = state.verdict
            self.md_warn.content = "\n\n".join(verdict.lines()) if verdict is not None else ""
            self.md_warn.visible = verdict is not None
            why = verdict.reasons() if verdict is not None else []
            if verdict is not None and verdict.calibration:  # the map's calibration, in the closed fold
                why = [*why, verdict.calibration]
            self.md_why.content = "\n\n".join(guard.md(t) for t in why)
            self.fold_why.visible = bool(why)
            moved = verdict is not None and verdict.moved
            if moved and verdict is not None:
                self.btn_first.label = f"Use only scan {verdict.first_scan + 1}"
            self.btn_first.visible = moved
            self.draw_candidates()
            self._update_table()

    def show_selection(self) -> None:
        """Show the state's selection: list value, markers and labels, scan overlay, table."""
        state = self.host.state
        with state.lock:
            k = state.selected
            if k is not None and k < len(self.dd_cand.options):
                set_value(self.dd_cand, self.dd_cand.options[k])
            self.draw_candidates()
            self.draw_scan()
            self._update_table()

    def show_prompt(self, text: str) -> None:
        """The pose gesture's prompt under **Set pose** (hidden when ``text`` is empty)."""
        if text:
            self.html_prompt.content = legend.prompt(text)
        self.html_prompt.visible = bool(text)

    def draw_candidates(self) -> None:
        """Markers, laid-out labels and uncertainty of every candidate, at the drawn scale."""
        state = self.host.state
        with state.lock:
            cands, sel, lay = state.candidates, state.selected, self.host.layout
            mpp = state.m_per_px or default_m_per_px(lay)
            minors = [draw.ellipse_minor_diameter(c.covariance[:2, :2]) for c in cands if c.covariance is not None]
            self.scale = 1.0 if state.true_size else layout.auto_scale(minors, mpp)
            label_xy, leaders = self._layout(mpp) if cands else (None, None)
            draw.draw_candidates(self.host.scene, cands, sel, lay, self.scale, label_xy, leaders)
            how = ("true size" if state.true_size or self.scale == 1.0
                   else f"automatic: the smallest ≥ {layout.MIN_ELLIPSE_PX:.0f} px")
            self.md_scale.content = f"Uncertainty drawn **×{self.scale:g}** ({how})."

    def _layout(self, mpp: float) -> tuple[np.ndarray, np.ndarray]:
        """Label centres and leader lines [m], from a layout in screen pixels."""
        state = self.host.state
        cands, sel = state.candidates, state.selected
        discs, segs = draw.keep_out(cands, sel, self.host.layout, self.scale)
        px_discs = np.column_stack([discs[:, :2] / mpp, discs[:, 2] / mpp + 3.0])  # + line widths
        own = px_discs[: len(cands), 2].copy()
        if sel is not None:
            own[sel] = max(own[sel], px_discs[-1, 2])
        order = ([sel] if sel is not None else []) + [k for k in range(len(cands)) if k != sel]
        anchors = np.array([c.pose[:2] for c in cands]) / mpp
        sizes = np.array([layout.label_size_px(draw.candidate_label(k, c)) for k, c in enumerate(cands)])
        placed = layout.layout_labels(anchors[order], sizes[order], px_discs, segs / mpp, own[order])
        centres = np.empty_like(placed)
        centres[order] = placed
        leaders = []
        for k in range(len(cands)):
            d = centres[k] - anchors[k]
            if np.hypot(*d) > own[k] + 2.2 * sizes[k][1]:  # moved away: draw a thin line to it
                edge = centres[k] - d * min(1.0, float(np.min(sizes[k] / 2 / np.maximum(np.abs(d), 1e-9))))
                leaders.append([anchors[k] + d / np.hypot(*d) * own[k], edge])
        return centres * mpp, np.array(leaders, dtype=float).reshape(-1, 2, 2) * mpp

    def _settings(self) -> Settings:
        """The settings entered (the defaults while they are out of range)."""
        try:
            return self.host.state.settings()
        except LocalizerError:
            return Settings()

    def draw_scan(self) -> None:
        """The used scans at the selected candidate, coloured by fit, or a preview at the map centre."""
        state = self.host.state
        with state.lock:
            pts, colours, caption, counts, path = None, None, None, None, None
            scans, poses = state.overlay()
            if scans:
                try:
                    if state.selected is not None:
                        at = state.candidates[state.selected].pose
                        pts, classes = beam_fit(state.prepared, scans, at, self._settings(),
                                                T_base_lidar=state.mount, base_poses=poses)
                        colours, counts = verdicts.fit_colours(classes), verdicts.beam_counts(classes)
                    else:
                        cx, cy = self.host.layout.centre
                        at = (cx, cy, 0.0)
                        caption = ((cx, cy - 0.5 * self.host.layout.marker),
                                   "scan preview at the map centre: run the search to place it")
                        pts = scan_endpoints_in_map(scans, at, state.mount, poses)
                    if poses is not None:  # a drive: the path that led to the pose
                        path = transform_points(at, np.array([p[:2] for p in poses]))
                except LocalizerError:
                    pts = None
            draw.draw_scan(self.host.scene, pts, state.grid.resolution, caption, colours)
            draw.draw_drive_path(self.host.scene, path, self.host.layout.marker)
            self.html_legend.content = legend.candidates_legend(state.selected, counts, drive=path is not None)

    def _update_table(self) -> None:
        state = self.host.state
        if not state.candidates:
            self.md_table.content = NO_CANDIDATES
            return
        rule = self._settings().hypotheses
        profile = state.verdict.profile if state.verdict is not None else None  # as the CLI's table
        rows = ["| | x | y | yaw° | σx | σy | σyaw° | p | fit |", "|" + "---|" * 9]
        result = state.result  # a drive's #1: its fit as its verdict reads it
        words = [verdicts.fit_word(result.verdict_fit if k == 0 and result is not None else c, rule, profile)
                 for k, c in enumerate(state.candidates)]
        for k, (c, word) in enumerate(zip(state.candidates, words, strict=True)):
            sig = c.sigmas or (float("nan"),) * 3
            mark = f"**▶#{k + 1}**" if k == state.selected else f"#{k + 1}"
            p = "-" if word.startswith("✗") else _fmt(c.probability, 2)  # no "p 1.00" beside "✗ walls"
            rows.append(
                f"| {mark} | {_fmt(c.pose[0], 2)} | {_fmt(c.pose[1], 2)} | "
                f"{_fmt(math.degrees(c.pose[2]), 1)} | {_fmt(100 * sig[0], 1)} | {_fmt(100 * sig[1], 1)} | "
                f"{_fmt(math.degrees(sig[2]), 1)} | {p} | {word.replace(' ', '&nbsp;')} |"
            )
        doubted = any(w.startswith("✗") for w in words)
        p_meaning = "p: probability (- no fit); " if doubted else "p: probability; "
        self.md_table.content = ("\n".join(rows) + "\n\nx, y in m; σ in cm; " + p_meaning
                                 + verdicts.fit_legend(words))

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

    def _on_true_size(self, ev: viser.GuiEvent[Any]) -> None:
        with self.host.state.lock:
            self.host.state.true_size = bool(self.cb_true.value)
            self.draw_candidates()

    def _on_view(self, ev: viser.GuiEvent[Any]) -> None:
        clients = [ev.client] if ev.client is not None else None
        if self.bg_view.value == ZOOM:
            self.host.zoom_to_selected(clients)
        else:
            self.host.reset_camera(clients)

    def add_manual(self, guess: Pose, client: viser.ClientHandle | None) -> None:
        """Refine a clicked pose on the used scans; add it, or select the candidate it equals."""
        state = self.host.state
        try:
            job = state.search_job()  # the map, scans, mount and settings of one moment
            scans, poses = state.overlay()  # a drive: its scans where the search placed them
            profile = job.calibration.profile if job.calibration is not None else None
            # its fit and covariance as a search's: beams and walls crossed from the same points, κ as calibrated
            cand = measure_at(job.prepared, scans, guess, job.settings.with_profile(profile),
                              T_base_lidar=job.T_base_lidar, base_poses=poses)
        except LocalizerError as err:
            self.host.tell(client, from_error("Pose not refined", err))
            return
        with state.lock:
            if not state.is_current(job):
                self.host.notify(client, "Pose not refined", "The map changed meanwhile: set the pose again.")
                return
            rule = job.settings.hypotheses  # the library's one distinctness rule
            k, same = state.add_manual(cand, rule)
            self.host.refresh_candidates()
        if same:
            self.host.tell(client, merged(k, rule.nms_radius, rule.nms_yaw))
