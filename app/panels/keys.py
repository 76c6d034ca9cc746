"""Keyboard shortcuts: 1-9 select a candidate, Enter exports, Esc leaves a click mode, Z zooms.

viser 1.1.1 has no key events in Python, but it has command-palette commands with
hotkeys (``gui.add_command(label, hotkey=...)``), which the browser binds with Mantine's
``useHotkeys``: a key pressed while typing in a text or number field is left alone. The
commands also appear in viser's command palette.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import viser

from .host import Host


class Keys:
    """The page's hotkeys, each a viser command."""

    def __init__(self, host: Host, gui: viser.GuiApi, export: Callable[[viser.ClientHandle | None], None]) -> None:
        self.host = host
        self._gui = gui
        self.commands: list[viser.CommandHandle] = []
        for k in range(9):
            self._add(f"Select candidate #{k + 1}", str(k + 1), self._selector(k))
        self._add("Export pose", "enter", lambda ev: export(ev.client))
        self._add("Leave the click mode", "escape", lambda ev: self.host.set_mode("select", ev.client))
        self._add("Zoom to the selected candidate", "Z",
                  lambda ev: self.host.zoom_to_selected([ev.client] if ev.client is not None else None))

    def _add(self, label: str, key: Any, action: Callable[[Any], None]) -> None:
        handle = self._gui.add_command(label, hotkey=key)
        handle.on_trigger(self.host.guard(action))
        self.commands.append(handle)

    def _selector(self, k: int) -> Callable[[Any], None]:
        def select(_: Any) -> None:
            with self.host.state.lock:
                if k < len(self.host.state.candidates):
                    self.host.select(k)

        return select
