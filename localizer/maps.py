"""ROS map_server maps: YAML + PGM/PNG in, `OccupancyMap` out, and back.

The semantics follow nav2's ``map_io`` (the ROS 2 map_server), which ROS 1's
map_server matches for 8-bit gray and RGB images:

* ``shade`` is the mean of the colour channels divided by 255 (gray: the value).
  In trinary mode an alpha channel is averaged in as a fourth channel.
* ``occ = shade`` if ``negate`` else ``1 - shade``.
* trinary: ``occ > occupied_thresh`` → 100, ``occ < free_thresh`` → 0, else -1.
* scale: as trinary, but values in between become ``rint(100 (occ-free)/(occ-free))``;
  a pixel that is not fully opaque is unknown.
* raw: the cell is ``round(shade * 255)`` when it lies in 0..100, else -1.

Cells are indexed ``(row, col)`` with row 0 at the *top* of the image, exactly as the
file stores them. ``origin`` is the pose of the lower-left corner of the lower-left
cell in the map frame, yaw included. Conversions between cells and the map frame go
through `localizer.frames`; `cell_to_world` / `world_to_cell` are its two most used pairs.
"""

from __future__ import annotations

import io
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml

from . import frames, images, limits
from ._types import BoolArray, FloatArray
from ._validate import check_coordinate, check_resolution, check_yaw
from ._yaml import Refused, TooManyNodes, load_document
from .errors import MapError, shown
from .fileio import atomic_write, is_file, read_limited
from .frames import GridFrame, HasFrame
from .geometry import Pose

OCCUPIED = 100
FREE = 0
UNKNOWN = -1
MODES = ("trinary", "scale", "raw")
MAX_CELLS = limits.DEFAULTS.cells
"""The default limit on map cells; the limit in force is ``limits.active().cells``."""
_ROWS_PER_CHUNK_PIXELS = 1 << 20  # occupancy_from_image converts about this many pixels at a time


@dataclass(frozen=True)
class OccupancyMap:
    """An occupancy grid as map_server publishes it, in image row order.

    Attributes
    ----------
    data : (rows, cols) int8, 100 occupied, 0 free, -1 unknown (1..99 in scale/raw mode).
        Row 0 is the top of the image.
    resolution : metres per cell.
    origin : pose of the lower-left corner of the map in the map frame, ``(x, y, yaw)``.
    """

    data: np.ndarray
    resolution: float
    origin: Pose
    negate: bool = False
    occupied_thresh: float = 0.65
    free_thresh: float = 0.196
    mode: str = "trinary"
    source: str = "<memory>"
    frame_id: str = "map"
    extra: dict[str, Any] = field(default_factory=dict, compare=False)
    yaml_path: str = field(default="", compare=False)
    """The map YAML it was read from on this machine ("" for an upload, a topic or a map made in code):
    where files that belong to the map (its calibration profile) are looked for."""

    def __post_init__(self) -> None:
        # a map built in code meets the same bounds as one read from a YAML (1e300 m cells
        # would only overflow the search's arithmetic later)
        where = f"{self.source}: "
        check_resolution("resolution", float(self.resolution), where=where, error=MapError)
        check_coordinate("origin x", float(self.origin[0]), where=where, error=MapError)
        check_coordinate("origin y", float(self.origin[1]), where=where, error=MapError)
        check_yaw("origin yaw", float(self.origin[2]), where=where, error=MapError)

    @property
    def shape(self) -> tuple[int, int]:
        """``(rows, cols)``."""
        return (int(self.data.shape[0]), int(self.data.shape[1]))

    @property
    def frame(self) -> GridFrame:
        """Where the cells lie in the map frame (`localizer.frames`)."""
        rows, cols = self.shape
        return GridFrame(rows, cols, float(self.resolution), self.origin)

    @property
    def occupied(self) -> BoolArray:
        """Boolean mask of obstacle cells: 100, or in raw mode a value above occupied_thresh."""
        mask: BoolArray
        if self.mode == "raw":
            mask = self.data.astype(np.int16) > 100.0 * self.occupied_thresh
        else:
            mask = self.data == OCCUPIED
        return mask

    @property
    def free(self) -> BoolArray:
        """Boolean mask of free cells: the only places a robot may stand."""
        mask: BoolArray
        if self.mode == "raw":
            values = self.data.astype(np.int16)
            mask = (values >= 0) & (values < 100.0 * self.free_thresh)
        else:
            mask = self.data == FREE
        return mask

    @property
    def unknown(self) -> BoolArray:
        """Boolean mask of unknown cells."""
        mask: BoolArray = self.data == UNKNOWN
        return mask

    @property
    def size_m(self) -> tuple[float, float]:
        """Width and height in metres."""
        rows, cols = self.shape
        return (cols * self.resolution, rows * self.resolution)


