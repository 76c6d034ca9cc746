"""Legends as small HTML snippets (for ``gui.add_html``): probability colours, heat map, scan.

Pure strings built from the colours `app.scene` draws with, so a legend cannot drift
from the drawing. The prompts of the click modes are here too: their ``<style>`` turns
the scene's cursor into a crosshair for as long as the prompt is on the page.
"""

from __future__ import annotations

import html

import cv2
import numpy as np

from . import scene, verdicts

_BOX = "margin:0 0.75em 0.4em 0.75em;font-size:0.8em;line-height:1.35;color:#444"
_BAR = "display:inline-block;width:7em;height:0.7em;vertical-align:middle;border-radius:2px;margin:0 0.3em"


def _rgb(c: tuple[int, int, int] | np.ndarray) -> str:
    r, g, b = (int(v) for v in c)
    return f"rgb({r},{g},{b})"


def _swatch(rgb: tuple[int, int, int], shape: str = "bar") -> str:
    if shape == "dot":
        return (f'<span style="display:inline-block;width:0.6em;height:0.6em;border-radius:50%;'
                f'background:{_rgb(rgb)};vertical-align:middle;margin:0 0.25em"></span>')
    if shape == "ring":
        return (f'<span style="display:inline-block;width:0.6em;height:0.6em;border-radius:50%;'
                f'border:2px solid {_rgb(rgb)};vertical-align:middle;margin:0 0.25em"></span>')
    return (f'<span style="display:inline-block;width:1.2em;height:0.35em;background:{_rgb(rgb)};'
            f'vertical-align:middle;margin:0 0.25em"></span>')


def probability_gradient() -> str:
    """CSS gradient of `scene.probability_rgb` from p = 1e-6 (left) to 1 (right)."""
    stops = [scene.probability_colour(t) for t in np.linspace(0.0, 1.0, 5)]
    return "linear-gradient(90deg," + ",".join(_rgb(c) for c in stops) + ")"


def distance_gradient() -> str:
    """CSS gradient of the distance-field heat map from 0 m (left) to `scene.EDT_CLIP_M`."""
    levels = np.linspace(0, 255, 6).astype(np.uint8).reshape(-1, 1)
    rgb = cv2.applyColorMap(levels, cv2.COLORMAP_INFERNO)[:, 0, ::-1]
    return "linear-gradient(90deg," + ",".join(_rgb(c) for c in rgb) + ")"


def candidates_legend(k: int | None = None, counts: tuple[int, int, int, int] | None = None,
                      drive: bool = False) -> str:
    """What the arrows' colours, the ring, the ellipses and the scan points' colours mean.

    The candidates' colours and the scan points' are two sets apart (`app.scene`,
    `app.verdicts`), each in its own ``data-colour-set`` span.

    With ``counts`` (beams per class, `app.verdicts.beam_counts`) of candidate ``k``
    (0-based), the scan entry counts the points drawn in each colour; with ``drive`` the
    path of the drive is named too.
    """
    path = f"{_swatch(scene.PATH_RGB)}the drive's path to the pose (a dot per scan)." if drive else ""
    inl, through, unexplained = ("",) * 3
    head = "Scan at the selected candidate:"
    if k is not None and counts is not None:
        head = f"Scan at #{k + 1}, {sum(counts)} points:"
        inl, through, unexplained = f"{counts[0]} ", f"{counts[1]} ", f"{counts[2] + counts[3]} "
    return (
        f'<div style="{_BOX}"><span data-colour-set="candidates">'
        f'Arrow colour = probability: 10⁻⁶<span style="{_BAR};background:{probability_gradient()}"></span>1;'
        f'{_swatch(scene.MANUAL_RGB)}set by hand;</span>{_swatch(scene.SELECTED_RGB, "ring")}selected; '
        "ellipse: 95 % of x, y; wedge: ±2σ of yaw.<br>"
        f'<span data-colour-set="scan">{head}{_swatch(verdicts.INLIER_RGB, "dot")}{inl}on a wall of the map,'
        f"{_swatch(verdicts.THROUGH_RGB, 'dot')}{through}through a wall,"
        f"{_swatch(verdicts.UNEXPLAINED_RGB, 'dot')}{unexplained}far from any wall.</span>{path}</div>"
    )


def distance_legend() -> str:
    """The heat map's metres."""
    return (
        f'<div style="{_BOX}">Distance to the nearest wall: 0 m'
        f'<span style="{_BAR};background:{distance_gradient()}"></span>{scene.EDT_CLIP_M:g} m or more</div>'
    )


def prompt(text: str) -> str:
    """A click-mode prompt: a highlighted line, and a crosshair cursor over the scene."""
    return (
        "<style>canvas{cursor:crosshair !important}</style>"
        '<div role="status" style="margin:0 0.75em 0.5em 0.75em;padding:0.35em 0.5em;'
        "background:#fff4d6;border-left:3px solid #f0a000;border-radius:3px;font-size:0.85em\">"
        f"{html.escape(text)}</div>"
    )
