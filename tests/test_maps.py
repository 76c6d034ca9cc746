"""Tests of localizer.maps: map_server YAML + image loading, conversions, saving, errors.

Real maps are checked against counts computed here with a different decoder (Pillow) and
a plain transcription of the pixel rule; tiny hand-made maps against exact cell values.
"""

from __future__ import annotations

import math
import os
import re
import struct
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
import yaml
from PIL import Image

from localizer import limits, maps
from localizer.errors import LocalizerError, MapError
from localizer.maps import (
    OccupancyMap,
    cell_to_world,
    load_map,
    map_from_bytes,
    save_map,
    world_to_cell,
)

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
MAPS = DATA / "maps"

# (free, occupied, unknown) cells measured with Pillow and the rule in `_reference_masks`.
REAL_COUNTS = {
    "aws_small_house": (63_021, 3_442, 183_537),
    "aws_small_warehouse": (585_573, 14_173, 1_710_398),
    "mit_building_31": (431_063, 17_553, 448),
    "mit_stata_basement": (275_742, 14_374, 1_399_884),
    "nav2_depot": (179_481, 5_947, 0),
    "nav2_warehouse": (1_422_292, 30_951, 230_801),
    "turtlebot3_world": (7_939, 795, 138_722),
    "willow_garage_2010": (109_207, 544, 234_377),
}

_loaded: dict[str, OccupancyMap] = {}


def _real_yaml(name: str) -> Path:
    if not MAPS.is_dir():
        pytest.skip(f"real data not present at {DATA}")
    found = sorted((MAPS / name).glob("*.yaml"))
    assert len(found) == 1, f"expected one YAML in {MAPS / name}, found {found}"
    return found[0]


def _real_map(name: str) -> OccupancyMap:
    if name not in _loaded:
        _loaded[name] = load_map(_real_yaml(name))
    return _loaded[name]


def _real_pixels(name: str) -> tuple[dict[str, Any], np.ndarray, str]:
    """The YAML document, the image as Pillow decodes it, and Pillow's mode."""
    path = _real_yaml(name)
    doc = yaml.safe_load(path.read_text(encoding="utf-8"))
    with Image.open(path.parent / doc["image"]) as img:
        return doc, np.asarray(img), img.mode


def _reference_masks(doc: dict[str, Any], pixels: np.ndarray, mode: str) -> tuple[np.ndarray, ...]:
    """Trinary classes by docs/formats.md's rule: p = (255 - mean of RGB) / 255, strict thresholds."""
    assert mode in ("L", "RGB"), f"reference handles 8-bit gray and RGB only, not {mode}"
    mean = pixels.astype(np.float64) if pixels.ndim == 2 else pixels.astype(np.float64).mean(axis=2)
    p = (255.0 - mean) / 255.0
    if doc["negate"]:
        p = 1.0 - p
    occupied = p > float(doc["occupied_thresh"])
    free = p < float(doc["free_thresh"])
    return free, occupied, ~(free | occupied)


# --- the real maps -----------------------------------------------------------------------


def test_all_eight_real_maps_are_present() -> None:
    if not MAPS.is_dir():
        pytest.skip(f"real data not present at {DATA}")
    assert sorted(p.parent.name for p in MAPS.glob("*/*.yaml")) == sorted(REAL_COUNTS)


@pytest.mark.realdata
@pytest.mark.parametrize("name", sorted(REAL_COUNTS))
def test_real_map_matches_independent_decoder(name: str) -> None:
    grid = _real_map(name)
    doc, pixels, mode = _real_pixels(name)
    free, occupied, unknown = _reference_masks(doc, pixels, mode)
    assert grid.shape == pixels.shape[:2]
    assert grid.data.dtype == np.int8
    assert grid.mode == "trinary"
    assert grid.resolution == float(doc["resolution"])
    assert grid.origin == tuple(float(v) for v in doc["origin"])
    assert np.array_equal(grid.free, free)
    assert np.array_equal(grid.occupied, occupied)
    assert np.array_equal(grid.unknown, unknown)
    counts = (int(free.sum()), int(occupied.sum()), int(unknown.sum()))
    assert counts == REAL_COUNTS[name]
    assert sum(counts) == grid.data.size
    assert set(np.unique(grid.data).tolist()) <= {-1, 0, 100}


@pytest.mark.realdata
def test_stata_basement_quirks() -> None:
    grid = _real_map("mit_stata_basement")
    _, pixels, mode = _real_pixels("mit_stata_basement")
    assert mode == "RGB" and pixels.shape == (1300, 1300, 3)
    assert grid.resolution == 0.0504
    assert grid.origin == (25.9, 48.5, 3.14)
    # Unknown is gray 204: p = 0.2, just above free_thresh 0.196, so still unknown.
    gray204 = np.all(pixels == 204, axis=2)
    assert gray204.sum() > 1_000_000
    assert grid.unknown[gray204].all()
    assert grid.free[np.all(pixels == 255, axis=2)].all()
    # The origin yaw is applied: the lower-left corner of cell (rows-1, 0) is the origin, and
    # the columns run along (cos 3.14, sin 3.14), i.e. towards -x.
    rows, cols = grid.shape
    a, b = cell_to_world(grid, np.array([rows - 1, rows - 1]), np.array([0, cols - 1]))
    along = np.array([math.cos(3.14), math.sin(3.14)])
    assert np.allclose(b - a, (cols - 1) * grid.resolution * along)


