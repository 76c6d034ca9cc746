"""**Run search** at the top of the page, and the closed **Search settings** folder.

**Run search** takes one snapshot of the state under its lock (`AppState.search_job`),
so a map loaded meanwhile either cancels that search or comes after it; a result whose
map was replaced meanwhile is dropped. The `Host`'s worker runs one search at a time.
While the kernels still load (or compile, once after an install) the status says so,
with the time it usually takes (`app.warmup.waiting_text`).

The settings folder starts closed, holding the library's defaults: the region and top K
first, the model and grid settings in a closed **Advanced** fold.
"""

from __future__ import annotations

import dataclasses
import threading
import time
from typing import Any

import viser

from localizer import LOSSES, METHODS, Hypotheses, LocalizerError, SearchCancelled, localize

from .. import guard, legend, warmup
from .. import scene as draw
from ..messages import Message, from_error
from ..state import SearchInputs, SearchJob
from ..worker import Progress
from .host import ORDER, Host, set_value

#: The stage a search reports while it waits for the kernels.
WAITING = "waiting for the kernels"
#: The status line of an idle page whose search is ready to run.
READY = "Ready: press **Run search**."
#: The status line while the map is calibrated (`app.panels.calibrate`): Run search waits for it.
CALIBRATING = "Calibrating the map (Map folder): **Run search** is back once it ends."


def done_text(waited: float, searched: float, n: int) -> str:
    """The status after a search: what the user waited (click to result), and the search's own part.

    >>> done_text(23.4, 0.27, 5)
    'Done in 23.4 s (the search 0.27 s; the rest prepared the kernels, once): 5 candidates.'
    >>> done_text(0.31, 0.27, 5)
    'Done in 0.31 s: 5 candidates.'
    """
    if waited - searched > 1.0:
        return (f"Done in {waited:.1f} s (the search {searched:.2f} s; the rest prepared the kernels, once): "
                f"{n} candidates.")
    return f"Done in {waited:.2f} s: {n} candidates."


