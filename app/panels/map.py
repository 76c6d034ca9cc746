"""The **Map** panel: the map's summary, the map uploads, the distance field, the view.

A map comes as two uploads (a map_server YAML and its image) that may arrive in either
order and on two threads; `app.state.AppState.offer_map_yaml` and ``offer_map_image``
hand the pair to exactly one of them, which loads the map through the `Host`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import viser

from localizer import LocalizerError, decode_image, map_from_bytes, parse_map_yaml

from .. import scene as draw
from .host import Host


class MapPanel:
    """The map's widgets, and the map images in the scene."""

    def __init__(self, host: Host, gui: viser.GuiApi) -> None:
        self.host = host
        self.layout = draw.map_layout(host.state.grid)
        self._occ_image: viser.ImageHandle | None = None
        self._edt_image: viser.ImageHandle | None = None
        with gui.add_folder("Map"):
            self.md_map = gui.add_markdown("")
            self.up_yaml = gui.add_upload_button(
                "Upload map YAML", hint="map_server YAML; its 'image' name need not match")
            self.up_image = gui.add_upload_button("Upload map image", hint="PGM or PNG")
            self.cb_edt = gui.add_checkbox(
                "Show distance field", False, hint="EDT heat map: dark near walls, 2 m+ bright")
            self.btn_view = gui.add_button("Top-down view")
            self.md_click = gui.add_markdown("Click the map to read map coordinates.")
        self.up_yaml.on_upload(self._on_map_yaml)
        self.up_image.on_upload(self._on_map_image)
        self.cb_edt.on_update(lambda _: self.toggle_edt())
        self.btn_view.on_click(self._on_view)

    def show_click(self, text: str) -> None:
        """Say what the last click did, or what the next one does."""
        self.md_click.content = text

    def show_map(self) -> None:
        """Draw the state's map and its summary, and look at it from above."""
        state = self.host.state
        with state.lock:
            g = state.grid
            self.host.scene.remove_by_name("/map")
            self.layout = draw.map_layout(g)
            self._occ_image = draw.add_map_image(self.host.scene, g)
            self._edt_image = None
            self.toggle_edt()
            w, h = g.size_m
            ox, oy, oyaw = g.origin
            self.md_map.content = (
                f"**{Path(g.source).name}**: {w:.1f} × {h:.1f} m, {g.resolution:g} m/cell, "
                f"origin [{ox:.3f}, {oy:.3f}, {oyaw:.3f}]. "
                "Grid: 1 m cells, 10 m lines."
            )
            self.host.reset_camera()

    def toggle_edt(self) -> None:
        """Show the distance field or the occupancy image, as the checkbox says."""
        state = self.host.state
        with state.lock:
            show = bool(self.cb_edt.value)
            if show and self._edt_image is None:  # encoded on first use only
                self._edt_image = draw.add_distance_image(self.host.scene, state.grid, state.prepared.field)
            if self._edt_image is not None:
                self._edt_image.visible = show
            if self._occ_image is not None:
                self._occ_image.visible = not show

    def _on_view(self, ev: viser.GuiEvent[Any]) -> None:
        self.host.reset_camera([ev.client] if ev.client is not None else None)

    def _on_map_yaml(self, ev: viser.GuiEvent[Any]) -> None:
        self.upload_map_yaml(self.up_yaml.value.name, self.up_yaml.value.content, ev.client)

    def _on_map_image(self, ev: viser.GuiEvent[Any]) -> None:
        self.upload_map_image(self.up_image.value.name, self.up_image.value.content, ev.client)

    def upload_map_yaml(self, name: str, content: bytes, client: viser.ClientHandle | None) -> None:
        """Check an uploaded map YAML; load the map once its image is there too."""
        try:
            text = content.decode("utf-8")
        except UnicodeDecodeError:
            self.host.notify(client, "Map YAML rejected", f"{name}: not UTF-8 text")
            return
        try:
            fields = parse_map_yaml(text, name)
        except LocalizerError as err:
            self.host.notify(client, "Map YAML rejected", str(err))
            return
        pair = self.host.state.offer_map_yaml(name, text)
        if pair is None:
            self.host.notify(client, "Map YAML read", f"now upload its image ('{fields['image']}')", color="blue")
        else:
            self._combine_map(*pair, client)

    def upload_map_image(self, name: str, content: bytes, client: viser.ClientHandle | None) -> None:
        """Check an uploaded map image; load the map once its YAML is there too."""
        try:
            decode_image(content, name)
        except LocalizerError as err:
            self.host.notify(client, "Map image rejected", str(err))
            return
        pair = self.host.state.offer_map_image(name, content)
        if pair is None:
            self.host.notify(client, "Map image read", "now upload the map YAML", color="blue")
        else:
            self._combine_map(*pair, client)

    def _combine_map(self, yaml_file: tuple[str, str], image_file: tuple[str, bytes],
                     client: viser.ClientHandle | None) -> None:
        (yname, text), (_, content) = yaml_file, image_file
        try:
            self.host.set_map(map_from_bytes(text, content, source=yname))
        except LocalizerError as err:
            self.host.notify(client, "Map rejected", str(err))
            return
        self.host.notify(client, "Map loaded", self.md_map.content, color="green")