@pytest.mark.realdata
def test_nav2_depot_has_no_unknown_cells() -> None:
    grid = _real_map("nav2_depot")
    _, pixels, _ = _real_pixels("nav2_depot")
    assert grid.free_thresh == 0.25
    assert int(grid.unknown.sum()) == 0
    gray205 = pixels == 205  # the usual "unknown" gray, p = 0.196 < 0.25
    assert gray205.sum() > 0
    assert grid.free[gray205].all()


@pytest.mark.realdata
def test_nav2_warehouse_254_and_255_both_free() -> None:
    grid = _real_map("nav2_warehouse")
    _, pixels, _ = _real_pixels("nav2_warehouse")
    assert grid.free_thresh == 0.1
    for value in (254, 255):
        where = pixels == value
        assert where.sum() > 100_000
        assert grid.free[where].all()
    assert grid.unknown[pixels == 205].all()


@pytest.mark.realdata
def test_willow_garage_anti_aliased_walls() -> None:
    grid = _real_map("willow_garage_2010")
    assert int(grid.occupied.sum()) == 544
    assert grid.unknown.sum() > 200_000


@pytest.mark.realdata
def test_building_31_yaml_quirks() -> None:
    path = _real_yaml("mit_building_31")
    text = path.read_text(encoding="utf-8")
    assert "origin:  [" in text  # two spaces
    # ../shared/data/README.md says both MIT YAMLs lack a final newline; only Stata's does.
    stata = _real_yaml("mit_stata_basement").read_text(encoding="utf-8")
    assert "origin:  [" in stata and not stata.endswith("\n")
    grid = _real_map("mit_building_31")
    assert grid.origin == (-26.0, -11.0, 0.0)
    assert grid.resolution == 0.05
    _, pixels, mode = _real_pixels("mit_building_31")
    assert mode == "L"
    assert not (pixels == 205).any()  # no unknown region, only a few anti-aliased pixels
    assert grid.unknown.sum() < 0.001 * grid.data.size


@pytest.mark.realdata
@pytest.mark.parametrize("name", ["mit_stata_basement", "nav2_depot", "willow_garage_2010"])
def test_real_map_save_load_round_trip(name: str, tmp_path: Path) -> None:
    grid = _real_map(name)
    again = load_map(save_map(grid, tmp_path / f"{name}.yaml"))
    assert np.array_equal(again.free, grid.free)
    assert np.array_equal(again.occupied, grid.occupied)
    assert np.array_equal(again.unknown, grid.unknown)
    assert again.resolution == grid.resolution
    assert np.allclose(again.origin, grid.origin, atol=1e-6)


# --- tiny hand-made maps -----------------------------------------------------------------

GRAY = [0, 50, 100, 128, 180, 205, 230, 254, 255]
RGB = [(255, 0, 0), (255, 255, 0), (30, 60, 90), (245, 255, 250), (10, 20, 32), (0, 0, 0),
       (255, 255, 255)]  # fmt: skip
RGBA = [(0, 0, 0, 255), (0, 0, 0, 0), (255, 255, 255, 0), (255, 255, 255, 255),
        (255, 255, 255, 128), (60, 60, 60, 255)]  # fmt: skip
GRAY_ALPHA = [(0, 255), (255, 0), (255, 255), (200, 255), (40, 254), (90, 255)]