def cell_to_world(grid: HasFrame, rows: np.ndarray, cols: np.ndarray) -> FloatArray:
    """Centres of cells ``(row, col)`` (row 0 at top) as ``(N, 2)`` map-frame points."""
    frame = grid.frame
    return np.stack(frames.grid_to_map(frame, *frames.cell_to_grid(frame, rows, cols)), axis=-1)


def world_to_cell(grid: HasFrame, points: np.ndarray) -> tuple[FloatArray, FloatArray]:
    """Fractional ``(row, col)`` of map-frame points; cell centres land on integers."""
    frame = grid.frame
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    return frames.grid_to_cell(frame, *frames.map_to_grid(frame, pts[:, 0], pts[:, 1]))


def _require(doc: dict[str, Any], key: str, where: str) -> Any:
    if key not in doc:
        raise MapError(f"{where}: missing required key '{key}'")
    return doc[key]


def _as_float(value: Any, key: str, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, str)):
        raise MapError(f"{where}: '{key}' must be a number, got {shown(value)}")
    try:
        out = float(value)
    except (TypeError, ValueError, OverflowError) as err:
        raise MapError(f"{where}: '{key}' must be a number, got {shown(str(value)[:40])}") from err
    if not math.isfinite(out):
        raise MapError(f"{where}: '{key}' must be finite, got {shown(value)}")
    return out


def _load_yaml(text: str, where: str) -> Any:
    """The YAML document of a map, refusing aliases and documents over the size limits."""
    if len(text) > limits.active().record_bytes:
        raise MapError(f"{where}: map YAML of {len(text)} characters is too long, {limits.over('record_bytes')}")
    try:
        return load_document(text, limits.active().yaml_nodes)
    except yaml.YAMLError as err:
        first = str(err).splitlines()[0] if str(err) else "syntax error"
        raise MapError(f"{where}: not valid YAML ({first})") from err
    except Refused as err:
        raise MapError(f"{where}: not a plain map YAML ({err})") from err
    except TooManyNodes as err:
        raise MapError(
            f"{where}: map YAML holds more than {err.max_nodes} values, {limits.over('yaml_nodes')}"
        ) from err


def parse_map_yaml(text: str, where: str) -> dict[str, Any]:
    """Validate a map YAML document; return its fields with map_server's types.

    Required, as map_server requires them: ``image``, ``resolution``, ``origin``,
    ``negate``, ``occupied_thresh``, ``free_thresh``. ``mode`` defaults to trinary.
    Beyond map_server's checks, the numbers must lie within physical bounds
    (`localizer.limits`): ``resolution`` in 1e-4..100 m, the origin's x and y within
    ±1e7 m and its yaw within ±2π; and the YAML may not use aliases (``*name``) or be
    larger than the ``record_bytes`` and ``yaml_nodes`` limits.
    """
    doc = _load_yaml(text, where)
    if not isinstance(doc, dict):
        raise MapError(f"{where}: expected a YAML mapping with 'image', 'resolution', 'origin'")
    image = _require(doc, "image", where)
    if not isinstance(image, str) or not image.strip():
        raise MapError(f"{where}: 'image' must be a file name, got {shown(image)}")
    resolution = _as_float(_require(doc, "resolution", where), "resolution", where)
    check_resolution("'resolution'", resolution, where=f"{where}: ", error=MapError)
    origin = _require(doc, "origin", where)
    if not isinstance(origin, list) or len(origin) != 3:
        raise MapError(f"{where}: 'origin' must be a list [x, y, yaw], got {shown(origin)}")
    origin_t = tuple(_as_float(v, "origin", where) for v in origin)
    check_coordinate("'origin' x", origin_t[0], where=f"{where}: ", error=MapError)
    check_coordinate("'origin' y", origin_t[1], where=f"{where}: ", error=MapError)
    check_yaw("'origin' yaw", origin_t[2], where=f"{where}: ", error=MapError)
    negate_raw = _require(doc, "negate", where)
    if isinstance(negate_raw, bool):
        negate = negate_raw
    elif isinstance(negate_raw, int) and negate_raw in (0, 1):
        negate = bool(negate_raw)
    else:
        raise MapError(f"{where}: 'negate' must be 0 or 1, got {shown(negate_raw)}")
    occ_th = _as_float(_require(doc, "occupied_thresh", where), "occupied_thresh", where)
    free_th = _as_float(_require(doc, "free_thresh", where), "free_thresh", where)
    if not 0.0 <= free_th <= occ_th <= 1.0:
        raise MapError(
            f"{where}: need 0 <= free_thresh <= occupied_thresh <= 1, "
            f"got free_thresh={free_th}, occupied_thresh={occ_th}"
        )
    mode = doc.get("mode", "trinary")
    if not isinstance(mode, str) or mode.lower() not in MODES:
        raise MapError(f"{where}: 'mode' must be one of trinary, scale, raw; got {shown(mode)}")
    known = {"image", "resolution", "origin", "negate", "occupied_thresh", "free_thresh", "mode"}
    return {
        "image": image.strip(),
        "resolution": resolution,
        "origin": origin_t,
        "negate": negate,
        "occupied_thresh": occ_th,
        "free_thresh": free_th,
        "mode": mode.lower(),
        "extra": {k: v for k, v in doc.items() if k not in known},
    }


