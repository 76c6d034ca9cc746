"""The **Map** folder: the map's summary, the map uploads, the distance field, camera tilt,
and whether the map is calibrated, with "Calibrate from a log" (`app.panels.calibrate`).

A map comes as two uploads (a map_server YAML and its image) that may arrive in either
order and on two threads; `app.state.AppState.offer_map_yaml` and ``offer_map_image``
hand the pair to exactly one of them, which loads the map through the `Host`. Once a map
is loaded its title names it; the folder stays as the user left it (`app.panels.section`).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import viser

from localizer import LocalizerError, decode_image, map_from_bytes, parse_map_yaml

from .. import guard, layout, legend
from .. import scene as draw
from ..messages import Message, from_error
from .calibrate import CalibratePanel
from .host import ORDER, Host, set_value
from .section import Section


class MapPanel:
    """The map's widgets, and the map images in the scene."""

    def __init__(self, host: Host, gui: viser.GuiApi) -> None:
        self.host = host
        self.gui = gui
        self.layout = draw.map_layout(host.state.grid)
        #: The occupancy images drawn, by cells per texel (`app.mapview.pool_factor`); one is shown.
        self._occ_images: dict[int, viser.ImageHandle] = {}
        self._pool = 1
        self._edt_image: viser.ImageHandle | None = None
        self.section = Section(gui, ORDER["map"], self._label(), self._build, expanded=False)

    def _label(self) -> str:
        g = self.host.state.grid
        w, h = g.size_m
        return f"Map · {Path(g.source).name}, {w:.0f} × {h:.0f} m"

    def _build(self) -> None:
        gui = self.gui
        self.md_map = gui.add_markdown(self.summary())
        self.calibrate = CalibratePanel(self.host, gui)
        self.up_yaml = gui.add_upload_button("Upload map YAML", hint="map_server YAML; its 'image' name need not match")
        self.up_image = gui.add_upload_button("Upload map image", hint="PGM or PNG")
        self.cb_edt = gui.add_checkbox("Show distance field", self.host.state.show_distance,
                                       hint="EDT heat map: dark near walls, 2 m+ bright")
        self.html_edt = gui.add_html(legend.distance_legend(), visible=self.host.state.show_distance)
        self.cb_tilt = gui.add_checkbox("Allow camera tilt", self.host.state.allow_tilt,
                                        hint="off: the view stays top-down (drag pans, wheel zooms)")
        self.md_click = gui.add_markdown("Click the map to read map coordinates.")
        g = self.host.guard
        self.up_yaml.on_upload(g(self._on_map_yaml))
        self.up_image.on_upload(g(self._on_map_image))
        self.cb_edt.on_update(g(self._on_edt))
        self.cb_tilt.on_update(g(self._on_tilt))

    def summary(self) -> str:
        """The map's size, resolution and origin, in one line."""
        g = self.host.state.grid
        w, h = g.size_m
        ox, oy, oyaw = g.origin
        return (f"**{guard.md(Path(g.source).name)}**: {w:.1f} × {h:.1f} m, {g.resolution:g} m/cell, "
                f"origin [{ox:.3f}, {oy:.3f}, {oyaw:.3f}]. Grid: 1 m cells, 10 m lines.")

    def show_click(self, text: str) -> None:
        """Say where the last click landed."""
        self.md_click.content = text

    def show_map(self) -> None:
        """Draw the state's map, its summary and title, and look at it from above."""
        state = self.host.state
        with state.lock:
            g = state.grid
            self.host.scene.remove_by_name("/map")
            self.layout = draw.map_layout(g)
            self._pool = self._pool_at(state.m_per_px)
            self._occ_images = {self._pool: draw.add_map_image(self.host.scene, g, self._pool)}
            self._edt_image = None
            self.toggle_edt()
            self.host.on_map_drawn()
            self.md_map.content = self.summary()
            self.calibrate.show()
            self.section.label = self._label()
            self.host.reset_camera()

    def _pool_at(self, m_per_px: float | None) -> int:
        """Cells per texel for a view of ``m_per_px`` (the whole-map view before a page reports)."""
        g = self.host.state.grid
        if m_per_px is None:
            (_, _, h), _ = draw.top_down_camera(self.layout)
            m_per_px = layout.metres_per_pixel(h, math.radians(75.0), 800)
        return draw.pool_factor(m_per_px, g.resolution, max(g.shape))

    def show_zoom(self, m_per_px: float | None) -> None:
        """Show the occupancy image whose texels span a screen pixel at this zoom (walls stay drawn)."""
        state = self.host.state
        with state.lock:
            pool = self._pool_at(m_per_px)
            if pool == self._pool:
                return
            self._pool = pool
            if pool not in self._occ_images:
                self._occ_images[pool] = draw.add_occupancy_image(self.host.scene, state.grid, pool)
                self.host.on_map_drawn()
            self.toggle_edt()

    @property
    def drag_targets(self) -> list[viser.ImageHandle]:
        """The map images drawn now: what takes the left-drags (`app.gestures`)."""
        return [*self._occ_images.values(), *([self._edt_image] if self._edt_image is not None else [])]

    def toggle_edt(self) -> None:
        """Show the distance field or the occupancy image, as the state says."""
        state = self.host.state
        with state.lock:
            show = state.show_distance
            if show and self._edt_image is None:  # encoded on first use only
                self._edt_image = draw.add_distance_image(self.host.scene, state.grid, state.prepared.field)
                self.host.on_map_drawn()
            if self._edt_image is not None:
                self._edt_image.visible = show
            for pool, image in self._occ_images.items():
                image.visible = not show and pool == self._pool
            self.html_edt.visible = show
            if bool(self.cb_edt.value) != show:
                set_value(self.cb_edt, show)

    def _on_edt(self, ev: viser.GuiEvent[Any]) -> None:
        with self.host.state.lock:
            self.host.state.show_distance = bool(self.cb_edt.value)
            self.toggle_edt()

    def _on_tilt(self, ev: viser.GuiEvent[Any]) -> None:
        if ev.client is not None:
            self.host.set_tilt(bool(self.cb_tilt.value))

    # ------------------------------------------------------------------ uploads
    def _on_map_yaml(self, ev: viser.GuiEvent[Any]) -> None:
        self.upload_map_yaml(self.up_yaml.value.name, self.up_yaml.value.content, ev.client)

    def _on_map_image(self, ev: viser.GuiEvent[Any]) -> None:
        self.upload_map_image(self.up_image.value.name, self.up_image.value.content, ev.client)

    def upload_map_yaml(self, name: str, content: bytes, client: viser.ClientHandle | None) -> None:
        """Check an uploaded map YAML; load the map once its image is there too."""
        try:
            text = content.decode("utf-8")
        except UnicodeDecodeError:
            self.host.tell(client, Message("Map YAML rejected", "This file is not a map YAML.",
                                           f"{name}: not UTF-8 text"))
            return
        try:
            fields = parse_map_yaml(text, name)
        except LocalizerError as err:
            self.host.tell(client, from_error("Map YAML rejected", err))
            return
        pair = self.host.state.offer_map_yaml(name, text)
        if pair is None:
            self.host.notify(client, "Map YAML read", f"Now upload its image ({fields['image']}).", color="blue")
        else:
            self._combine_map(*pair, client)

    def upload_map_image(self, name: str, content: bytes, client: viser.ClientHandle | None) -> None:
        """Check an uploaded map image; load the map once its YAML is there too."""
        try:
            decode_image(content, name)
        except LocalizerError as err:
            self.host.tell(client, from_error("Map image rejected", err))
            return
        pair = self.host.state.offer_map_image(name, content)
        if pair is None:
            self.host.notify(client, "Map image read", "Now upload the map YAML.", color="blue")
        else:
            self._combine_map(*pair, client)

    def _combine_map(self, yaml_file: tuple[str, str], image_file: tuple[str, bytes],
                     client: viser.ClientHandle | None) -> None:
        (yname, text), (_, content) = yaml_file, image_file
        try:
            self.host.set_map(map_from_bytes(text, content, source=yname))
        except LocalizerError as err:
            self.host.tell(client, from_error("Map rejected", err))
            return
        g = self.host.state.grid
        self.host.notify(client, "Map loaded", f"{Path(g.source).name}: {g.size_m[0]:.1f} × {g.size_m[1]:.1f} m, "
                         f"{g.resolution:g} m/cell.", color="green")