# Cell values with occupied_thresh 0.65, free_thresh 0.196, worked out by hand from
# nav2 map_io: shade = mean(R, G, B[, A in trinary]) / 255, occ = 1 - shade (negate: shade).
# Scale: rint(100 (occ - 0.196) / 0.454) between the thresholds, -1 if not opaque.
# Raw: round(255 shade) if 0..100 else -1, alpha and negate ignored.
EXPECTED: dict[str, dict[tuple[int, str], list[int]]] = {
    "gray": {
        (0, "trinary"): [100, 100, -1, -1, -1, -1, 0, 0, 0],
        (0, "scale"): [100, 100, 91, 67, 22, 0, 0, 0, 0],
        (0, "raw"): [0, 50, 100, -1, -1, -1, -1, -1, -1],
        (1, "trinary"): [0, -1, -1, -1, 100, 100, 100, 100, 100],
        (1, "scale"): [0, 0, 43, 67, 100, 100, 100, 100, 100],
        (1, "raw"): [0, 50, 100, -1, -1, -1, -1, -1, -1],
    },
    "rgb": {
        (0, "trinary"): [100, -1, 100, 0, 100, 100, 0],
        (0, "scale"): [100, 30, 100, 0, 100, 100, 0],
        (0, "raw"): [85, -1, 60, -1, 21, 0, -1],
        (1, "trinary"): [-1, 100, -1, 100, 0, 0, 100],
        (1, "scale"): [30, 100, 9, 100, 0, 0, 100],
        (1, "raw"): [85, -1, 60, -1, 21, 0, -1],
    },
    "rgba": {
        (0, "trinary"): [100, 100, -1, 0, 0, -1],
        (0, "scale"): [100, -1, -1, 0, -1, 100],
        (0, "raw"): [0, 0, -1, -1, -1, 60],
        (1, "trinary"): [-1, 0, 100, 100, 100, -1],
        (1, "scale"): [0, -1, -1, 100, -1, 9],
        (1, "raw"): [0, 0, -1, -1, -1, 60],
    },
    "gray_alpha": {
        (0, "trinary"): [100, -1, 0, 0, -1, -1],
        (0, "scale"): [100, -1, 0, 4, -1, 99],
        (0, "raw"): [0, -1, -1, -1, 40, 90],
        (1, "trinary"): [-1, 100, 100, 100, -1, -1],
        (1, "scale"): [0, -1, 100, 100, -1, 35],
        (1, "raw"): [0, -1, -1, -1, 40, 90],
    },
}
PIXELS = {"gray": GRAY, "rgb": RGB, "rgba": RGBA, "gray_alpha": GRAY_ALPHA}
# (pixel kind, file suffix)
FORMATS = [("gray", ".pgm"), ("gray", ".png"), ("rgb", ".png"), ("rgba", ".png"),
           ("gray_alpha", ".png")]  # fmt: skip


def _write_image(path: Path, kind: str, pixels: np.ndarray) -> None:
    """``pixels`` in R, G, B(, A) order; cv2 wants B, G, R(, A); gray+alpha goes via Pillow."""
    if kind == "gray_alpha":
        Image.fromarray(pixels.astype(np.uint8), "LA").save(path)
        return
    img = pixels.astype(np.uint8)
    if kind == "rgb":
        img = img[..., ::-1]
    elif kind == "rgba":
        img = img[..., [2, 1, 0, 3]]
    assert cv2.imwrite(str(path), np.ascontiguousarray(img))


def _write_map(
    tmp_path: Path,
    kind: str,
    pixels: np.ndarray,
    suffix: str = ".png",
    *,
    negate: int = 0,
    mode: str = "trinary",
    occupied_thresh: float = 0.65,
    free_thresh: float = 0.196,
    origin: str = "[1.0, -2.0, 0.5]",
) -> Path:
    _write_image(tmp_path / f"m{suffix}", kind, pixels)
    path = tmp_path / "m.yaml"
    path.write_text(
        f"image: m{suffix}\nmode: {mode}\nresolution: 0.1\norigin: {origin}\n"
        f"negate: {negate}\noccupied_thresh: {occupied_thresh}\nfree_thresh: {free_thresh}\n",
        encoding="utf-8",
    )
    return path


@pytest.mark.parametrize("mode", ["trinary", "scale", "raw"])
@pytest.mark.parametrize("negate", [0, 1])
@pytest.mark.parametrize(("kind", "suffix"), FORMATS)
def test_tiny_map_exact_cells(
    tmp_path: Path, kind: str, suffix: str, negate: int, mode: str
) -> None:
    row = np.array(PIXELS[kind])
    # Two rows, the second reversed, so row order and column order both matter.
    pixels = np.stack([row, row[::-1]])
    grid = load_map(_write_map(tmp_path, kind, pixels, suffix, negate=negate, mode=mode))
    expected = np.array(EXPECTED[kind][(negate, mode)])
    assert grid.data.dtype == np.int8
    assert grid.data.tolist() == [expected.tolist(), expected[::-1].tolist()]
    assert grid.mode == mode and grid.negate == bool(negate)
    assert grid.origin == (1.0, -2.0, 0.5) and grid.resolution == 0.1


@pytest.mark.parametrize("kind", ["gray", "rgb", "rgba", "gray_alpha"])
def test_expected_tables_follow_the_nav2_loop(kind: str) -> None:
    # The hand-written tables agree with a per-pixel transcription of nav2's loop.
    for (negate, mode), cells in EXPECTED[kind].items():
        got = [_nav2_cell(px, kind, negate, mode, 0.65, 0.196) for px in PIXELS[kind]]
        assert got == cells, (negate, mode)


