"""A top-level folder of the page whose title says what is set in it.

viser 1.1.1 opens or closes a folder only in the browser: ``expand_by_default`` is read
once, when the folder mounts in a page (``Folder.tsx``: ``useDisclosure(expand_by_default)``).
The app never closes a folder the user opened: building it again (the only way to close
it from Python) would also remove its upload button while the browser still tracks that
upload, and viser's "Uploading ..." notification then never finishes (issue 20). So a
folder starts open or closed (closed once what it sets is set, at page load) and stays as
the user leaves it; its label names what is set, so a closed folder still tells it.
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
