"""Drawing: map images, candidate markers, ellipses and the scan overlay in a viser scene.

Everything here turns library results into pictures; nothing computes a pose. Scene
names are fixed, so drawing a name again replaces the old node. Callers hold the app's
scene lock while they draw (see `app.server`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
import viser

from localizer import Candidate, DistanceField, OccupancyMap, cell_to_world

#: chi² quantile with 2 degrees of freedom at 95 %: the x-y ellipse holds 95 % of the mass.
CHI2_2DOF_95 = 5.991
#: Largest image side sent to the browser; bigger maps are decimated for display only.
MAX_IMAGE_SIDE = 4096
#: Distances above this are drawn with the last colour of the EDT heat map [m].
EDT_CLIP_M = 2.0

SELECTED_RGB = (255, 200, 0)
MANUAL_RGB = (200, 0, 200)
SCAN_RGB = (0, 160, 255)
REGION_RGB = (0, 170, 0)
#: Width of the "large" control panel in CSS pixels, measured on screenshots.
PANEL_PX = 420


@dataclass(frozen=True)
class MapLayout:
    """Where a map lies in the scene (the map frame is the scene's world frame).

    Attributes
    ----------
    centre : map-frame ``(x, y)`` of the image centre.
    wxyz : rotation of the image node, to world from image plane.
    width, height : image size in metres.
    bounds : ``(xmin, ymin, xmax, ymax)`` of the map's four corners.
    marker : a length that suits the map's size for arrows and labels [m].
    """

    centre: tuple[float, float]
    wxyz: tuple[float, float, float, float]
    width: float
    height: float
    bounds: tuple[float, float, float, float]
    marker: float


def map_layout(grid: OccupancyMap) -> MapLayout:
    """Place ``grid`` so that every cell centre lands on its `cell_to_world` point.

    The image plane is turned over (180° about x) so that row 0 is at the top in a
    top-down view, then turned by the origin's yaw about z.
    """
    rows, cols = grid.shape
    corners = cell_to_world(
        grid, np.array([-0.5, -0.5, rows - 0.5, rows - 0.5]), np.array([-0.5, cols - 0.5] * 2)
    )
    centre = corners.mean(axis=0)
    half = grid.origin[2] / 2.0
    lo, hi = corners.min(axis=0), corners.max(axis=0)
    diag = float(np.hypot(*(hi - lo)))
    return MapLayout(
        centre=(float(centre[0]), float(centre[1])),
        wxyz=(0.0, math.cos(half), math.sin(half), 0.0),
        width=cols * grid.resolution,
        height=rows * grid.resolution,
        bounds=(float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])),
        marker=float(np.clip(0.025 * diag, 0.3, 3.0)),
    )


def _display_size(image: np.ndarray) -> np.ndarray:
    step = math.ceil(max(image.shape[:2]) / MAX_IMAGE_SIDE)
    return image[::step, ::step] if step > 1 else image


def occupancy_rgb(grid: OccupancyMap) -> np.ndarray:
    """The map as map_saver draws it: free white, occupied black, unknown gray."""
    occ = grid.data.astype(np.float64)
    gray = np.where(occ < 0, 205.0, 255.0 - 2.55 * np.clip(occ, 0, 100)).astype(np.uint8)
    return np.ascontiguousarray(np.repeat(_display_size(gray)[:, :, None], 3, axis=2))


def distance_rgb(field: DistanceField) -> np.ndarray:
    """The distance field of the unpadded map as an inferno heat map (near walls dark)."""
    p = field.pad
    d = field.distance[p : p + field.n_rows, p : p + field.n_cols]
    level = (np.clip(d / EDT_CLIP_M, 0.0, 1.0) * 255.0).astype(np.uint8)
    bgr = cv2.applyColorMap(_display_size(level), cv2.COLORMAP_INFERNO)
    return np.ascontiguousarray(bgr[:, :, ::-1])


def add_map_image(scene: viser.SceneApi, grid: OccupancyMap) -> viser.ImageHandle:
    """Draw the occupancy image in map coordinates and a metre grid over it."""
    lay = map_layout(grid)
    handle = scene.add_image(
        "/map/occupancy", occupancy_rgb(grid), lay.width, lay.height, format="png",
        cast_shadow=False, receive_shadow=False, wxyz=lay.wxyz, position=(*lay.centre, 0.0),
    )
    xmin, ymin, xmax, ymax = lay.bounds
    cx, cy = math.floor((xmin + xmax) / 2), math.floor((ymin + ymax) / 2)
    size = 2 * math.ceil(max(xmax - xmin, ymax - ymin) / 2 + 1)
    scene.add_grid(
        "/map/grid", size, size, plane="xy", cell_size=1.0, section_size=10.0,
        cell_color=(170, 200, 230), section_color=(70, 120, 200), cell_thickness=0.6,
        section_thickness=1.2, shadow_opacity=0.0, fade_distance=10 * size,
        position=(float(cx), float(cy), 0.002),
    )
    return handle


def add_distance_image(
    scene: viser.SceneApi, grid: OccupancyMap, field: DistanceField
) -> viser.ImageHandle:
    """Draw the EDT heat map (JPEG) exactly over the occupancy image."""
    lay = map_layout(grid)
    return scene.add_image(
        "/map/edt", distance_rgb(field), lay.width, lay.height, format="jpeg", jpeg_quality=90,
        cast_shadow=False, receive_shadow=False, wxyz=lay.wxyz, position=(*lay.centre, 0.001),
    )


def top_down_camera(
    lay: MapLayout,
    width_px: int = 1280,
    height_px: int = 800,
    panel_px: int = PANEL_PX,
    fov: float = math.radians(75.0),
) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """Camera ``(position, look_at)`` that shows the whole map from above.

    The map is fitted into the part of a ``width_px`` × ``height_px`` canvas left of the
    control panel (``panel_px`` wide, on the right), with a 5 % margin.
    """
    xmin, ymin, xmax, ymax = lay.bounds
    free = max(width_px - panel_px, 0.4 * width_px)
    fy = (height_px / 2) / math.tan(fov / 2)
    h = max((ymax - ymin) / (0.95 * height_px), (xmax - xmin) / (0.95 * free)) * fy
    cx = (xmin + xmax) / 2 + (width_px - free) / 2 * h / fy
    cy = (ymin + ymax) / 2
    return (cx, cy - 0.01, h), (cx, cy, 0.0)


def ground_point(
    ray_origin: tuple[float, float, float], ray_direction: tuple[float, float, float]
) -> tuple[float, float] | None:
    """Where a click ray meets the map plane z = 0 (``None`` for a ray parallel to it)."""
    o, d = np.asarray(ray_origin, dtype=float), np.asarray(ray_direction, dtype=float)
    if abs(d[2]) < 1e-9:
        return None
    t = -o[2] / d[2]
    return float(o[0] + t * d[0]), float(o[1] + t * d[1])


def probability_rgb(candidate: Candidate) -> tuple[int, int, int]:
    """Blue for unlikely, red for likely (log scale over 6 decades); magenta for manual."""
    p = candidate.probability
    if not math.isfinite(p):
        return MANUAL_RGB
    t = float(np.clip(1.0 + math.log10(max(p, 1e-12)) / 6.0, 0.0, 1.0))
    low, high = np.array([70, 110, 255]), np.array([235, 40, 0])
    r, g, b = (low + t * (high - low)).round().astype(int)
    return (int(r), int(g), int(b))


def ellipse_xy(centre: tuple[float, float], cov_xy: np.ndarray, n: int = 48) -> np.ndarray:
    """``(n, 2)`` points of the 95 % ellipse ``d^T Σ^-1 d = 5.991`` around ``centre``."""
    vals, vecs = np.linalg.eigh(0.5 * (cov_xy + cov_xy.T))
    radii = np.sqrt(np.clip(vals, 0.0, None) * CHI2_2DOF_95)
    t = np.linspace(0.0, 2.0 * math.pi, n, endpoint=False)
    unit = np.stack([np.cos(t) * radii[0], np.sin(t) * radii[1]], axis=1)
    points: np.ndarray = unit @ vecs.T + np.asarray(centre)
    return points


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


def draw_candidates(
    scene: viser.SceneApi,
    candidates: list[Candidate],
    selected: int | None,
    lay: MapLayout,
    scale: float = 1.0,
) -> None:
    """Arrows coloured by probability, labels, 95 % ellipses and ±2σ yaw wedges.

    ``scale`` magnifies the ellipses and wedges (1 = true size), as RViz's covariance
    scale does: a good fit is often a few centimetres across.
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
    for k, c in enumerate(candidates):
        scene.add_label(
            f"/cands/label_{k}", candidate_label(k, c), position=(c.pose[0], c.pose[1], 0.05),
            anchor="bottom-left", font_screen_scale=1.1,
        )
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
    ring = np.column_stack([x + 0.55 * L * np.cos(t), y + 0.55 * L * np.sin(t)])
    scene.add_line_segments(
        "/cands/selected_ring", _loop(ring, 0.03), SELECTED_RGB, thickness=4.0,
        thickness_units="screen",
    )
    tip = (x + 1.3 * L * math.cos(yaw), y + 1.3 * L * math.sin(yaw), 0.04)
    scene.add_arrows(
        "/cands/selected_arrow", np.array([[[x, y, 0.04], tip]]), SELECTED_RGB,
        shaft_radius=0.05 * L, head_radius=0.15 * L, head_length=0.35 * L,
    )


def draw_scan(scene: viser.SceneApi, points_xy: np.ndarray | None, resolution: float) -> None:
    """Scan endpoints over the map (``None`` removes them)."""
    if points_xy is None or len(points_xy) == 0:
        scene.remove_by_name("/scan")
        return
    pts = np.column_stack([points_xy, np.full(len(points_xy), 0.03)]).astype(np.float32)
    scene.add_point_cloud(
        "/scan", pts, SCAN_RGB, point_size=max(2.0 * resolution, 0.04), point_shape="circle",
        precision="float32",
    )


def draw_region(
    scene: viser.SceneApi, region: tuple[float, float, float, float] | None
) -> None:
    """The search box outline (``None`` removes it)."""
    if region is None:
        scene.remove_by_name("/region")
        return
    x0, y0, x1, y1 = region
    box = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
    scene.add_line_segments(
        "/region", _loop(box, 0.02), REGION_RGB, thickness=3.0, thickness_units="screen"
    )


def draw_click_marker(
    scene: viser.SceneApi, xy: tuple[float, float] | None, lay: MapLayout
) -> None:
    """A small cross where a two-click gesture started (``None`` removes it)."""
    if xy is None:
        scene.remove_by_name("/click")
        return
    x, y = xy
    r = 0.3 * lay.marker
    segs = np.array([[[x - r, y, 0.03], [x + r, y, 0.03]], [[x, y - r, 0.03], [x, y + r, 0.03]]])
    scene.add_line_segments("/click", segs, MANUAL_RGB, thickness=3.0, thickness_units="screen")
