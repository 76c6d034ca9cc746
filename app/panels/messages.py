"""The page's last message: a plain sentence, and the technical detail one click away.

Notifications (`Host.tell`) fade; this line stays under **Run search** until the next
success, with a closed **Details** fold that holds the library's own words (file, line,
value; the Hessian's eigenvalues).
"""

from __future__ import annotations

import viser

from .. import guard
from ..messages import Message
from .host import ORDER


class MessageArea:
    """One plain line and a closed Details fold, hidden while there is nothing to say."""

    def __init__(self, gui: viser.GuiApi) -> None:
        with gui.add_folder(None, order=ORDER["run"] + 0.5):
            self.md_text = gui.add_markdown("", visible=False)
            self.fold = gui.add_folder("Details", expand_by_default=False, visible=False)
            with self.fold:
                self.md_detail = gui.add_markdown("")
        self.message: Message | None = None

    def show(self, message: Message) -> None:
        """Keep ``message`` on the page (its detail folded away)."""
        self.message = message
        mark = {"red": "⚠", "yellow": "⚠", "green": "✓", "blue": "→"}[message.color]
        self.md_text.content = f"{mark} **{guard.md(message.title)}.** {guard.md(message.text)}"
        self.md_text.visible = True
        self.md_detail.content = guard.md_code(message.detail) if message.detail else ""
        self.fold.visible = bool(message.detail)

    def clear(self) -> None:
        """Nothing to say any more (after a success)."""
        self.message = None
        self.md_text.visible = self.fold.visible = False
