"""Drawing over the map: candidate markers, ellipses, labels, the scan, the region, gestures.

Everything here turns library results into pictures; nothing computes a pose. Scene
names are fixed, so drawing a name again replaces the old node. Callers hold the app's
state lock while they draw (see `app.server`). The map itself is `app.mapview`; its names
are re-exported here for the callers that draw both.
"""

from __future__ import annotations

import math

import numpy as np
import viser

from localizer import Candidate

from .mapview import EDT_CLIP_M as EDT_CLIP_M
from .mapview import PANEL_PX as PANEL_PX
from .mapview import MapLayout as MapLayout
from .mapview import add_distance_image as add_distance_image
from .mapview import add_map_image as add_map_image
from .mapview import add_occupancy_image as add_occupancy_image
from .mapview import distance_rgb as distance_rgb
from .mapview import fit_bounds as fit_bounds
from .mapview import ground_point as ground_point
from .mapview import map_layout as map_layout
from .mapview import occupancy_rgb as occupancy_rgb
from .mapview import pool_factor as pool_factor
from .mapview import top_down_camera as top_down_camera
from .verdicts import INLIER_RGB

#: chi² quantile with 2 degrees of freedom at 95 %: the x-y ellipse holds 95 % of the mass.
CHI2_2DOF_95 = 5.991

SELECTED_RGB = (255, 200, 0)
MANUAL_RGB = (0, 150, 0)
#: The scan's colour: its preview, and its points that lie on a wall at the selected candidate.
SCAN_RGB = INLIER_RGB
REGION_RGB = (0, 170, 0)
#: The path of a drive (its scans' base positions) drawn up to the pose.
PATH_RGB = (0, 110, 90)
LEADER_RGB = (90, 90, 90)
#: The selection ring's radius and the selected arrow's length, in marker lengths.
RING_MARKERS = 0.55
SELECTED_ARROW_MARKERS = 1.3


def probability_colour(t: float) -> tuple[int, int, int]:
    """The colour at ``t`` in [0, 1] of the probability scale: pale violet (p = 1e-6 or less) to deep violet (1).

    One hue, dark for likely: a set apart from the scan points' colours (`app.verdicts`),
    read by lightness alone under any colour vision (issue 20).
    """
    low, high = np.array([225, 200, 255]), np.array([80, 0, 170])
    r, g, b = (low + float(np.clip(t, 0.0, 1.0)) * (high - low)).round().astype(int)
    return (int(r), int(g), int(b))


def probability_rgb(candidate: Candidate) -> tuple[int, int, int]:
    """Pale for unlikely, deep violet for likely (log scale over 6 decades); green for manual."""
    p = candidate.probability
    if not math.isfinite(p):
        return MANUAL_RGB
    return probability_colour(1.0 + math.log10(max(p, 1e-12)) / 6.0)


def ellipse_xy(centre: tuple[float, float], cov_xy: np.ndarray, n: int = 48) -> np.ndarray:
    """``(n, 2)`` points of the 95 % ellipse ``d^T Σ^-1 d = 5.991`` around ``centre``."""
    vals, vecs = np.linalg.eigh(0.5 * (cov_xy + cov_xy.T))
    radii = np.sqrt(np.clip(vals, 0.0, None) * CHI2_2DOF_95)
    t = np.linspace(0.0, 2.0 * math.pi, n, endpoint=False)
    unit = np.stack([np.cos(t) * radii[0], np.sin(t) * radii[1]], axis=1)
    points: np.ndarray = unit @ vecs.T + np.asarray(centre)
    return points


def ellipse_minor_diameter(cov_xy: np.ndarray) -> float:
    """The 95 % ellipse's shortest diameter [m] (0 for a degenerate covariance)."""
    vals = np.linalg.eigvalsh(0.5 * (cov_xy + cov_xy.T))
    return float(2.0 * math.sqrt(max(float(vals[0]), 0.0) * CHI2_2DOF_95))


def _loop(points_xy: np.ndarray, z: float) -> np.ndarray:
    p = np.column_stack([points_xy, np.full(len(points_xy), z)])
    return np.stack([p, np.roll(p, -1, axis=0)], axis=1)


def _path(points_xy: np.ndarray, z: float) -> np.ndarray:
    p = np.column_stack([points_xy, np.full(len(points_xy), z)])
    return np.stack([p[:-1], p[1:]], axis=1)


def yaw_wedge(pose: tuple[float, float, float], sigma_yaw: float, length: float) -> np.ndarray:
    """Segments of the ±2σ heading wedge: two edges and the arc between them."""
    x, y, yaw = pose
    half = min(2.0 * sigma_yaw, math.pi)
    t = np.linspace(yaw - half, yaw + half, 13)
    arc = np.column_stack([x + length * np.cos(t), y + length * np.sin(t)])
    outline = np.vstack([[x, y], arc, [x, y]])
    return _path(outline, 0.01)


