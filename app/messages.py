"""What the page tells the user: a plain sentence first, the technical detail one click away.

Pure functions, no viser. A `Message` has a short ``title`` and a plain ``text`` for the
notification, and the library's own words in ``detail``, which the page keeps in a
collapsed **Details** fold (`app.panels.messages`). Notifications are plain text: no
markdown goes into them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from localizer import Candidate, ConfigError, ExportError, LocalizerError, MapError, ScanError
from localizer.errors import format_error, one_line

Color = Literal["red", "yellow", "green", "blue"]

#: What each kind of library error means for the user, by what they were doing.
_PLAIN = (
    (MapError, "This map cannot be used."),
    (ScanError, "This scan file cannot be read."),
    (ConfigError, "A search setting is out of range."),
    (ExportError, "This pose cannot be exported."),
)


@dataclass(frozen=True)
class Message:
    """One thing to tell the user.

    Attributes
    ----------
    title : a few words (the notification's title).
    text : one or two plain sentences.
    detail : the technical text (the library's message), shown on request; may be empty.
    color : red for a refusal, yellow for a warning, green for done, blue for a next step.
    detail_in_notice : whether the notification also carries ``detail`` as a second line
        (file and settings errors, whose detail names the file, the line and the value);
        technical detail (a Hessian's eigenvalues) stays in the fold.
    """

    title: str
    text: str
    detail: str = ""
    color: Color = "red"
    detail_in_notice: bool = True

    @property
    def notice_body(self) -> str:
        """The notification's body, one line: the plain text, then the detail when it belongs there."""
        if self.detail and self.detail_in_notice:
            return one_line(f"{self.text} {self.detail}")
        return one_line(self.text)


def from_error(title: str, err: LocalizerError) -> Message:
    """A library error as the user hears it: what it means, then the library's words."""
    text = next((plain for kind, plain in _PLAIN if isinstance(err, kind)), "That did not work.")
    return Message(title, text, format_error(err), "red")


def no_covariance(k: int, candidate: Candidate) -> Message:
    """Why candidate ``k`` (0-based) cannot be exported: it is not pinned down."""
    note = candidate.covariance_note or "Hessian not positive definite"
    return Message(
        "No covariance to export",
        f"Candidate #{k + 1} is not pinned down: the scan fits about as well if the robot "
        "slides along a corridor or turns in place, so there is no covariance to export. "
        "Pick another candidate, or set the pose by hand.",
        f"candidate #{k + 1}: {note}",
        detail_in_notice=False,
    )


def merged(k: int, nms_radius: float, nms_yaw: float) -> Message:
    """A manual pose that is the same hypothesis as candidate ``k`` (0-based)."""
    return Message(
        f"Same as #{k + 1}",
        f"Your pose is within {nms_radius:g} m and {math.degrees(nms_yaw):.0f}° of candidate "
        f"#{k + 1}, so it is the same pose: #{k + 1} is selected.",
        color="blue",
    )


def plain_text(markdown: str) -> str:
    """Markdown emphasis and code marks removed, for a notification."""
    return markdown.replace("**", "").replace("`", "")