def _nav2_cell(px: Any, kind: str, negate: int, mode: str, occ_th: float, free_th: float) -> int:
    """One cell as nav2 map_io's loop computes it, in plain Python."""
    if kind == "gray":
        channels, alpha = [px, px, px], None
    elif kind == "gray_alpha":
        channels, alpha = [px[0]] * 3, px[1]
    elif kind == "rgb":
        channels, alpha = list(px), None
    else:
        channels, alpha = list(px[:3]), px[3]
    if mode == "trinary" and alpha is not None:
        channels = [*channels, alpha]
    shade = sum(channels) / len(channels) / 255.0
    if mode == "raw":
        value = math.floor(shade * 255.0 + 0.5)
        return value if 0 <= value <= 100 else -1
    occ = shade if negate else 1.0 - shade
    if mode == "scale" and alpha is not None and alpha != 255:
        return -1
    if occ_th < occ:
        return 100
    if occ < free_th:
        return 0
    if mode == "trinary":
        return -1
    return int(np.rint((occ - free_th) / (occ_th - free_th) * 100.0))


@pytest.mark.parametrize("mode", ["trinary", "scale", "raw"])
@pytest.mark.parametrize("negate", [0, 1])
@pytest.mark.parametrize("kind", ["gray", "rgb", "rgba", "gray_alpha"])
def test_random_tiny_maps_match_nav2_loop(
    tmp_path: Path, kind: str, negate: int, mode: str
) -> None:
    rng = np.random.default_rng(20240611)
    channels = {"gray": 0, "rgb": 3, "rgba": 4, "gray_alpha": 2}[kind]
    shape = (5, 6) if channels == 0 else (5, 6, channels)
    pixels = rng.integers(0, 256, size=shape)
    if channels in (2, 4):  # plenty of fully opaque pixels, so scale mode has values
        pixels[..., -1] = np.where(rng.random((5, 6)) < 0.5, 255, pixels[..., -1])
    occ_th, free_th = 0.6, 0.3
    grid = load_map(
        _write_map(
            tmp_path,
            kind,
            pixels,
            negate=negate,
            mode=mode,
            occupied_thresh=occ_th,
            free_thresh=free_th,
        )
    )
    expected = [
        [
            _nav2_cell(tuple(p) if channels else int(p), kind, negate, mode, occ_th, free_th)
            for p in row
        ]
        for row in pixels.tolist()
    ]
    assert grid.data.tolist() == expected


@pytest.mark.parametrize("negate", [0, 1])
def test_thresholds_are_strict(tmp_path: Path, negate: int) -> None:
    # occ is exactly 0 or 1; neither is < 0 nor > 1, so every cell is unknown.
    pixels = np.array([[0, 255], [255, 0]])
    grid = load_map(
        _write_map(
            tmp_path, "gray", pixels, ".pgm", negate=negate, occupied_thresh=1.0, free_thresh=0.0
        )
    )
    assert grid.data.tolist() == [[-1, -1], [-1, -1]]


def test_pgm_with_comment_line(tmp_path: Path) -> None:
    (tmp_path / "m.pgm").write_bytes(b"P5\n# CREATOR: test\n3 1\n255\n" + bytes([0, 205, 254]))
    (tmp_path / "m.yaml").write_text(
        "image: m.pgm\nresolution: 0.05\norigin: [0, 0, 0]\nnegate: 0\n"
        "occupied_thresh: 0.65\nfree_thresh: 0.196\n"
    )
    assert load_map(tmp_path / "m.yaml").data.tolist() == [[100, -1, 0]]


def test_pgm_maxval_below_255_is_rescaled(tmp_path: Path) -> None:
    (tmp_path / "m.pgm").write_bytes(b"P5\n3 1\n100\n" + bytes([0, 50, 100]))
    (tmp_path / "m.yaml").write_text(
        "image: m.pgm\nresolution: 0.05\norigin: [0, 0, 0]\nnegate: 0\n"
        "occupied_thresh: 0.65\nfree_thresh: 0.196\n"
    )
    assert load_map(tmp_path / "m.yaml").data.tolist() == [[100, -1, 0]]


def test_map_from_bytes_matches_load_map(tmp_path: Path) -> None:
    path = _write_map(tmp_path, "rgb", np.array([RGB]))
    grid = map_from_bytes(path.read_text(), (tmp_path / "m.png").read_bytes(), source="up")
    assert np.array_equal(grid.data, load_map(path).data)
    assert grid.source == "up"


def test_extra_keys_are_kept(tmp_path: Path) -> None:
    path = _write_map(tmp_path, "gray", np.array([GRAY]))
    path.write_text(path.read_text() + "free_thresh_note: hi\n")
    assert load_map(path).extra == {"free_thresh_note": "hi"}


# --- cells and the world -----------------------------------------------------------------


def _grid(
    rows: int = 5,
    cols: int = 7,
    origin: tuple[float, float, float] = (0, 0, 0),
    resolution: float = 0.25,
) -> OccupancyMap:
    return OccupancyMap(
        data=np.zeros((rows, cols), dtype=np.int8), resolution=resolution, origin=origin
    )