def candidate_label(k: int, candidate: Candidate) -> str:
    """``#k``, with a marker for manual candidates."""
    return f"#{k + 1}" + (" (manual)" if candidate.source == "manual" else "")


def keep_out(
    candidates: list[Candidate], selected: int | None, lay: MapLayout, scale: float = 1.0
) -> tuple[np.ndarray, np.ndarray]:
    """What `draw_candidates` draws, as shapes a label must not cover (metres).

    Returns ``(discs, segments)``: one ``(x, y, r)`` disc per candidate (its arrow's
    tail and its drawn ellipse), the selection ring, and each arrow as a segment.
    """
    L = lay.marker
    discs, segs = [], []
    for c in candidates:
        x, y, yaw = c.pose
        r = 0.15 * L
        if c.covariance is not None:
            vals = np.linalg.eigvalsh(0.5 * (c.covariance[:2, :2] + c.covariance[:2, :2].T))
            r = max(r, scale * math.sqrt(max(float(vals[-1]), 0.0) * CHI2_2DOF_95))
        discs.append((x, y, r))
        segs.append(((x, y), (x + L * math.cos(yaw), y + L * math.sin(yaw))))
    if selected is not None and 0 <= selected < len(candidates):
        x, y, yaw = candidates[selected].pose
        discs.append((x, y, RING_MARKERS * L))
        tip = SELECTED_ARROW_MARKERS * L
        segs.append(((x, y), (x + tip * math.cos(yaw), y + tip * math.sin(yaw))))
    return np.array(discs, dtype=float).reshape(-1, 3), np.array(segs, dtype=float).reshape(-1, 2, 2)


def draw_candidates(
    scene: viser.SceneApi,
    candidates: list[Candidate],
    selected: int | None,
    lay: MapLayout,
    scale: float = 1.0,
    label_xy: np.ndarray | None = None,
    leaders: np.ndarray | None = None,
) -> None:
    """Arrows coloured by probability, labels, 95 % ellipses and ±2σ yaw wedges.

    ``scale`` magnifies the ellipses and wedges (1 = true size), as RViz's covariance
    scale does: a good fit is often a few centimetres across. ``label_xy`` (n, 2) are
    the label centres laid out by `app.layout.layout_labels` (next to each candidate when
    ``None``), ``leaders`` (m, 2, 2) thin lines from a candidate to a label moved away.
    """
    scene.remove_by_name("/cands")
    if not candidates:
        return
    L = lay.marker
    starts = np.array([[c.pose[0], c.pose[1], 0.02] for c in candidates])
    yaw = np.array([c.pose[2] for c in candidates])
    ends = starts + L * np.column_stack([np.cos(yaw), np.sin(yaw), np.zeros_like(yaw)])
    colors = np.array([probability_rgb(c) for c in candidates], dtype=np.uint8)
    scene.add_arrows(
        "/cands/arrows", np.stack([starts, ends], axis=1), colors,
        shaft_radius=0.04 * L, head_radius=0.12 * L, head_length=0.3 * L,
    )
    segs, seg_colors = [], []
    for c, rgb in zip(candidates, colors, strict=True):
        if c.covariance is None:
            continue
        cov_xy = c.covariance[:2, :2] * scale**2
        parts = [_loop(ellipse_xy(c.pose[:2], cov_xy), 0.015)]
        sig = c.sigmas
        if sig is not None:
            parts.append(yaw_wedge(c.pose, scale * sig[2], 0.8 * L))
        block = np.concatenate(parts)
        segs.append(block)
        seg_colors.append(np.broadcast_to(rgb, (len(block), 2, 3)))
    if segs:
        scene.add_line_segments(
            "/cands/uncertainty", np.concatenate(segs), np.concatenate(seg_colors).astype(np.uint8),
            thickness=2.0, thickness_units="screen",
        )
    if leaders is not None and len(leaders):
        lines = np.concatenate([np.asarray(leaders, float), np.full((len(leaders), 2, 1), 0.04)], axis=2)
        scene.add_line_segments("/cands/leaders", lines, LEADER_RGB, thickness=1.0, thickness_units="screen")
    for k, c in enumerate(candidates):
        if label_xy is None:
            at, anchor = (c.pose[0], c.pose[1], 0.05), "bottom-left"
        else:
            at, anchor = (float(label_xy[k][0]), float(label_xy[k][1]), 0.05), "center-center"
        scene.add_label(f"/cands/labels/{k}", candidate_label(k, c), position=at, anchor=anchor,  # type: ignore[arg-type]
                        font_screen_scale=1.1)
    draw_selection(scene, candidates, selected, lay)


