"""A folder of the page that the app can collapse once what it sets is set.

viser 1.1.1 opens or closes a folder only in the browser: ``expand_by_default`` is read
once, when the folder mounts in a page (``Folder.tsx``: ``useDisclosure(expand_by_default)``),
and setting it later changes only pages loaded afterwards. So `Section.collapse` builds
the folder again, closed: its widgets are removed and made anew by the panel's
``build`` function, which reads their values from the state. The folder keeps its place
(a fixed ``order``) and its label says what is set, so a closed folder still tells it.
"""

from __future__ import annotations

from collections.abc import Callable

import viser


class Section:
    """One top-level folder: ``build()`` adds its widgets inside it.

    Parameters
    ----------
    gui : where the folder goes.
    order : its place on the page (smaller first); kept when it is built again.
    label : its title.
    build : adds the widgets (and their callbacks) inside the open folder context.
    expanded : whether it starts open.
    """

    def __init__(self, gui: viser.GuiApi, order: float, label: str, build: Callable[[], None],
                 expanded: bool = True) -> None:
        self.gui, self.order, self._label, self._build = gui, order, label, build
        self.folder: viser.GuiFolderHandle | None = None
        self.expanded = expanded
        self.builds = 0
        self.build(expanded)

    @property
    def label(self) -> str:
        """The folder's title."""
        return self._label

    @label.setter
    def label(self, text: str) -> None:
        self._label = text
        if self.folder is not None:
            self.folder.label = text

    def build(self, expanded: bool) -> None:
        """(Re)build the folder, open or closed, with fresh widgets."""
        if self.folder is not None:
            self.folder.remove()
        self.expanded = expanded
        self.folder = self.gui.add_folder(self._label, order=self.order, expand_by_default=expanded)
        with self.folder:
            self._build()
        self.builds += 1

    def collapse(self) -> None:
        """Close the folder on every page (by building it again, closed)."""
        self.build(False)