class SearchPanel:
    """The run controls and the search settings, and the search region in the scene."""

    def __init__(self, host: Host, gui: viser.GuiApi) -> None:
        self.host = host
        with gui.add_folder(None, order=ORDER["run"]):
            self.btn_run = gui.add_button("Run search", color="green", hint="search the whole map (or the box)")
            self.btn_cancel = gui.add_button("Cancel", color="red", visible=False)
            self.progress = gui.add_progress_bar(0.0, visible=False)
            self.md_status = gui.add_markdown(READY)
        i = host.state.inputs
        self.folder = gui.add_folder(self._label(), order=ORDER["search"], expand_by_default=False)
        with self.folder:
            self.dd_region = gui.add_dropdown("Region", ("Whole map", "Box"), hint="where the robot may be")
            self.btn_box = gui.add_button("Draw box (2 clicks)", hint="or drag the box in the map")
            self.html_prompt = gui.add_html("", visible=False)
            self.num_topk = gui.add_number("Top K", i.top_k, min=1, max=50, step=1, hint="hypotheses returned")
            with gui.add_folder("Advanced", expand_by_default=False):
                self.num_sr = gui.add_number("σ_r [m]", i.sigma_r, min=0.0, step=0.001,
                                             hint="range noise of the lidar")
                self.num_st = gui.add_number("σ_θ [rad]", i.sigma_theta, min=0.0, step=0.0005,
                                             hint="beam angle noise")
                self.num_sm = gui.add_number("σ_map [m]", i.sigma_map, min=0.0, step=0.005,
                                             hint="map uncertainty, about one cell")
                self.dd_loss = gui.add_dropdown("Loss", tuple(LOSSES), initial_value=i.loss,
                                                hint="truncated/mixture bound the cost of clutter")
                self.num_yaw = gui.add_number("Angular step [°]", i.yaw_step_deg, min=0.1, max=90.0, step=0.5,
                                              hint="grid: coarse heading step; also a manual refine's first step")
                self.num_xy = gui.add_number("Position step [m]", i.xy_step, min=0.01, step=0.05,
                                             hint="grid: coarse grid step; also a manual refine's first step")
                self.dd_method = gui.add_dropdown("Method", METHODS, initial_value=i.method,
                                                  hint="bnb: exact branch and bound; grid: the seed's coarse grid")
                gui.add_markdown("Defaults: the library's (`Settings()`).")
        g = host.guard
        for handle in (self.num_sr, self.num_st, self.num_sm, self.dd_loss, self.num_yaw,
                       self.num_xy, self.dd_method, self.num_topk):
            handle.on_update(g(lambda _: self._store_inputs()))
        self.dd_region.on_update(g(self._on_region_choice))
        self.btn_box.on_click(g(self._on_box))
        self.btn_run.on_click(g(self._on_run))
        self.btn_cancel.on_click(g(lambda _: self.host.worker.cancel()))
        if host.worker.running:  # a page that came back during its tab's search
            self.show_running()
            self.md_status.content = "Searching…"
        elif host.calibrator.running:
            self.show_calibrating(True)
        elif not warmup.KERNELS_WARM.is_set():
            self._announce_warm_up()

    def _announce_warm_up(self) -> None:
        """Say, before any click, that the kernels are still being prepared, and when it ends.

        A thread of this page updates the line every second until the warm-up ends (or a
        search starts, which then says it itself) and then says Ready.
        """
        def watch() -> None:
            while not warmup.KERNELS_WARM.wait(1.0):
                if self.host.worker.running or self._started:
                    return
                self.md_status.content = warmup.preparing_text(warmup.seconds_so_far())
            if not (self.host.worker.running or self._started):
                self.md_status.content = READY

        self.md_status.content = warmup.preparing_text(warmup.seconds_so_far())
        threading.Thread(target=self.host.guard(watch), name="globloc-warm-up-status", daemon=True).start()

    #: Whether this page started a search (its status line is then the search's).
    _started = False

    def _label(self) -> str:
        state = self.host.state
        changed = state.inputs != SearchInputs.defaults()
        where = "whole map" if state.region is None else "box"
        return f"Search settings · {where}, top {state.inputs.top_k}" + (", changed" if changed else "")

    def _store_inputs(self) -> None:
        """Copy the settings widgets into the state (checked when a search or refine uses them)."""
        self.host.state.set_inputs(SearchInputs(
            sigma_r=float(self.num_sr.value), sigma_theta=float(self.num_st.value),
            sigma_map=float(self.num_sm.value), loss=str(self.dd_loss.value),
            yaw_step_deg=float(self.num_yaw.value), xy_step=float(self.num_xy.value),
            method=str(self.dd_method.value), top_k=guard.bounded_int(self.num_topk.value, 1, 10**9, 5)))
        self.folder.label = self._label()

    # ------------------------------------------------------------------ region
    def show_region(self) -> None:
        """Show the state's region: the dropdown, the folder's title and the box in the scene."""
        state = self.host.state
        with state.lock:
            set_value(self.dd_region, "Whole map" if state.region is None else "Box")
            draw.draw_region(self.host.scene, state.region)
            self.folder.label = self._label()

    def show_prompt(self, text: str) -> None:
        """The box gesture's prompt under **Draw box** (hidden when ``text`` is empty)."""
        if text:
            self.html_prompt.content = legend.prompt(text)
        self.html_prompt.visible = bool(text)

    def _on_region_choice(self, ev: viser.GuiEvent[Any]) -> None:
        if ev.client is None:  # set from Python by `show_region`
            return
        state = self.host.state
        with state.lock:
            if self.dd_region.value == "Whole map":
                state.set_region(None)
                self.show_region()
            elif state.region is None:
                self.host.set_mode("box", ev.client)

    def _on_box(self, ev: viser.GuiEvent[Any]) -> None:
        self.host.set_mode("box", ev.client)

    # ------------------------------------------------------------------ run
    def _on_run(self, ev: viser.GuiEvent[Any]) -> None:
        self.run(ev.client)

    def run(self, client: viser.ClientHandle | None) -> None:
        """What **Run search** does: start a search unless one runs or the inputs are bad."""
        message: Message
        with self.host.state.lock:  # one consistent snapshot: `Host.set_map` changes it under the lock
            self._store_inputs()
            try:
                job = self.host.state.search_job()
            except LocalizerError as err:
                message = from_error("Settings rejected", err)
            else:
                if not job.scans:
                    message = Message("No scans", "Upload a scan file first (Scans, below).")
                elif self.host.calibrator.running:  # the search would not use the profile being learned
                    message = Message("Calibrating", "Run the search once the map's calibration has ended.",
                                      color="yellow")
                elif self._start(job, client):
                    return
                else:
                    message = Message("Search running", "Wait for it or press Cancel.", color="yellow")
        self.host.tell(client, message)

    def _start(self, job: SearchJob, client: viser.ClientHandle | None) -> bool:
        """Start the search of ``job`` in the worker; returns whether it started.

        The callbacks draw on the tab's search panel of the moment (`Host.search_panel`):
        a page that reconnects during the search gets new panels, and the result.
        """
        host = self.host
        clicked = time.monotonic()  # "Done in" counts what the user waited, kernels included
        self._started = True

        def work(progress: Progress) -> Hypotheses:
            host.search_panel.show_running()
            while not warmup.KERNELS_WARM.wait(0.25):  # share the CPU with no half-done warm-up
                if not progress(0.0, WAITING):
                    raise SearchCancelled("search cancelled")
            progress(0.0, "starting")
            calibration = job.calibration
            hyps = localize(job.prepared, job.scans, job.settings, T_base_lidar=job.T_base_lidar, progress=progress,
                            profile="auto" if calibration is None else calibration.profile)
            # judged by the calibration the Map folder shows, and said as it says it
            same = calibration is not None and hyps.calibration is not None and \
                hyps.calibration.profile is calibration.profile
            return dataclasses.replace(hyps, calibration=calibration) if same else hyps

        def on_done(hyps: Hypotheses) -> None:
            state = host.state
            with state.lock:  # check and draw in one step: no new map in between
                if not state.is_current(job):
                    host.search_panel.show_ended("The map changed during the search: run it again.", 0.0)
                    return
                state.set_result(hyps, job.first)
                host.refresh_candidates()
                host.search_panel.show_ended(done_text(time.monotonic() - clicked, hyps.timing.get("total_s", 0.0),
                                                       len(hyps.candidates)))
                verdict = state.verdict
            if verdict is not None and verdict.title():
                host.notify(None, verdict.title(), verdict.lines()[0], color="yellow")

        def on_error(message: str) -> None:  # the reason in the main line, as the CLI prints it
            host.search_panel.show_ended(f"⚠ **Search failed:** {guard.md(message)}.")
            host.notify(None, "Search failed", f"{message[:1].upper()}{message[1:]}. The page keeps what it had.")

        def on_cancelled() -> None:
            host.search_panel.show_ended("Search cancelled.", 0.0)

        g = host.guard
        return host.worker.start(work, g(lambda f, stage: host.search_panel.show_progress(f, stage)), g(on_done),
                                 g(on_error), g(on_cancelled))

    # ------------------------------------------------------------------ the run's look
    def show_running(self) -> None:
        """Run disabled, Cancel and the progress bar shown."""
        self.btn_run.disabled, self.btn_cancel.visible = True, True
        self.progress.visible = True

    def show_progress(self, fraction: float, stage: str) -> None:
        """The progress bar and the status line of the running search."""
        waiting = stage == WAITING
        self.progress.animated = waiting
        set_value(self.progress, 100.0 if waiting else guard.bounded(100.0 * fraction, 0.0, 100.0, 0.0))
        self.md_status.content = (warmup.waiting_text(warmup.seconds_so_far()) if waiting
                                  else f"Searching: {stage} ({guard.bounded(fraction, 0.0, 1.0, 0.0):.0%})")

    def show_calibrating(self, on: bool) -> None:
        """Run disabled while the map is calibrated, with the status saying so; as it was after."""
        self.btn_run.disabled = on
        if on:
            self._before_calibrating = self.md_status.content
            self.md_status.content = CALIBRATING
        elif self.md_status.content == CALIBRATING:
            self.md_status.content = self._before_calibrating

    _before_calibrating = READY

    def show_ended(self, status: str, progress: float | None = None) -> None:
        """Run enabled again, ``status`` said; the bar set to ``progress`` when given."""
        self.btn_run.disabled, self.btn_cancel.visible = False, False
        self.progress.animated = False
        if progress is not None:
            set_value(self.progress, progress)
        self.md_status.content = status