@pytest.mark.parametrize("yaw", [0.0, 0.7, 3.14, -2.5, math.pi])
def test_cell_world_round_trip(yaw: float) -> None:
    grid = _grid(origin=(1.5, -2.0, yaw))
    rows, cols = np.meshgrid(np.arange(5), np.arange(7), indexing="ij")
    points = cell_to_world(grid, rows.ravel(), cols.ravel())
    assert points.shape == (35, 2)
    r, c = world_to_cell(grid, points)
    assert np.allclose(r, rows.ravel(), atol=1e-9) and np.allclose(c, cols.ravel(), atol=1e-9)
    assert np.array_equal(np.rint(r).astype(int), rows.ravel())
    assert np.array_equal(np.rint(c).astype(int), cols.ravel())


@pytest.mark.parametrize("yaw", [0.0, 0.7, 3.14])
def test_lower_left_corner_is_the_origin_and_row_0_is_the_top(yaw: float) -> None:
    ox, oy, res = 1.5, -2.0, 0.25
    grid = _grid(origin=(ox, oy, yaw), resolution=res)
    n_rows = grid.shape[0]
    x_axis = np.array([math.cos(yaw), math.sin(yaw)])  # the map image's +u (columns)
    y_axis = np.array([-math.sin(yaw), math.cos(yaw)])  # the map image's +v (up)
    centre = cell_to_world(grid, np.array([n_rows - 1]), np.array([0]))[0]
    corner = centre - 0.5 * res * (x_axis + y_axis)
    assert np.allclose(corner, (ox, oy), atol=1e-12)
    r, c = world_to_cell(grid, np.array([[ox, oy]]))
    assert np.allclose([r[0], c[0]], [n_rows - 0.5, -0.5])
    top = cell_to_world(grid, np.array([0]), np.array([0]))[0]
    assert np.isclose((top - centre) @ y_axis, (n_rows - 1) * res)  # row 0 is the highest
    assert np.isclose((top - centre) @ x_axis, 0.0, atol=1e-12)
    right = cell_to_world(grid, np.array([n_rows - 1]), np.array([6]))[0]
    assert np.isclose((right - centre) @ x_axis, 6 * res)


def test_world_to_cell_with_yaw_zero_by_hand() -> None:
    grid = _grid(rows=4, cols=3, origin=(10.0, 20.0, 0.0), resolution=0.5)
    # Cell (row 3, col 0) is the bottom-left: centre (10.25, 20.25); (0, 2) the top-right.
    assert np.allclose(
        cell_to_world(grid, np.array([3, 0]), np.array([0, 2])), [[10.25, 20.25], [11.25, 21.75]]
    )


# --- saving ------------------------------------------------------------------------------


@pytest.mark.parametrize("origin", [(0.0, 0.0, 0.0), (-3.25, 7.5, 0.7), (1.0, 2.0, -3.14)])
def test_save_load_round_trip(tmp_path: Path, origin: tuple[float, float, float]) -> None:
    rng = np.random.default_rng(7)
    data = rng.choice(np.array([-1, 0, 100], dtype=np.int8), size=(13, 17))
    grid = OccupancyMap(data=data, resolution=0.05, origin=origin)
    path = save_map(grid, tmp_path / "out" / "saved.yaml")
    again = load_map(path)
    assert np.array_equal(again.free, grid.free)
    assert np.array_equal(again.occupied, grid.occupied)
    assert np.array_equal(again.unknown, grid.unknown)
    assert np.array_equal(again.data, grid.data)
    assert again.resolution == 0.05
    assert np.allclose(again.origin, origin, atol=1e-6)
    assert sorted(p.name for p in path.parent.iterdir()) == ["saved.pgm", "saved.yaml"]


# --- malformed input ---------------------------------------------------------------------

VALID = {
    "image": "m.pgm",
    "mode": "trinary",
    "resolution": "0.05",
    "origin": "[1.0, 2.0, 0.5]",
    "negate": "0",
    "occupied_thresh": "0.65",
    "free_thresh": "0.196",
}
REQUIRED = ["image", "resolution", "origin", "negate", "occupied_thresh", "free_thresh"]


def _yaml_text(**changes: str | None) -> str:
    fields = {**VALID, **changes}
    return "".join(f"{k}: {v}\n" for k, v in fields.items() if v is not None)


@pytest.fixture
def map_dir(tmp_path: Path) -> Path:
    assert cv2.imwrite(str(tmp_path / "m.pgm"), np.full((3, 4), 254, dtype=np.uint8))
    return tmp_path


def _raises(path: Path, pattern: str) -> None:
    with pytest.raises(MapError, match=re.escape(str(path)) + ".*" + pattern):
        load_map(path)


def test_valid_fixture_loads(map_dir: Path) -> None:
    path = map_dir / "m.yaml"
    path.write_text(_yaml_text())
    assert load_map(path).shape == (3, 4)