def decode_image(content: bytes, where: str) -> np.ndarray:
    """Decode PGM/PNG bytes to a (rows, cols) or (rows, cols, C) array, row 0 at the top.

    PNG, PGM, PPM, PBM, BMP and JPEG are read. The header is checked first (the size
    against the ``cells`` limit, PNG chunk CRCs, the pixel bytes of a binary PGM; see
    `localizer.images`), then the image is decoded with OpenCV, which prints nothing:
    every problem is one `MapError`.
    """
    if not content:
        raise MapError(f"{where}: image file is empty")
    if len(content) > limits.active().image_bytes:
        raise MapError(f"{where}: image file has {len(content)} bytes, {limits.over('image_bytes', 'bytes')}")
    img = images.decode(content, images.read_header(content, where), where)
    if img.ndim == 3 and img.shape[2] not in (1, 2, 3, 4):
        raise MapError(f"{where}: unsupported image with {img.shape[2]} channels")
    if img.size == 0:
        raise MapError(f"{where}: image has no pixels")
    if img.shape[0] * img.shape[1] > limits.active().cells:
        raise MapError(f"{where}: image of {img.shape[1]}x{img.shape[0]} pixels is too large")
    maxval = images.pgm_maxval(content) if content[:2] == b"P5" else None
    if maxval is not None and maxval not in (255, 65535) and maxval > 0:
        # OpenCV keeps raw binary-PGM samples (it scales ASCII P2 itself); map_server
        # (GraphicsMagick) scales them to the full range.
        full = 255 if maxval < 256 else 65535
        scaled = np.clip(np.round(img.astype(np.float64) * (full / maxval)), 0, full)
        img = scaled.astype(np.uint8 if full == 255 else np.uint16)
    return img


