"""The globloc browser tool: load a map and scans, search, pick a pose, export it.

A thin viser shell over `localizer`: every widget callback validates its input through
the library, shows a library error as a notification and keeps the last good state.
Scene changes happen under one lock (`GloblocApp.lock`); the search runs in
`app.worker.SearchWorker`. At start a tiny search runs in the background
(`warm_up_kernels`), so the first **Run search** finds the Numba kernels loaded.

Run it with ``globloc serve [--map MAP.yaml] [--scan FILE ...]``.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import viser

from localizer import (
    LOSSES,
    METHODS,
    Candidate,
    DistanceField,
    Hypotheses,
    LaserScan,
    LocalizerError,
    ModelConfig,
    OccupancyMap,
    Pose,
    SearchCancelled,
    SearchConfig,
    build_field,
    decode_image,
    load_map,
    localize,
    map_from_bytes,
    parse_map_yaml,
    refine_pose,
    scan_endpoints_in_map,
)

# Not re-exported by `localizer` (not in its ``__all__``): import from their modules.
from localizer.export import (
    amcl_initial_pose_yaml,
    pose_with_covariance_yaml,
    ros2_pub_command,
    write_pose_yaml,
)
from localizer.readers import list_scan_topics_bytes, read_scans, read_scans_bytes

from . import scene as draw
from .worker import Progress, SearchWorker

#: Files with more scans than this start with only the first one selected (a moving robot).
MAX_DEFAULT_SCANS = 10
EXPORT_NAME = "initialpose.yaml"
_MODES = {"select": "click a candidate to select it", "box": "click two corners of the box",
          "pose": "click the robot position, then a point it faces"}


_log = logging.getLogger(__name__)


def _fmt(v: float, digits: int = 3) -> str:
    return f"{v:.{digits}f}" if math.isfinite(v) else "-"


#: Set once the background warm-up search has ended (successfully or not).
KERNELS_WARM = threading.Event()
#: Taken by the first `start_warm_up` call and never released: one warm-up per process.
_warm_up_started = threading.Lock()


def warm_up_kernels() -> None:
    """Run a tiny search so that Numba loads (or compiles) the search kernels now.

    The first `localize` in a process pays for loading the kernels from Numba's cache
    (about 1 s on 2 cores) or compiling them (10-20 s after the library changed).
    `start_warm_up` runs this in a background thread while the page loads. A failure
    is logged, never raised: the first real search then just pays that cost itself.
    """
    try:
        data = np.zeros((5, 5), np.int8)
        data[[0, -1], :] = 100
        data[:, [0, -1]] = 100
        grid = OccupancyMap(data, 0.1, (0.0, 0.0, 0.0), source="warm-up")
        n = 8
        scan = LaserScan(np.full(n, 0.15), -math.pi, 2.0 * math.pi / n, 0.01, 1.0,
                         source="warm-up")
        localize(grid, [scan])
    except Exception:  # a warm-up must never take the app down
        _log.warning("search warm-up failed; the first search will be slower", exc_info=True)
    finally:
        KERNELS_WARM.set()


def start_warm_up() -> None:
    """Start `warm_up_kernels` in a daemon thread, once per process."""
    if _warm_up_started.acquire(blocking=False):
        threading.Thread(target=warm_up_kernels, name="globloc-warm-up", daemon=True).start()


class GloblocApp:
    """The page's state and widgets for one viser server (shared by all its clients).

    Parameters
    ----------
    server : the viser server to build on.
    grid : the map shown at start.
    scans : scans shown at start (may be empty).
    out : when set, every export is also written there atomically.
    """

    def __init__(
        self,
        server: viser.ViserServer,
        grid: OccupancyMap,
        scans: Sequence[LaserScan] = (),
        out: Path | None = None,
        scan_name: str = "",
    ) -> None:
        self.server = server
        self.out = out
        self.lock = threading.RLock()
        self.worker: SearchWorker[Hypotheses] = SearchWorker()
        self.grid = grid
        self.field: DistanceField = build_field(grid)
        self.layout = draw.map_layout(grid)
        self.all_scans: list[LaserScan] = list(scans)
        self.scan_name = scan_name
        self.candidates: list[Candidate] = []
        self.hyps: Hypotheses | None = None
        self.selected: int | None = None
        self.region: tuple[float, float, float, float] | None = None
        self.mode = "select"
        self.first_click: tuple[float, float] | None = None
        self.last_click: tuple[float, float] | None = None
        self._generation = 0
        self._occ_image: viser.ImageHandle | None = None
        self._edt_image: viser.ImageHandle | None = None
        self._pending_yaml: tuple[str, str] | None = None
        self._pending_image: tuple[str, bytes] | None = None
        self._scan_upload: tuple[str, bytes] | None = None
        start_warm_up()
        server.gui.configure_theme(show_share_button=False, control_width="large")
        server.scene.configure_environment_map(None)
        server.scene.set_up_direction("+z")
        self._build_gui()
        self.server.scene.on_click()(self._on_scene_click)
        self.server.on_client_connect(self._on_connect)
        self._show_map()
        self._set_scans(self.all_scans, scan_name)

    # ------------------------------------------------------------------ widgets
    def _build_gui(self) -> None:
        gui = self.server.gui
        m, s = ModelConfig(), SearchConfig()
        with gui.add_folder("Map"):
            self.md_map = gui.add_markdown("")
            self.up_yaml = gui.add_upload_button(
                "Upload map YAML", hint="map_server YAML; its 'image' name need not match")
            self.up_image = gui.add_upload_button("Upload map image", hint="PGM or PNG")
            self.cb_edt = gui.add_checkbox(
                "Show distance field", False, hint="EDT heat map: dark near walls, 2 m+ bright")
            self.btn_view = gui.add_button("Top-down view")
            self.md_click = gui.add_markdown("Click the map to read map coordinates.")
        with gui.add_folder("Scans"):
            self.md_scans = gui.add_markdown("")
            self.up_scan = gui.add_upload_button(
                "Upload scans", hint="ros2 topic echo YAML, ROS 1/2 bag (.bag/.db3/.mcap), "
                "CARMEN log")
            self.dd_topic = gui.add_dropdown("Topic", ("-",), visible=False,
                                             hint="LaserScan topic of the bag")
            self.num_first = gui.add_number("First scan", 0, min=0, step=1,
                                            hint="index of the first scan used")
            self.num_last = gui.add_number("Last scan", 0, min=0, step=1,
                                           hint="index of the last scan used (inclusive)")
            self.num_lx = gui.add_number("Lidar x [m]", 0.0, step=0.01,
                                         hint="lidar mount in the base frame")
            self.num_ly = gui.add_number("Lidar y [m]", 0.0, step=0.01)
            self.num_lyaw = gui.add_number("Lidar yaw [°]", 0.0, step=0.1)
        with gui.add_folder("Search"):
            self.num_sr = gui.add_number("σ_r [m]", m.sigma_r, min=0.0, step=0.001,
                                         hint="range noise of the lidar")
            self.num_st = gui.add_number("σ_θ [rad]", m.sigma_theta, min=0.0, step=0.0005,
                                         hint="beam angle noise")
            self.num_sm = gui.add_number("σ_map [m]", m.sigma_map, min=0.0, step=0.005,
                                         hint="map uncertainty, about one cell")
            self.dd_loss = gui.add_dropdown("Loss", tuple(LOSSES), initial_value=m.loss,
                                            hint="truncated/mixture bound the cost of clutter")
            self.num_yaw = gui.add_number("Angular step [°]", round(math.degrees(s.yaw_step), 3),
                                          min=0.1, max=90.0, step=0.5,
                                          hint="grid: coarse heading step; also a manual refine's first step")
            self.num_xy = gui.add_number("Position step [m]", s.xy_step, min=0.01, step=0.05,
                                         hint="grid: coarse grid step; also a manual refine's first step")
            self.dd_method = gui.add_dropdown("Method", METHODS, initial_value=s.method,
                                              hint="bnb: exact branch and bound; grid: the seed's coarse grid")
            self.num_topk = gui.add_number("Top K", s.top_k, min=1, max=50, step=1,
                                           hint="hypotheses returned")
            self.dd_region = gui.add_dropdown("Region", ("Whole map", "Box"),
                                              hint="where the robot may be")
            self.btn_box = gui.add_button("Draw box (2 clicks)")
            self.btn_run = gui.add_button("Run search", color="green")
            self.btn_cancel = gui.add_button("Cancel", color="red", disabled=True)
            self.progress = gui.add_progress_bar(0.0)
            self.md_status = gui.add_markdown("Ready.")
        with gui.add_folder("Candidates"):
            self.md_warn = gui.add_markdown("", visible=False)
            self.dd_cand = gui.add_dropdown("Candidate", ("-",), hint="or click one in the map")
            self.md_table = gui.add_markdown("No candidates yet: run the search.")
            self.num_scale = gui.add_number(
                "Uncertainty drawn ×", 1.0, min=1.0, max=200.0, step=1.0,
                hint="magnifies the 95 % x-y ellipses and ±2σ yaw wedges (1 = true size)")
            self.btn_manual = gui.add_button("Set pose (2 clicks)",
                                             hint="like RViz's 2D Pose Estimate, then refined")
        with gui.add_folder("Export"):
            self.btn_export = gui.add_button("Export pose", color="blue",
                                             hint="download PoseWithCovarianceStamped YAML")
            self.md_export = gui.add_markdown("")

        self.up_yaml.on_upload(self._on_map_yaml)
        self.up_image.on_upload(self._on_map_image)
        self.cb_edt.on_update(lambda _: self._toggle_edt())
        self.btn_view.on_click(lambda ev: self._reset_camera([ev.client] if ev.client else None))
        self.up_scan.on_upload(self._on_scan_upload)
        self.dd_topic.on_update(self._on_topic)
        self.num_first.on_update(lambda ev: ev.client and self._on_scan_range())
        self.num_last.on_update(lambda ev: ev.client and self._on_scan_range())
        for handle in (self.num_lx, self.num_ly, self.num_lyaw):
            handle.on_update(lambda ev: ev.client and self._redraw_scan())
        self.dd_region.on_update(self._on_region_choice)
        self.btn_box.on_click(lambda ev: self._set_mode("box", ev.client))
        self.btn_manual.on_click(lambda ev: self._set_mode("pose", ev.client))
        self.btn_run.on_click(self._on_run)
        self.btn_cancel.on_click(lambda _: self.worker.cancel())
        self.dd_cand.on_update(self._on_candidate_choice)
        self.num_scale.on_update(lambda _: self._redraw_candidates())
        self.btn_export.on_click(self._on_export)

    # ------------------------------------------------------------------ helpers
    def _notify(self, client: viser.ClientHandle | None, title: str, body: str,
                color: str = "red") -> None:
        clients = [client] if client is not None else list(self.server.get_clients().values())
        for c in clients:
            c.add_notification(title, body, color=color, auto_close_seconds=8.0)  # type: ignore[arg-type]

    @property
    def lidar_mount(self) -> Pose:
        """``T_base_lidar`` from the three mount widgets."""
        return (float(self.num_lx.value), float(self.num_ly.value),
                math.radians(float(self.num_lyaw.value)))

    @property
    def used_scans(self) -> list[LaserScan]:
        """The scans in the chosen index range."""
        lo, hi = int(self.num_first.value), int(self.num_last.value)
        return self.all_scans[lo : hi + 1]

    def _reset_camera(self, clients: Sequence[viser.ClientHandle] | None = None) -> None:
        """Top-down on the whole map: the default for new pages, and now for ``clients``."""
        if clients is None:
            position, look_at = draw.top_down_camera(self.layout)
            cam = self.server.initial_camera
            cam.position, cam.look_at = position, look_at
            cam.far = max(1000.0, 4.0 * position[2])
        for c in clients if clients is not None else self.server.get_clients().values():
            cam = c.camera
            if cam.update_timestamp == 0.0:
                continue  # the page has not reported its size yet; _on_connect will fit it
            position, look_at = draw.top_down_camera(
                self.layout, cam.image_width, cam.image_height, fov=cam.fov)
            cam.position, cam.look_at = position, look_at

    def _on_connect(self, client: viser.ClientHandle) -> None:
        """Fit the map to the page once it reports its canvas size."""
        fitted = threading.Event()

        def fit(_: viser.CameraHandle) -> None:
            if not fitted.is_set():
                fitted.set()
                self._reset_camera([client])

        client.camera.on_update(fit)

    # ------------------------------------------------------------------ map
    def _show_map(self) -> None:
        g = self.grid
        with self.lock:
            self.server.scene.remove_by_name("/map")
            self.layout = draw.map_layout(g)
            self._occ_image = draw.add_map_image(self.server.scene, g)
            self._edt_image = None
            self._toggle_edt()
            w, h = g.size_m
            ox, oy, oyaw = g.origin
            self.md_map.content = (
                f"**{Path(g.source).name}**: {w:.1f} × {h:.1f} m, {g.resolution:g} m/cell, "
                f"origin [{ox:.3f}, {oy:.3f}, {oyaw:.3f}]. "
                "Grid: 1 m cells, 10 m lines."
            )
            self._reset_camera()

    def _toggle_edt(self) -> None:
        with self.lock:
            show = bool(self.cb_edt.value)
            if show and self._edt_image is None:
                self._edt_image = draw.add_distance_image(self.server.scene, self.grid, self.field)
            if self._edt_image is not None:
                self._edt_image.visible = show
            if self._occ_image is not None:
                self._occ_image.visible = not show

    def set_map(self, grid: OccupancyMap) -> None:
        """Replace the map; raises `MapError` (state unchanged) when it cannot be searched."""
        field = build_field(grid)
        with self.lock:
            # Under the lock, so a Run either snapshots the old map and is cancelled
            # here, or snapshots the new one (see `_on_run`).
            self.worker.cancel()
            self._generation += 1
            self.grid, self.field = grid, field
            self.region = None
            self.dd_region.value = "Whole map"
            self._set_candidates([], None)
            draw.draw_region(self.server.scene, None)
            self._show_map()

    def _on_map_yaml(self, ev: viser.GuiEvent) -> None:
        self.upload_map_yaml(self.up_yaml.value.name, self.up_yaml.value.content, ev.client)

    def _on_map_image(self, ev: viser.GuiEvent) -> None:
        self.upload_map_image(self.up_image.value.name, self.up_image.value.content, ev.client)

    def upload_map_yaml(self, name: str, content: bytes, client: viser.ClientHandle | None) -> None:
        """Check an uploaded map YAML; load the map once its image is there too."""
        try:
            text = content.decode("utf-8")
        except UnicodeDecodeError:
            self._notify(client, "Map YAML rejected", f"{name}: not UTF-8 text")
            return
        try:
            fields = parse_map_yaml(text, name)
        except LocalizerError as err:
            self._notify(client, "Map YAML rejected", str(err))
            return
        with self.lock:
            self._pending_yaml = (name, text)
            pair = self._take_pending_map()
        if pair is None:
            self._notify(client, "Map YAML read",
                         f"now upload its image ('{fields['image']}')", color="blue")
        else:
            self._combine_map(*pair, client)

    def upload_map_image(self, name: str, content: bytes, client: viser.ClientHandle | None) -> None:
        """Check an uploaded map image; load the map once its YAML is there too."""
        try:
            decode_image(content, name)
        except LocalizerError as err:
            self._notify(client, "Map image rejected", str(err))
            return
        with self.lock:
            self._pending_image = (name, content)
            pair = self._take_pending_map()
        if pair is None:
            self._notify(client, "Map image read", "now upload the map YAML", color="blue")
        else:
            self._combine_map(*pair, client)

    def _take_pending_map(self) -> tuple[tuple[str, str], tuple[str, bytes]] | None:
        """Both pending uploads, taken (cleared), or ``None`` while one is missing.

        Callers hold `lock` from storing their file to here: the two uploads arrive on
        two pool threads, and exactly one of them must take the pair.
        """
        if self._pending_yaml is None or self._pending_image is None:
            return None
        pair = (self._pending_yaml, self._pending_image)
        self._pending_yaml = self._pending_image = None
        return pair

    def _combine_map(self, yaml_file: tuple[str, str], image_file: tuple[str, bytes],
                     client: viser.ClientHandle | None) -> None:
        (yname, text), (_, content) = yaml_file, image_file
        try:
            self.set_map(map_from_bytes(text, content, source=yname))
        except LocalizerError as err:
            self._notify(client, "Map rejected", str(err))
            return
        self._notify(client, "Map loaded", self.md_map.content, color="green")

    # ------------------------------------------------------------------ scans
    def _set_scans(self, scans: list[LaserScan], name: str) -> None:
        with self.lock:
            self.all_scans, self.scan_name = scans, name
            n = len(scans)
            last = n - 1 if n <= MAX_DEFAULT_SCANS else 0
            for handle in (self.num_first, self.num_last):
                handle.max = max(n - 1, 0)
            self.num_first.value, self.num_last.value = 0, max(last, 0)
            mount = next((s.T_base_lidar for s in scans if s.T_base_lidar is not None), None)
            mx, my, myaw = mount or (0.0, 0.0, 0.0)
            self.num_lx.value, self.num_ly.value = round(mx, 4), round(my, 4)
            self.num_lyaw.value = round(math.degrees(myaw), 3)
            self._on_scan_range()

    def set_scan_range(self, first: int, last: int) -> None:
        """Use scans ``first..last`` (inclusive, clamped to what is loaded)."""
        with self.lock:
            self.num_first.value, self.num_last.value = int(first), int(last)
            self._on_scan_range()

    def _on_scan_range(self) -> None:
        with self.lock:
            n = len(self.all_scans)
            lo = int(np.clip(int(self.num_first.value), 0, max(n - 1, 0)))
            hi = int(np.clip(int(self.num_last.value), lo, max(n - 1, 0)))
            self.num_first.value, self.num_last.value = lo, hi
            if n == 0:
                self.md_scans.content = "No scans: upload a scan file."
            else:
                beams = sum(int(s.valid.sum()) for s in self.used_scans)
                self.md_scans.content = (f"**{self.scan_name}**: {n} scan(s); "
                                         f"using {lo}..{hi} ({beams} valid beams).")
            self._redraw_scan()

    def _on_scan_upload(self, ev: viser.GuiEvent) -> None:
        self.upload_scans(self.up_scan.value.name, self.up_scan.value.content, ev.client)

    def upload_scans(self, name: str, content: bytes, client: viser.ClientHandle | None) -> None:
        """Read an uploaded scan file (the bag's first LaserScan topic until one is picked)."""
        try:
            topics = list_scan_topics_bytes(name, content)
            scans = read_scans_bytes(name, content, topics[0] if topics else None)
        except LocalizerError as err:
            self._notify(client, "Scan file rejected", str(err))
            return
        with self.lock:
            self._scan_upload = (name, content)
            self.dd_topic.visible = bool(topics)
            if topics:
                self.dd_topic.options = tuple(topics)
                self.dd_topic.value = topics[0]
            self._set_scans(scans, f"{name} {topics[0]}" if topics else name)
        self._notify(client, "Scans loaded", self.md_scans.content, color="green")

    def _on_topic(self, ev: viser.GuiEvent) -> None:
        if ev.client is not None:
            self.choose_topic(str(self.dd_topic.value), ev.client)

    def choose_topic(self, topic: str, client: viser.ClientHandle | None) -> None:
        """Read the uploaded bag again, from ``topic``."""
        with self.lock:
            upload = self._scan_upload
        if upload is None:
            return
        name, content = upload
        try:
            scans = read_scans_bytes(name, content, topic)
        except LocalizerError as err:
            self._notify(client, "Topic not read", str(err))
            return
        self._set_scans(scans, f"{name} {topic}")

    # ------------------------------------------------------------------ clicks
    def _set_mode(self, mode: str, client: viser.ClientHandle | None) -> None:
        with self.lock:
            self.mode, self.first_click = mode, None
            draw.draw_click_marker(self.server.scene, None, self.layout)
            if mode == "pose" and not self.all_scans:
                self.mode = "select"
                self._notify(client, "No scans", "upload scans before setting a pose")
                return
            self.md_click.content = f"**{_MODES[mode].capitalize()}.**"

    def _on_region_choice(self, ev: viser.GuiEvent) -> None:
        if ev.client is None:
            return
        with self.lock:
            if self.dd_region.value == "Whole map":
                self.region = None
                draw.draw_region(self.server.scene, None)
            elif self.region is None:
                self._set_mode("box", ev.client)

    def _on_scene_click(self, ev: viser.SceneClickEvent) -> None:
        o, d = np.asarray(ev.ray_origin), np.asarray(ev.ray_direction)
        if abs(d[2]) < 1e-9:
            return
        t = -o[2] / d[2]
        x, y = float(o[0] + t * d[0]), float(o[1] + t * d[1])
        with self.lock:
            self.last_click = (x, y)
            text = f"Clicked x = {x:.3f} m, y = {y:.3f} m."
            if self.mode == "select":
                self.md_click.content = text
                self._select_near(x, y)
            elif self.first_click is None:
                self.first_click = (x, y)
                draw.draw_click_marker(self.server.scene, (x, y), self.layout)
                step = "second corner" if self.mode == "box" else "a point the robot faces"
                self.md_click.content = f"{text} **Now click {step}.**"
            else:
                (x0, y0), self.first_click = self.first_click, None
                mode, self.mode = self.mode, "select"
                draw.draw_click_marker(self.server.scene, None, self.layout)
                self.md_click.content = text
                if mode == "box":
                    self._set_region(x0, y0, x, y, ev.client)
                else:
                    self._manual_pose((x0, y0, math.atan2(y - y0, x - x0)), ev.client)

    def _set_region(self, x0: float, y0: float, x1: float, y1: float,
                    client: viser.ClientHandle | None) -> None:
        box = (min(x0, x1), min(y0, y1), max(x0, x1), max(y0, y1))
        if box[2] - box[0] <= 0 or box[3] - box[1] <= 0:
            self._notify(client, "Box ignored", "the two corners must differ in x and y")
            return
        self.region = box
        self.dd_region.value = "Box"
        draw.draw_region(self.server.scene, box)

    def _select_near(self, x: float, y: float) -> None:
        if not self.candidates:
            return
        xy = np.array([c.pose[:2] for c in self.candidates])
        dist = np.hypot(xy[:, 0] - x, xy[:, 1] - y)
        k = int(np.argmin(dist))
        if dist[k] <= 2.0 * self.layout.marker:
            self.select(k)

    def _manual_pose(self, guess: Pose, client: viser.ClientHandle | None) -> None:
        try:
            model, search = self._configs()
            cand = refine_pose(self.grid, self.used_scans, guess, model, search,
                               field=self.field, T_base_lidar=self.lidar_mount)
        except LocalizerError as err:
            self._notify(client, "Pose not refined", str(err))
            return
        self._set_candidates([*self.candidates, cand], self.hyps)
        self.select(len(self.candidates) - 1)

    # ------------------------------------------------------------------ search
    def _configs(self) -> tuple[ModelConfig, SearchConfig]:
        model = ModelConfig(sigma_r=float(self.num_sr.value), sigma_theta=float(self.num_st.value),
                            sigma_map=float(self.num_sm.value), loss=str(self.dd_loss.value))
        search = SearchConfig(method=str(self.dd_method.value), region=self.region,
                              xy_step=float(self.num_xy.value),
                              yaw_step=math.radians(float(self.num_yaw.value)),
                              top_k=int(self.num_topk.value))
        return model, search

    def _on_run(self, ev: viser.GuiEvent) -> None:
        client = ev.client
        with self.lock:  # one consistent snapshot: `set_map` writes these under the lock
            try:
                model, search = self._configs()
            except LocalizerError as err:
                notice = ("Settings rejected", str(err), "red")
            else:
                if not self.used_scans:
                    notice = ("No scans", "upload a scan file first", "red")
                elif self._start_search(client, model, search):
                    return
                else:
                    notice = ("Search running", "wait for it or press Cancel", "yellow")
        self._notify(client, *notice)

    def _start_search(self, client: viser.ClientHandle | None, model: ModelConfig,
                      search: SearchConfig) -> bool:
        """Start the search on the current map and scans; the caller holds `lock`."""
        grid, field, gen = self.grid, self.field, self._generation
        scans, mount = self.used_scans, self.lidar_mount

        def job(progress: Progress) -> Hypotheses:
            self.btn_run.disabled, self.btn_cancel.disabled = True, False
            while not KERNELS_WARM.wait(0.1):  # share the CPU with no half-done warm-up
                if not progress(0.0, "loading the search kernels"):
                    raise SearchCancelled("search cancelled")
            progress(0.0, "starting")
            return localize(grid, scans, model, search, field=field, T_base_lidar=mount,
                            progress=progress)

        def on_progress(fraction: float, stage: str) -> None:
            self.progress.value = float(np.clip(100.0 * fraction, 0.0, 100.0))
            self.md_status.content = f"Searching: {stage} ({fraction:.0%})"

        def on_done(hyps: Hypotheses) -> None:
            with self.lock:  # check and draw in one step: no new map in between
                self._search_ended()
                if gen != self._generation:
                    self.progress.value = 0.0
                    self.md_status.content = "The map changed during the search: run it again."
                    return
                self._set_candidates(list(hyps.candidates), hyps)
                self.select(0 if hyps.candidates else None)
                t = hyps.timing.get("total_s", float("nan"))
                self.md_status.content = f"Done in {t:.2f} s: {len(hyps.candidates)} candidates."
            if hyps.ambiguous:
                self._notify(client, "Ambiguous result", hyps.ambiguity_note, color="yellow")

        def on_error(message: str) -> None:
            self._search_ended()
            self.md_status.content = f"Search failed: {message}"
            self._notify(client, "Search failed", message)

        def on_cancelled() -> None:
            self._search_ended()
            self.progress.value = 0.0
            self.md_status.content = "Search cancelled."

        return self.worker.start(job, on_progress, on_done, on_error, on_cancelled)

    def _search_ended(self) -> None:
        self.btn_run.disabled, self.btn_cancel.disabled = False, True

    # ------------------------------------------------------------------ candidates
    def _set_candidates(self, candidates: list[Candidate], hyps: Hypotheses | None) -> None:
        with self.lock:
            self.candidates, self.hyps = candidates, hyps
            self.selected = None
            labels = tuple(draw.candidate_label(k, c) for k, c in enumerate(candidates))
            self.dd_cand.options = labels or ("-",)
            ambiguous = hyps is not None and hyps.ambiguous
            self.md_warn.content = f"**⚠ Ambiguous:** {hyps.ambiguity_note}" if ambiguous else ""
            self.md_warn.visible = ambiguous
            self._redraw_candidates()
            self._update_table()

    def _redraw_candidates(self) -> None:
        with self.lock:
            scale = max(float(self.num_scale.value), 1.0)
            draw.draw_candidates(self.server.scene, self.candidates, self.selected, self.layout,
                                 scale)

    def _update_table(self) -> None:
        if not self.candidates:
            self.md_table.content = "No candidates yet: run the search."
            return
        rows = ["| | x | y | yaw° | σx | σy | σyaw° | p | inl |", "|" + "---|" * 9]
        for k, c in enumerate(self.candidates):
            sig = c.sigmas or (float("nan"),) * 3
            mark = f"**▶#{k + 1}**" if k == self.selected else f"#{k + 1}"
            rows.append(
                f"| {mark} | {_fmt(c.pose[0], 2)} | {_fmt(c.pose[1], 2)} | "
                f"{_fmt(math.degrees(c.pose[2]), 1)} | {_fmt(sig[0])} | {_fmt(sig[1])} | "
                f"{_fmt(math.degrees(sig[2]), 2)} | {_fmt(c.probability, 3)} | "
                f"{_fmt(c.inlier_fraction, 2)} |"
            )
        self.md_table.content = "\n".join(rows) + "\n\nx, y, σ in m; p: probability; inl: inliers."

    def select(self, k: int | None) -> None:
        """Select candidate ``k`` (0-based): highlight, scan overlay, export text."""
        with self.lock:
            if k is not None and not 0 <= k < len(self.candidates):
                return
            self.selected = k
            if k is not None:
                self.dd_cand.value = self.dd_cand.options[k]
            draw.draw_selection(self.server.scene, self.candidates, k, self.layout)
            self._redraw_scan()
            self._update_table()
            self._update_export_text()

    def _on_candidate_choice(self, ev: viser.GuiEvent) -> None:
        if ev.client is None:  # set from Python: the selection is already made
            return
        with self.lock:
            options = self.dd_cand.options
            if self.candidates and self.dd_cand.value in options:
                k = options.index(self.dd_cand.value)
                if k != self.selected:
                    self.select(k)

    def _redraw_scan(self) -> None:
        with self.lock:
            pts = None
            if self.selected is not None and self.used_scans:
                try:
                    pose = self.candidates[self.selected].pose
                    pts = scan_endpoints_in_map(self.used_scans, pose, self.lidar_mount)
                except LocalizerError:
                    pts = None
            draw.draw_scan(self.server.scene, pts, self.grid.resolution)

    # ------------------------------------------------------------------ export
    def _export_yaml(self) -> tuple[int, Candidate, str]:
        """``(index, candidate, YAML)`` of the selected candidate; raises `LocalizerError`."""
        with self.lock:
            k = self.selected
            if k is None or not 0 <= k < len(self.candidates):
                raise LocalizerError("no candidate selected")
            cand = self.candidates[k]
            if cand.covariance is None:
                raise LocalizerError(f"candidate #{k + 1} has no covariance "
                                     f"({cand.covariance_note or 'Hessian not positive definite'})")
            return k, cand, pose_with_covariance_yaml(cand.pose, cand.covariance, self.grid.frame_id)

    def _update_export_text(self) -> None:
        try:
            k, cand, text = self._export_yaml()
        except LocalizerError as err:
            self.md_export.content = f"Nothing to export: {err}."
            return
        self.md_export.content = (
            f"Candidate #{k + 1}. Publish it once:\n\n"
            f"```bash\n{ros2_pub_command(text)}\n```\n\n"
            f"or start nav2 AMCL there (`nav2_params.yaml`):\n\n"
            f"```yaml\n{amcl_initial_pose_yaml(cand.pose)}```"
        )

    def _on_export(self, ev: viser.GuiEvent) -> None:
        with self.lock:
            try:
                _, _, text = self._export_yaml()
                if self.out is not None:
                    write_pose_yaml(self.out, text)
            except LocalizerError as err:
                self._notify(ev.client, "Export failed", str(err))
                return
            self._update_export_text()
        if ev.client is not None:
            ev.client.send_file_download(EXPORT_NAME, text.encode(), save_immediately=True)
        where = f" and saved to {self.out}" if self.out is not None else ""
        self._notify(ev.client, "Pose exported", f"{EXPORT_NAME} downloaded{where}", "green")


def start(
    map_path: Path,
    scans: Sequence[Path],
    topic: str | None = None,
    host: str = "127.0.0.1",
    port: int = 8080,
    out: Path | None = None,
) -> GloblocApp:
    """Load the inputs and start the server without blocking; raises `LocalizerError`."""
    grid = load_map(map_path)
    loaded = [s for path in scans for s in read_scans(path, topic=topic)]
    name = ", ".join(Path(p).name for p in scans)
    server = viser.ViserServer(host=host, port=port, verbose=False)
    try:
        return GloblocApp(server, grid, loaded, out=out, scan_name=name)
    except BaseException:
        server.stop()
        raise


def serve(
    map_path: Path,
    scans: list[Path],
    topic: str | None = None,
    host: str = "127.0.0.1",
    port: int = 8080,
    out: Path | None = None,
) -> None:
    """Run the browser tool until Ctrl-C; prints the URL with the port actually bound."""
    app = start(map_path, scans, topic, host, port, out)
    print(f"globloc: open http://{host}:{app.server.get_port()} (Ctrl-C to stop)", flush=True)
    try:
        while True:
            time.sleep(3600.0)
    finally:
        app.server.stop()


__all__ = ["KERNELS_WARM", "GloblocApp", "serve", "start", "start_warm_up", "warm_up_kernels"]