@pytest.mark.parametrize(
    ("text", "pattern"),
    [
        ("", "expected a YAML mapping"),
        ("# only a comment\n", "expected a YAML mapping"),
        ("- image\n- m.pgm\n", "expected a YAML mapping"),
        ("just text\n", "expected a YAML mapping"),
        ("image: [m.pgm\nresolution: 0.05\n", "not valid YAML"),
        ("image: m.pgm\n  resolution: 0.05\n bad", "not valid YAML"),
        (_yaml_text(image="''"), "'image' must be a file name"),
        (_yaml_text(image="[a, b]"), "'image' must be a file name"),
        (_yaml_text(resolution="abc"), "'resolution' must be a number"),
        (_yaml_text(resolution="true"), "'resolution' must be a number"),
        (_yaml_text(resolution="[0.05]"), "'resolution' must be a number"),
        (_yaml_text(resolution=".nan"), "'resolution' must be finite"),
        (_yaml_text(resolution="nan"), "'resolution' must be finite"),
        (_yaml_text(resolution=".inf"), "'resolution' must be finite"),
        (_yaml_text(resolution="-0.05"), "'resolution' must be > 0"),
        (_yaml_text(resolution="0"), "'resolution' must be > 0"),
        (_yaml_text(origin="[1.0, 2.0]"), r"'origin' must be a list \[x, y, yaw\]"),
        (_yaml_text(origin="[1.0, 2.0, 0.0, 0.0]"), r"'origin' must be a list \[x, y, yaw\]"),
        (_yaml_text(origin="1.0"), r"'origin' must be a list \[x, y, yaw\]"),
        (_yaml_text(origin="[1.0, .nan, 0.0]"), "'origin' must be finite"),
        (_yaml_text(origin="[1.0, 2.0, x]"), "'origin' must be a number"),
        (_yaml_text(negate="2"), "'negate' must be 0 or 1, got 2"),
        (_yaml_text(negate="-1"), "'negate' must be 0 or 1"),
        (_yaml_text(negate="0.5"), "'negate' must be 0 or 1"),
        (_yaml_text(occupied_thresh="0.1", free_thresh="0.5"), "need 0 <= free_thresh <="),
        (_yaml_text(occupied_thresh="1.5"), "need 0 <= free_thresh <="),
        (_yaml_text(free_thresh="-0.1"), "need 0 <= free_thresh <="),
        (_yaml_text(free_thresh="low"), "'free_thresh' must be a number"),
        (_yaml_text(mode="fuzzy"), "'mode' must be one of trinary, scale, raw"),
        (_yaml_text(mode="3"), "'mode' must be one of trinary, scale, raw"),
        (_yaml_text(image="other.pgm"), "image 'other.pgm' not found"),
    ],
)
def test_malformed_yaml(map_dir: Path, text: str, pattern: str) -> None:
    path = map_dir / "m.yaml"
    path.write_text(text, encoding="utf-8")
    _raises(path, pattern)


@pytest.mark.parametrize("key", REQUIRED)
def test_missing_required_key(map_dir: Path, key: str) -> None:
    path = map_dir / "m.yaml"
    path.write_text(_yaml_text(**{key: None}))
    _raises(path, f"missing required key '{key}'")


def test_missing_mode_defaults_to_trinary(map_dir: Path) -> None:
    path = map_dir / "m.yaml"
    path.write_text(_yaml_text(mode=None))
    assert load_map(path).mode == "trinary"


def test_missing_yaml_file(tmp_path: Path) -> None:
    _raises(tmp_path / "nope.yaml", "map YAML not found")


def test_yaml_path_is_a_directory(tmp_path: Path) -> None:
    (tmp_path / "d.yaml").mkdir()
    _raises(tmp_path / "d.yaml", "map YAML not found")


def test_non_utf8_yaml(map_dir: Path) -> None:
    path = map_dir / "m.yaml"
    path.write_bytes(_yaml_text().encode() + b"# caf\xe9\n")
    _raises(path, "cannot read map YAML")


def test_image_empty(map_dir: Path) -> None:
    (map_dir / "m.pgm").write_bytes(b"")
    path = map_dir / "m.yaml"
    path.write_text(_yaml_text())
    _raises(path, "image 'm.pgm': image file is empty")