def draw_selection(
    scene: viser.SceneApi, candidates: list[Candidate], selected: int | None, lay: MapLayout
) -> None:
    """A ring and a yellow arrow on the selected candidate (nothing when ``None``)."""
    if selected is None or not 0 <= selected < len(candidates):
        scene.remove_by_name("/cands/selected_ring")
        scene.remove_by_name("/cands/selected_arrow")
        return
    x, y, yaw = candidates[selected].pose
    L = lay.marker
    t = np.linspace(0.0, 2.0 * math.pi, 48, endpoint=False)
    ring = np.column_stack([x + RING_MARKERS * L * np.cos(t), y + RING_MARKERS * L * np.sin(t)])
    scene.add_line_segments(
        "/cands/selected_ring", _loop(ring, 0.03), SELECTED_RGB, thickness=4.0,
        thickness_units="screen",
    )
    tip = SELECTED_ARROW_MARKERS * L
    scene.add_arrows(
        "/cands/selected_arrow",
        np.array([[[x, y, 0.04], (x + tip * math.cos(yaw), y + tip * math.sin(yaw), 0.04)]]),
        SELECTED_RGB, shaft_radius=0.05 * L, head_radius=0.15 * L, head_length=0.35 * L,
    )


def draw_scan(
    scene: viser.SceneApi,
    points_xy: np.ndarray | None,
    resolution: float,
    caption: tuple[tuple[float, float], str] | None = None,
    colours: np.ndarray | None = None,
) -> None:
    """Scan endpoints over the map (``None`` removes them), with an optional caption.

    ``caption`` is ``((x, y), text)``: the preview before a search says where it is drawn.
    ``colours`` (N, 3) uint8 colour each point (by fit, `app.verdicts.fit_colours`);
    without them every point has the scan colour.
    """
    scene.remove_by_name("/scan")
    if points_xy is None or len(points_xy) == 0:
        return
    pts = np.column_stack([points_xy, np.full(len(points_xy), 0.03)]).astype(np.float32)
    rgb: np.ndarray | tuple[int, int, int] = SCAN_RGB if colours is None else np.asarray(colours, np.uint8)
    scene.add_point_cloud(
        "/scan/points", pts, rgb, point_size=max(2.0 * resolution, 0.04), point_shape="circle",
        precision="float32",
    )
    if caption is not None:
        (cx, cy), text = caption
        scene.add_label("/scan/caption", text, position=(cx, cy, 0.06), anchor="top-center",
                        font_screen_scale=1.0)


def draw_drive_path(scene: viser.SceneApi, path_xy: np.ndarray | None, marker: float) -> None:
    """The path of a drive (its scans' base positions, the last at the pose), or nothing."""
    scene.remove_by_name("/drive")
    if path_xy is None or len(path_xy) < 2:
        return
    pts = np.column_stack([path_xy, np.full(len(path_xy), 0.04)])
    scene.add_line_segments("/drive/path", np.stack([pts[:-1], pts[1:]], axis=1).astype(np.float32), PATH_RGB,
                            thickness=3.0, thickness_units="screen")
    scene.add_point_cloud("/drive/stops", pts.astype(np.float32), PATH_RGB, point_size=0.1 * marker,
                          point_shape="circle", precision="float32")


def draw_region(
    scene: viser.SceneApi, region: tuple[float, float, float, float] | None, name: str = "/region"
) -> None:
    """The search box outline (``None`` removes it); ``name`` draws a preview instead."""
    if region is None:
        scene.remove_by_name(name)
        return
    x0, y0, x1, y1 = region
    box = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
    scene.add_line_segments(
        name, _loop(box, 0.02), REGION_RGB, thickness=3.0, thickness_units="screen"
    )


def draw_click_marker(
    scene: viser.SceneApi, xy: tuple[float, float] | None, lay: MapLayout, hint: str = ""
) -> None:
    """A cross where a two-click gesture started, with ``hint`` beside it (``None`` removes it)."""
    scene.remove_by_name("/click")
    if xy is None:
        return
    x, y = xy
    r = 0.3 * lay.marker
    segs = np.array([[[x - r, y, 0.03], [x + r, y, 0.03]], [[x, y - r, 0.03], [x, y + r, 0.03]]])
    scene.add_line_segments("/click/cross", segs, MANUAL_RGB, thickness=3.0, thickness_units="screen")
    if hint:
        scene.add_label("/click/hint", hint, position=(x + r, y + r, 0.06), anchor="bottom-left",
                        font_screen_scale=1.0)


def draw_pose_preview(
    scene: viser.SceneApi, start: tuple[float, float] | None, end: tuple[float, float], lay: MapLayout
) -> None:
    """The arrow of a pose being dragged, from its position toward ``end`` (``None`` removes it)."""
    if start is None:
        scene.remove_by_name("/click/preview")
        return
    (x, y), (u, v) = start, end
    yaw = math.atan2(v - y, u - x)
    tip = (x + SELECTED_ARROW_MARKERS * lay.marker * math.cos(yaw),
           y + SELECTED_ARROW_MARKERS * lay.marker * math.sin(yaw), 0.05)
    scene.add_arrows("/click/preview", np.array([[[x, y, 0.05], tip]]), MANUAL_RGB,
                     shaft_radius=0.09 * lay.marker, head_radius=0.25 * lay.marker,
                     head_length=0.45 * lay.marker)
