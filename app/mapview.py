"""The map in the scene: where it lies, its images, the top-down camera, the click ray.

Pure placement and drawing of the map itself (`app.scene` draws what lies over it). The
map frame is the scene's world frame; the images are placed so that every cell centre
lands on its `localizer.cell_to_world` point.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
import viser

from localizer import DistanceField, OccupancyMap, cell_to_world

#: Largest image side sent to the browser; bigger maps are decimated for display only.
MAX_IMAGE_SIDE = 4096
#: Distances above this are drawn with the last colour of the EDT heat map [m].
EDT_CLIP_M = 2.0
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


def pool_factor(m_per_px: float, resolution: float, cells: int = 1) -> int:
    """Cells per texel (1, 2, 4, ...) so that one texel spans a screen pixel or more.

    A browser shrinks a texture by averaging (mipmaps) or by skipping texels: either way a
    wall one cell thick fades to light gray, or vanishes, once a cell is under a pixel
    (a 30 x 90 m map at whole-map view). A texel of a pixel or more is never shrunk. The
    20 % margin covers the zoom changes that do not report (`app.camera.RELAYOUT_ZOOM`).
    ``cells``: the map's longest side, kept under `MAX_IMAGE_SIDE` texels.

    >>> pool_factor(0.12, 0.05), pool_factor(0.01, 0.05), pool_factor(0.01, 0.05, 10000)
    (4, 1, 4)
    """
    ratio = max(1.2 * m_per_px / resolution, cells / MAX_IMAGE_SIDE)
    return 1 if ratio <= 1.0 else 2 ** math.ceil(math.log2(ratio))


#: The gray of an unknown cell, as map_saver writes it.
UNKNOWN_GRAY = 205


def _min_pool(gray: np.ndarray, k: int) -> np.ndarray:
    """Each ``k`` x ``k`` block as one texel: walls first, then free space, then unknown.

    The darkest cell wins when the block holds an occupied cell (darker than unknown
    gray), so a one-cell wall stays black; otherwise the lightest, so a narrow free
    corridor between unknown areas stays white (the last blocks padded with their edge).
    """
    if k <= 1:
        return gray
    rows, cols = gray.shape
    R, C = -(-rows // k) * k, -(-cols // k) * k
    blocks = np.pad(gray, ((0, R - rows), (0, C - cols)), mode="edge").reshape(R // k, k, C // k, k)
    darkest, lightest = blocks.min(axis=(1, 3)), blocks.max(axis=(1, 3))
    out: np.ndarray = np.where(darkest < UNKNOWN_GRAY, darkest, lightest)
    return out


def occupancy_rgb(grid: OccupancyMap, pool: int = 1) -> np.ndarray:
    """The map as map_saver draws it: free white, occupied black, unknown gray.

    With ``pool`` > 1 each texel stands for ``pool`` x ``pool`` cells, an occupied one
    first, so that a wall stays black when the image is drawn smaller than its cells
    (`pool_factor`, `_min_pool`).
    """
    occ = grid.data.astype(np.float64)
    gray = np.where(occ < 0, float(UNKNOWN_GRAY), 255.0 - 2.55 * np.clip(occ, 0, 100)).astype(np.uint8)
    return np.ascontiguousarray(np.repeat(_min_pool(gray, pool)[:, :, None], 3, axis=2))


def distance_rgb(field: DistanceField) -> np.ndarray:
    """The distance field of the unpadded map as an inferno heat map (near walls dark)."""
    p = field.pad
    d = field.distance[p : p + field.n_rows, p : p + field.n_cols]
    level = (np.clip(d / EDT_CLIP_M, 0.0, 1.0) * 255.0).astype(np.uint8)
    bgr = cv2.applyColorMap(_display_size(level), cv2.COLORMAP_INFERNO)
    return np.ascontiguousarray(bgr[:, :, ::-1])


def add_occupancy_image(scene: viser.SceneApi, grid: OccupancyMap, pool: int = 1) -> viser.ImageHandle:
    """Draw the occupancy image, min-pooled by ``pool``, exactly over the map's cells."""
    rows, cols = grid.shape
    R, C = -(-rows // pool) * pool, -(-cols // pool) * pool  # the pooled image covers R x C cells
    corners = cell_to_world(grid, np.array([-0.5, -0.5, R - 0.5, R - 0.5]), np.array([-0.5, C - 0.5] * 2))
    centre = corners.mean(axis=0)
    lay = map_layout(grid)
    return scene.add_image(
        f"/map/occupancy_{pool}", occupancy_rgb(grid, pool), C * grid.resolution, R * grid.resolution,
        format="png", cast_shadow=False, receive_shadow=False, wxyz=lay.wxyz,
        position=(float(centre[0]), float(centre[1]), 0.0),
    )


def add_map_image(scene: viser.SceneApi, grid: OccupancyMap, pool: int = 1) -> viser.ImageHandle:
    """Draw the occupancy image (`add_occupancy_image`) and a metre grid over it."""
    lay = map_layout(grid)
    handle = add_occupancy_image(scene, grid, pool)
    xmin, ymin, xmax, ymax = lay.bounds
    cx, cy = math.floor((xmin + xmax) / 2), math.floor((ymin + ymax) / 2)
    size = 2 * math.ceil(max(xmax - xmin, ymax - ymin) / 2 + 1)
    scene.add_grid(
        "/map/grid", size, size, plane="xy", cell_size=1.0, section_size=10.0,
        cell_color=(200, 215, 232), section_color=(150, 170, 200), cell_thickness=0.6,
        section_thickness=1.0, shadow_opacity=0.0, fade_distance=10 * size,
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
    return fit_bounds(lay.bounds, width_px, height_px, panel_px, fov)


def fit_bounds(
    bounds: tuple[float, float, float, float],
    width_px: int = 1280,
    height_px: int = 800,
    panel_px: int = PANEL_PX,
    fov: float = math.radians(75.0),
) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """Top-down camera ``(position, look_at)`` that fits ``bounds`` left of the panel.

    North is up: the camera sits 1 cm south of the point it looks at, which fixes the
    heading of a view straight down.
    """
    xmin, ymin, xmax, ymax = bounds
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