def test_image_truncated(map_dir: Path) -> None:
    noise = np.random.default_rng(3).integers(0, 256, size=(64, 64), dtype=np.uint8)
    ok, encoded = cv2.imencode(".png", noise)
    assert ok
    content = encoded.tobytes()
    (map_dir / "m.png").write_bytes(content[: len(content) // 2])
    path = map_dir / "m.yaml"
    path.write_text(_yaml_text(image="m.png"))
    _raises(path, "image 'm.png': cannot decode image")


def test_image_truncated_pgm(map_dir: Path) -> None:
    (map_dir / "m.pgm").write_bytes(b"P5\n10 10\n255\n" + bytes(50))
    path = map_dir / "m.yaml"
    path.write_text(_yaml_text())
    _raises(path, "image 'm.pgm': cannot decode image")


def test_image_garbage(map_dir: Path) -> None:
    (map_dir / "m.pgm").write_bytes(b"this is not an image at all\x00\x01\x02" * 10)
    path = map_dir / "m.yaml"
    path.write_text(_yaml_text())
    _raises(path, "image 'm.pgm': cannot decode image")


def test_image_too_large(map_dir: Path) -> None:
    path = map_dir / "m.yaml"
    path.write_text(_yaml_text())
    with limits.override(cells=11):
        _raises(path, "image 'm.pgm': image of 4x3 pixels is too large")


def test_image_path_is_a_directory(map_dir: Path) -> None:
    (map_dir / "sub.pgm").mkdir()
    path = map_dir / "m.yaml"
    path.write_text(_yaml_text(image="sub.pgm"))
    _raises(path, "image 'sub.pgm' not found")


def test_map_error_is_a_localizer_error() -> None:
    assert issubclass(MapError, LocalizerError)


def test_ascii_pgm_with_low_maxval_is_scaled_once(tmp_path: Path) -> None:
    (tmp_path / "m.pgm").write_bytes(b"P2\n3 1\n100\n0 50 100\n")
    (tmp_path / "m.yaml").write_text(
        "image: m.pgm\nresolution: 0.05\norigin: [0, 0, 0]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n"
    )
    assert load_map(tmp_path / "m.yaml").data.tolist() == [[100, -1, 0]]


def test_integer_too_big_for_a_float_is_a_map_error(tmp_path: Path) -> None:
    (tmp_path / "m.yaml").write_text(
        "image: m.pgm\nresolution: " + "9" * 400 + "\norigin: [0, 0, 0]\nnegate: 0\n"
        "occupied_thresh: 0.65\nfree_thresh: 0.196\n"
    )
    with pytest.raises(MapError, match="m.yaml: 'resolution' must be a number"):
        load_map(tmp_path / "m.yaml")


# --- hostile input: limits first, one line ----------------------------------------------


@pytest.mark.parametrize("kind", ["gray", "rgb", "rgba", "gray_alpha"])
@pytest.mark.parametrize("mode", ["trinary", "scale", "raw"])
def test_banded_occupancy_is_the_same_as_whole(kind: str, mode: str, monkeypatch: pytest.MonkeyPatch) -> None:
    rng = np.random.default_rng(7)
    channels = {"gray": (), "rgb": (3,), "rgba": (4,), "gray_alpha": (2,)}[kind]
    for dtype, top in ((np.uint8, 256), (np.uint16, 65536)):
        img = rng.integers(0, top, size=(37, 23, *channels)).astype(dtype)
        whole = maps.occupancy_from_image(img, False, 0.65, 0.196, mode)
        monkeypatch.setattr(maps, "_ROWS_PER_CHUNK_PIXELS", 50)  # bands of 2 rows
        banded = maps.occupancy_from_image(img, False, 0.65, 0.196, mode)
        monkeypatch.undo()
        assert banded.tobytes() == whole.tobytes()


@pytest.mark.parametrize(
    ("fields", "pattern"),
    [
        ({"resolution": "1.0e+300"}, r"'resolution' must lie in \[0.0001, 100\] m per cell, got 1e\+300"),
        ({"resolution": "1e-300"}, r"'resolution' must lie in \[0.0001, 100\]"),
        ({"origin": "[1e308, 0, 0]"}, r"'origin' x must lie in \[-1e\+07, 1e\+07\] m, got 1e\+308"),
        ({"origin": "[0, -1e300, 0]"}, r"'origin' y must lie in"),
        ({"origin": "[0, 0, 90]"}, r"'origin' yaw must lie in \[-2π, 2π\] rad, got 90.0 \(radians, not degrees\?\)"),
        ({"origin": "[0, 0, .nan]"}, "'origin' must be finite"),
        ({"occupied_thresh": "1e300"}, "need 0 <= free_thresh <="),
        ({"image": '"\\e[31m\\nx.pgm"'}, r"image '\x1b\[31m\nx.pgm' not found"),
    ],
)
def test_absurd_numbers(map_dir: Path, fields: dict[str, str], pattern: str) -> None:
    path = map_dir / "m.yaml"
    path.write_text(_yaml_text(**fields))
    _raises(path, pattern)


def test_alias_bombs_and_big_yaml(map_dir: Path) -> None:
    from tests.test_hostile_files import alias_bomb

    path = map_dir / "m.yaml"
    path.write_text(alias_bomb(9))
    _raises(path, r"not a plain map YAML \(line 3: YAML aliases \(\*a9\) are not allowed\)")
    path.write_text(_yaml_text() + "extra: [" + "1, " * 2000 + "]\n")
    with limits.override(yaml_nodes=1000):
        _raises(path, r"map YAML holds more than 1000 values, over the limit of 1000 \(--max-yaml-nodes\)")
    with limits.override(record_bytes=100):
        _raises(path, r"map YAML file has \d+ bytes, over the limit of 100 bytes \(--max-record-bytes\)")
        with pytest.raises(MapError, match="map YAML of .* characters is too long"):
            maps.parse_map_yaml(path.read_text(), "upload.yaml")
    with limits.override(image_bytes=10), pytest.raises(
        MapError, match=r"m.pgm: image file has \d+ bytes, over the limit of 10 bytes \(--max-image-bytes\)"
    ):
        load_map(path)


def test_headers_are_read_before_decoding(map_dir: Path) -> None:
    from tests.test_hostile_files import blank_png

    path = map_dir / "m.yaml"
    for name, image, pattern in [
        ("h.png", blank_png(10000, 10000), "image of 10000x10000 pixels is too large: 100000000 cells, over"),
        ("h.pgm", b"P5\n100000 100000\n255\n", "image of 100000x100000 pixels is too large"),
        ("h.pgm", b"P5\n4 4\n0\n" + bytes(16), "PGM maxval 0 must lie in 1..65535"),
        ("h.pgm", b"P5\n4 4\n70000\n" + bytes(32), "PGM maxval 70000 must lie in 1..65535"),
        ("h.pgm", b"P6\n4 4\n255\n" + bytes(47), r"PPM truncated: 47 of 48 bytes"),
        ("h.pgm", b"P5\n0 4\n255\n", r"PGM header claims 0x4 pixels"),
        ("h.png", blank_png(4, 4)[:-12], "PNG truncated at byte"),
        ("h.png", blank_png(4, 4)[:-1], "runs past the end"),
        ("h.png", blank_png(4, 4).replace(b"IHDR", b"IHDr"), "PNG does not start with IHDR"),
        ("h.bmp", b"BM" + bytes(12) + b"\x28\x00\x00\x00" + b"\x40\x9c\x00\x00" * 2, "image of 40000x40000"),
        ("h.jpg", b"\xff\xd8\xff\xc0\x00\x11\x08\xff\xff\xff\xff\x01\x01\x11\x00", "image of 65535x65535"),
        ("h.tif", b"II*\x00" + bytes(100), r"cannot decode image \(not a PNG, PGM, PPM, PBM, BMP or JPEG file\)"),
    ]:
        (map_dir / name).write_bytes(image)
        path.write_text(_yaml_text(image=name))
        _raises(path, pattern)


def test_a_bad_png_crc_is_named_and_nothing_is_printed(map_dir: Path, capfd: pytest.CaptureFixture[str]) -> None:
    noise = np.random.default_rng(3).integers(0, 256, size=(32, 32), dtype=np.uint8)
    png = bytearray(cv2.imencode(".png", noise)[1].tobytes())
    png[60] ^= 1
    (map_dir / "m.png").write_bytes(bytes(png))
    path = map_dir / "m.yaml"
    path.write_text(_yaml_text(image="m.png"))
    _raises(path, r"PNG chunk IDAT at byte 33 has a bad CRC")
    from tests.test_hostile_files import png_chunk

    at = bytes(png).index(b"IDAT")
    (length,) = struct.unpack(">I", png[at - 4 : at])
    idat = png_chunk(b"IDAT", bytes(png[at + 4 : at + 4 + length]))
    fixed = bytes(png[: at - 4]) + idat + bytes(png[at + 8 + length :])
    (map_dir / "m.png").write_bytes(fixed)
    _raises(path, r"cannot decode image \(not a valid PNG, or truncated: libpng error: .*\)")
    out, err = capfd.readouterr()
    assert out == "" and err == ""


@pytest.mark.parametrize("suffix", [".bmp", ".jpg", ".ppm"])
def test_other_formats_still_load(tmp_path: Path, suffix: str) -> None:
    img = np.full((6, 9, 3), 254, np.uint8)
    img[2, 3] = 0
    assert cv2.imwrite(str(tmp_path / f"m{suffix}"), img)
    path = tmp_path / "m.yaml"
    path.write_text(_yaml_text(image=f"m{suffix}"))
    grid = load_map(path)
    assert grid.shape == (6, 9) and grid.data[2, 3] == 100


def test_special_and_long_paths(tmp_path: Path) -> None:
    fifo = tmp_path / "f.yaml"
    os.mkfifo(fifo)
    _raises(fifo, "map YAML not found")  # never opened: a FIFO would block
    long = tmp_path / ("x" * 300 + ".yaml")
    with pytest.raises(MapError, match="cannot read map YAML"):
        load_map(long)


@pytest.mark.parametrize(("resolution", "origin", "words"), [
    (1e300, (0.0, 0.0, 0.0), "resolution must lie in"),
    (math.nan, (0.0, 0.0, 0.0), "resolution must be finite"),
    (0.05, (1e300, 0.0, 0.0), "origin x must lie in"),
    (0.05, (0.0, math.inf, 0.0), "origin y must be finite"),
    (0.05, (0.0, 0.0, 90.0), "origin yaw"),
])
def test_a_map_built_in_code_meets_the_yaml_bounds(resolution: float, origin: tuple[float, float, float],
                                                   words: str) -> None:
    with pytest.raises(MapError, match=words):
        OccupancyMap(np.zeros((3, 3), np.int8), resolution, origin)