def occupancy_from_image(
    img: np.ndarray, negate: bool, occupied_thresh: float, free_thresh: float, mode: str
) -> np.ndarray:
    """Apply map_server's pixel rule to a decoded image; returns int8 cells in image order.

    The rule runs on bands of rows (about a million pixels each), so that its float64
    temporaries stay small whatever the image's size; each pixel gets the same arithmetic.
    """
    rows_per_band = max(1, _ROWS_PER_CHUNK_PIXELS // max(1, img.shape[1]))
    if img.shape[0] <= rows_per_band:
        return _occupancy_band(img, negate, occupied_thresh, free_thresh, mode)
    out = np.empty(img.shape[:2], dtype=np.int8)
    for top in range(0, img.shape[0], rows_per_band):
        band = img[top : top + rows_per_band]
        out[top : top + rows_per_band] = _occupancy_band(band, negate, occupied_thresh, free_thresh, mode)
    return out


def _occupancy_band(
    img: np.ndarray, negate: bool, occupied_thresh: float, free_thresh: float, mode: str
) -> np.ndarray:
    """`occupancy_from_image` of a band of rows."""
    full = 65535.0 if img.dtype == np.uint16 else 255.0
    px = img.astype(np.float64)
    alpha: np.ndarray | None = None
    if px.ndim == 2:
        color = px[:, :, None]
    elif px.shape[2] in (2, 4):
        alpha = px[:, :, -1]
        color = px[:, :, :-1]
    else:
        color = px
    # nav2 averages R, G and B (a gray pixel counts three times) plus, in trinary, alpha.
    n_color = 3
    total = color.sum(axis=2) * (n_color / color.shape[2])
    if alpha is not None and mode == "trinary":
        shade = (total + alpha) / (n_color + 1) / full
    else:
        shade = total / n_color / full
    if mode == "raw":
        value = np.round(shade * 255.0)
        out = np.where((value >= 0) & (value <= 100), value, UNKNOWN)
        return out.astype(np.int8)
    occ = shade if negate else 1.0 - shade
    out = np.full(occ.shape, UNKNOWN, dtype=np.int16)
    if mode == "scale":
        span = occupied_thresh - free_thresh
        scaled = np.rint((occ - free_thresh) / span * 100.0) if span > 0 else np.zeros_like(occ)
        out = np.clip(scaled, 0, 100).astype(np.int16)
    out[occ > occupied_thresh] = OCCUPIED
    out[occ < free_thresh] = FREE
    if mode == "scale" and alpha is not None:
        out[alpha < full] = UNKNOWN
    return out.astype(np.int8)


def map_from_bytes(yaml_text: str, image_bytes: bytes, source: str = "<upload>", yaml_path: str = "") -> OccupancyMap:
    """Build a map from a YAML document and the bytes of its image (used by uploads)."""
    fields = parse_map_yaml(yaml_text, source)
    img = decode_image(image_bytes, f"{source}: image '{fields['image']}'")
    data = occupancy_from_image(
        img, fields["negate"], fields["occupied_thresh"], fields["free_thresh"], fields["mode"]
    )
    return OccupancyMap(
        data=data,
        resolution=fields["resolution"],
        origin=fields["origin"],
        negate=fields["negate"],
        occupied_thresh=fields["occupied_thresh"],
        free_thresh=fields["free_thresh"],
        mode=fields["mode"],
        source=source,
        yaml_path=yaml_path,
        extra=fields["extra"],
    )


def load_map(yaml_path: str | os.PathLike[str]) -> OccupancyMap:
    """Load a map_server YAML and its image (``image`` is relative to the YAML)."""
    path = Path(yaml_path)
    if not is_file(path, "map YAML", MapError):
        raise MapError(f"{path}: map YAML not found")
    try:  # as Path.read_text: UTF-8, universal newlines
        text = io.TextIOWrapper(io.BytesIO(
            read_limited(path, "map YAML", "record_bytes", MapError)), encoding="utf-8").read()
    except UnicodeDecodeError as err:
        raise MapError(f"{path}: cannot read map YAML ({err})") from err
    fields = parse_map_yaml(text, str(path))
    image_path = Path(fields["image"])
    if not image_path.is_absolute():
        image_path = path.parent / image_path
    if not is_file(image_path, "image", MapError):
        raise MapError(f"{path}: image '{fields['image']}' not found at {image_path}")
    content = read_limited(image_path, "image", "image_bytes", MapError)
    return map_from_bytes(text, content, source=str(path), yaml_path=str(path))


def save_map(grid: OccupancyMap, yaml_path: str | os.PathLike[str]) -> Path:
    """Write ``grid`` as map_saver does: trinary PGM (0 occupied, 254 free, 205 unknown).

    Both files are written as `localizer.fileio.atomic_write` writes (regular files only);
    a failure is a `MapError` (or `OutputError`), and leaves any old files as they were.
    """
    path = Path(yaml_path)
    try:
        return _save_map(grid, path)
    except OSError as err:
        raise MapError(f"{path}: cannot save the map ({err.strerror or err})") from err


def _save_map(grid: OccupancyMap, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    image_path = path.with_suffix(".pgm")
    img = np.full(grid.shape, 205, dtype=np.uint8)
    img[grid.free] = 254
    img[grid.occupied] = 0
    ok, encoded = cv2.imencode(".pgm", img)
    if not ok:
        raise MapError(f"{image_path}: cannot encode PGM")
    atomic_write(image_path, encoded.tobytes())
    doc = (
        f"image: {image_path.name}\n"
        f"mode: trinary\n"
        f"resolution: {grid.resolution:.6g}\n"
        f"origin: [{grid.origin[0]:.6f}, {grid.origin[1]:.6f}, {grid.origin[2]:.6f}]\n"
        f"negate: 0\n"
        f"occupied_thresh: 0.65\n"
        # 0.196, not nav2 map_saver's 0.25: with 0.25 the unknown gray 205 (p = 0.196)
        # would read back as free.
        f"free_thresh: 0.196\n"
    )
    atomic_write(path, doc.encode())
    return path
