"""What a panel may use of the app that owns it: the `Host` interface, and widget helpers.

A panel never touches another panel's widgets; when its change concerns the rest of the
page (new candidates, a new selection, a new map) it calls the `Host`, which updates
every panel that shows it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any, Protocol, TypeVar

import viser

from localizer import Hypotheses, OccupancyMap

from ..messages import Color as Color
from ..messages import Message
from ..scene import MapLayout
from ..state import AppState
from ..worker import SearchWorker

if TYPE_CHECKING:
    from localizer.profile import MapProfile

    from .calibrate import CalibratePanel
    from .search import SearchPanel

F = TypeVar("F", bound=Callable[..., Any])

#: The page from top to bottom: what the task needs first comes first. Run and its
#: status, the candidates and Export stay in view after a search at 1366 x 768; the
#: inputs, once set, are closed folders below them.
ORDER = {"run": 0.0, "candidates": 1.0, "export": 2.0, "view": 2.2, "legend": 2.5, "map": 3.0, "scans": 4.0,
         "search": 5.0}


class Host(Protocol):
    """The app as its panels see it.

    Attributes
    ----------
    state : the page's state; take ``state.lock`` around a change and its drawing.
    worker : the one background search; calibrator : the one background calibration.
    scene : where the panels draw (through `app.scene`).
    layout : where the current map lies in the scene.
    """

    state: AppState
    worker: SearchWorker[Hypotheses]
    calibrator: SearchWorker[MapProfile]  # the one background calibration (`app.panels.calibrate`)
    search_panel: SearchPanel  # the tab's of the moment (a reconnected page gets a new one)

    @property
    def calibrate_panel(self) -> CalibratePanel:
        """The Map folder's calibration widgets of the moment."""
        ...

    @property
    def scene(self) -> viser.SceneApi:
        """The scene the panels draw in."""
        ...

    @property
    def layout(self) -> MapLayout:
        """Where the current map lies in the scene."""
        ...

    def notify(self, client: viser.ClientHandle | None, title: str, body: str, color: Color = "red") -> None:
        """Show a notification (plain text) to ``client``, or to every page when ``None``."""
        ...

    def tell(self, client: viser.ClientHandle | None, message: Message) -> None:
        """Notify ``message`` in plain words and keep its detail in the page's Details fold."""
        ...

    def set_map(self, grid: OccupancyMap) -> None:
        """Use another map everywhere; raises `MapError` (nothing changed) when unusable."""
        ...

    def set_mode(self, mode: str, client: viser.ClientHandle | None) -> None:
        """Start a click gesture in the map (`app.state.MODES`)."""
        ...

    def show_prompt(self) -> None:
        """Show the prompt of the gesture under way next to its button (none in select mode)."""
        ...

    def select(self, k: int | None) -> None:
        """Select candidate ``k`` and show it everywhere (marker, list, scan, export)."""
        ...

    def refresh_candidates(self) -> None:
        """Show the state's candidates and selection everywhere, after they changed."""
        ...

    def redraw_scan(self) -> None:
        """Draw the used scans at the selected candidate (after the scans or mount changed)."""
        ...

    def reset_camera(self, clients: Sequence[viser.ClientHandle] | None = None) -> None:
        """Top-down on the whole map, for ``clients`` (all, and new pages, when ``None``)."""
        ...

    def set_tilt(self, allow: bool) -> None:
        """Let the camera tilt (3D), or keep it top-down."""
        ...

    def on_map_drawn(self) -> None:
        """The map's images were drawn anew: let them take drags (`app.gestures`)."""
        ...

    def guard(self, fn: F) -> F:
        """``fn`` as a page callback: an exception becomes a one-line notification."""
        ...

    def use_only_first_scan(self, client: viser.ClientHandle | None) -> None:
        """Use the first scan of the last search alone (its stack moved) and search again."""
        ...

    def zoom_to_selected(self, clients: Sequence[viser.ClientHandle] | None = None) -> None:
        """Top-down on the selected candidate and its scan."""
        ...


def set_value(handle: Any, value: object) -> None:
    """``handle.value = value``.

    viser 1.1.1 defines the ``value`` setter apart from its getter, so mypy sees the
    property as read-only; this one helper keeps that out of every panel.
    """
    handle.value = value
