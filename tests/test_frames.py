"""Property tests of localizer.frames: every conversion pair, the one rounding rule, maps' pair."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from localizer import frames
from localizer.frames import GridFrame
from localizer.geometry import wrap_angles
from localizer.maps import FREE, OccupancyMap, cell_to_world, world_to_cell

SIZES = [(1, 1), (3, 5), (7, 1), (1, 7), (101, 37), (2, 2)]
YAWS = [0.0, math.pi / 2, math.pi, 3.14, -math.pi / 2, -2.5]
REL = 1e-9
N = 64  # points per example
bounded = settings(max_examples=50, deadline=None, database=None)


@st.composite
def grid_frames(draw: st.DrawFn) -> GridFrame:
    """A frame of an odd size and resolution, at one of the interesting origin yaws."""
    n_rows, n_cols = draw(st.sampled_from(SIZES))
    res = draw(st.floats(0.01, 1.0))
    ox = draw(st.floats(-500.0, 500.0))
    oy = draw(st.floats(-500.0, 500.0))
    yaw = draw(st.sampled_from(YAWS))
    return GridFrame(n_rows, n_cols, res, (ox, oy, yaw))


seeds = st.integers(0, 2**32 - 1)


def _scale(frame: GridFrame) -> float:
    """Size of the numbers a conversion of this frame handles, in metres."""
    ox, oy, _ = frame.origin
    return abs(ox) + abs(oy) + (frame.n_rows + frame.n_cols) * frame.resolution * 3 + 1.0


def _cells(frame: GridFrame, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Fractional cells on the map and up to one map size beyond it."""
    rows = rng.uniform(-frame.n_rows, 2 * frame.n_rows, N)
    cols = rng.uniform(-frame.n_cols, 2 * frame.n_cols, N)
    return rows, cols


def _int_cells(frame: GridFrame, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    rows = rng.integers(-frame.n_rows, 2 * frame.n_rows, N)
    cols = rng.integers(-frame.n_cols, 2 * frame.n_cols, N)
    return rows, cols


# --- cell <-> G ---------------------------------------------------------------------------


@bounded
@given(grid_frames(), seeds)
def test_cell_to_grid_and_back(frame, seed):
    rows, cols = _cells(frame, np.random.default_rng(seed))
    u, v = frames.cell_to_grid(frame, rows, cols)
    back_r, back_c = frames.grid_to_cell(frame, u, v)
    tol = REL * (frame.n_rows + frame.n_cols + 1) * 3
    np.testing.assert_allclose(back_r, rows, rtol=REL, atol=tol)
    np.testing.assert_allclose(back_c, cols, rtol=REL, atol=tol)
    # and G -> cell -> G
    uu, vv = frames.cell_to_grid(frame, back_r, back_c)
    np.testing.assert_allclose(uu, u, rtol=REL, atol=REL * _scale(frame))
    np.testing.assert_allclose(vv, v, rtol=REL, atol=REL * _scale(frame))


@bounded
@given(grid_frames(), seeds)
def test_cell_to_grid_is_the_documented_formula(frame, seed):
    rng = np.random.default_rng(seed)
    rows, cols = _cells(frame, rng)
    down, right = rng.uniform(0, 1, N), rng.uniform(0, 1, N)
    u, v = frames.cell_to_grid(frame, rows, cols, within=(down, right))
    res = frame.resolution
    np.testing.assert_allclose(u, (cols + right) * res, rtol=REL, atol=REL * _scale(frame))
    np.testing.assert_allclose(v, (frame.n_rows - rows - down) * res, rtol=REL, atol=REL * _scale(frame))
    # the default is the centre; the lower-left corner of the lower-left cell is G's origin
    uc, vc = frames.cell_to_grid(frame, rows, cols)
    np.testing.assert_array_equal((uc, vc), frames.cell_to_grid(frame, rows, cols, within=(0.5, 0.5)))
    u0, v0 = frames.cell_to_grid(frame, frame.n_rows - 1, 0, within=(1.0, 0.0))
    assert abs(float(u0)) <= REL * res and abs(float(v0)) <= REL * res


# --- G <-> map ----------------------------------------------------------------------------


@bounded
@given(grid_frames(), seeds)
def test_grid_to_map_and_back(frame, seed):
    rng = np.random.default_rng(seed)
    size = _scale(frame)
    u, v = rng.uniform(-size, size, N), rng.uniform(-size, size, N)
    x, y = frames.grid_to_map(frame, u, v)
    uu, vv = frames.map_to_grid(frame, x, y)
    np.testing.assert_allclose(uu, u, rtol=REL, atol=REL * size)
    np.testing.assert_allclose(vv, v, rtol=REL, atol=REL * size)
    xx, yy = frames.grid_to_map(frame, uu, vv)
    np.testing.assert_allclose(xx, x, rtol=REL, atol=REL * size)
    np.testing.assert_allclose(yy, y, rtol=REL, atol=REL * size)
    # a rigid motion: distances are kept, G's origin lands on the map origin
    d_grid = np.hypot(u[1:] - u[:-1], v[1:] - v[:-1])
    d_map = np.hypot(x[1:] - x[:-1], y[1:] - y[:-1])
    np.testing.assert_allclose(d_map, d_grid, rtol=REL, atol=REL * size)
    ox, oy, oyaw = frame.origin
    assert frames.grid_to_map(frame, 0.0, 0.0) == pytest.approx((ox, oy), abs=1e-12)
    # the u axis points along the origin's yaw
    ex, ey = frames.grid_to_map(frame, 1.0, 0.0)
    assert (ex - ox, ey - oy) == pytest.approx((math.cos(oyaw), math.sin(oyaw)), abs=1e-9)


# --- poses --------------------------------------------------------------------------------


@bounded
@given(grid_frames(), seeds)
def test_poses_round_trip_with_wrapped_yaw(frame, seed):
    rng = np.random.default_rng(seed)
    size = _scale(frame)
    poses = np.column_stack([rng.uniform(-size, size, N), rng.uniform(-size, size, N), rng.uniform(-10, 10, N)])
    poses[:4, 2] = [math.pi, -math.pi, 0.0, 3 * math.pi]
    in_grid = frames.poses_map_to_grid(frame, poses)
    # positions move as points do; the yaw is only shifted by the origin's (no wrap)
    u, v = frames.map_to_grid(frame, poses[:, 0], poses[:, 1])
    np.testing.assert_allclose(in_grid[:, 0], u, rtol=REL, atol=REL * size)
    np.testing.assert_allclose(in_grid[:, 1], v, rtol=REL, atol=REL * size)
    np.testing.assert_array_equal(in_grid[:, 2], poses[:, 2] - frame.origin[2])
    back = frames.poses_grid_to_map(frame, in_grid)
    np.testing.assert_allclose(back[:, :2], poses[:, :2], rtol=REL, atol=REL * size)
    # back in the map frame the yaw is wrapped, and the same angle as before
    assert np.all((back[:, 2] >= -math.pi) & (back[:, 2] <= math.pi))
    np.testing.assert_allclose(wrap_angles(back[:, 2] - poses[:, 2]), 0.0, atol=1e-9)
    np.testing.assert_allclose(np.cos(back[:, 2]), np.cos(poses[:, 2]), atol=1e-9)
    np.testing.assert_allclose(np.sin(back[:, 2]), np.sin(poses[:, 2]), atol=1e-9)


@bounded
@given(grid_frames(), seeds)
def test_grid_poses_to_map_and_back(frame, seed):
    rng = np.random.default_rng(seed)
    size = _scale(frame)
    poses = np.column_stack([rng.uniform(-size, size, N), rng.uniform(-size, size, N), rng.uniform(-4, 4, N)])
    in_map = frames.poses_grid_to_map(frame, poses)
    x, y = frames.grid_to_map(frame, poses[:, 0], poses[:, 1])
    np.testing.assert_array_equal(in_map[:, 0], x)
    np.testing.assert_array_equal(in_map[:, 1], y)
    back = frames.poses_map_to_grid(frame, in_map)
    np.testing.assert_allclose(back[:, :2], poses[:, :2], rtol=REL, atol=REL * size)
    np.testing.assert_allclose(wrap_angles(back[:, 2] - poses[:, 2]), 0.0, atol=1e-9)


def test_single_pose_is_accepted_and_gives_rows():
    frame = GridFrame(3, 5, 0.1, (1.0, 2.0, math.pi / 2))
    one = frames.poses_map_to_grid(frame, np.array([1.0, 2.0, math.pi / 2]))
    assert one.shape == (1, 3)
    np.testing.assert_allclose(one, [[0.0, 0.0, 0.0]], atol=1e-12)
    assert one.flags.c_contiguous
    np.testing.assert_allclose(frames.poses_grid_to_map(frame, one), [[1.0, 2.0, math.pi / 2]], atol=1e-12)


def test_wrapped_yaw_is_never_minus_pi():
    frame = GridFrame(1, 1, 1.0, (0.0, 0.0, 0.0))
    yaw = np.nextafter(math.pi, 4.0)
    out = frames.poses_grid_to_map(frame, np.array([[0.0, 0.0, yaw]]))[0, 2]
    assert -math.pi < out <= math.pi


# --- the one rounding rule ----------------------------------------------------------------


@bounded
@given(grid_frames(), seeds)
def test_cell_centres_map_to_their_own_cell(frame, seed):
    rows, cols = _int_cells(frame, np.random.default_rng(seed))
    u, v = frames.cell_to_grid(frame, rows, cols)
    got_r, got_c = frames.cell_containing(frame, u, v)
    np.testing.assert_array_equal(got_r, rows)
    np.testing.assert_array_equal(got_c, cols)
    assert got_r.dtype == np.int64 and got_c.dtype == np.int64
    # through the map frame too
    x, y = frames.grid_to_map(frame, u, v)
    got_r, got_c = frames.cell_containing(frame, *frames.map_to_grid(frame, x, y))
    np.testing.assert_array_equal(got_r, rows)
    np.testing.assert_array_equal(got_c, cols)


@bounded
@given(grid_frames(), seeds, st.floats(1e-6, 1 - 1e-6), st.floats(1e-6, 1 - 1e-6))
def test_points_strictly_inside_a_cell_map_to_it(frame, seed, down, right):
    rng = np.random.default_rng(seed)
    rows, cols = _int_cells(frame, rng)
    downs = np.concatenate([[down], rng.uniform(1e-6, 1 - 1e-6, N - 1)])
    rights = np.concatenate([[right], rng.uniform(1e-6, 1 - 1e-6, N - 1)])
    u, v = frames.cell_to_grid(frame, rows, cols, within=(downs, rights))
    got_r, got_c = frames.cell_containing(frame, u, v)
    np.testing.assert_array_equal(got_r, rows)
    np.testing.assert_array_equal(got_c, cols)


@bounded
@given(grid_frames(), seeds)
def test_cell_edges_belong_to_the_cell_above_and_right(frame, seed):
    """``within=(a, b)``, a in (0, 1] down, b in [0, 1) right, lands in the cell.

    A point on a cell edge belongs to the cell above/right of it in G: the left edge
    (b = 0) to the cell, the bottom edge (a = 1) to the cell, the top edge (a = 0) to the
    cell above.
    """
    rng = np.random.default_rng(seed)
    rows, cols = _int_cells(frame, rng)
    # a power-of-two cell: edges at u = c res and v = k res are exact in floating point (at
    # any other resolution c res / res may round below c, and the edge falls to the left)
    res = 0.25 * 2.0 ** int(rng.integers(-3, 3))
    exact = GridFrame(frame.n_rows, frame.n_cols, res, frame.origin)
    downs = rng.choice([1.0, 0.5, 0.25, 0.75], N)
    rights = rng.choice([0.0, 0.5, 0.25, 0.75], N)
    u, v = frames.cell_to_grid(exact, rows, cols, within=(downs, rights))
    got_r, got_c = frames.cell_containing(exact, u, v)
    np.testing.assert_array_equal(got_r, rows)
    np.testing.assert_array_equal(got_c, cols)
    u, v = frames.cell_to_grid(exact, rows, cols, within=(np.zeros(N), rights))
    got_r, _ = frames.cell_containing(exact, u, v)
    np.testing.assert_array_equal(got_r, rows - 1)


@bounded
@given(grid_frames(), seeds)
def test_any_point_lies_within_half_a_cell_of_its_cells_centre(frame, seed):
    rng = np.random.default_rng(seed)
    size = _scale(frame)
    u, v = rng.uniform(-size, size, N), rng.uniform(-size, size, N)
    rows, cols = frames.cell_containing(frame, u, v)
    cu, cv = frames.cell_to_grid(frame, rows, cols)
    half = frame.resolution / 2 * (1 + 1e-9) + REL * size
    assert np.all(np.abs(u - cu) <= half) and np.all(np.abs(v - cv) <= half)
    # and the rule agrees with rounding the fractional cell wherever it is not on an edge
    fr, fc = frames.grid_to_cell(frame, u, v)
    off_edge = (np.abs(fr - np.floor(fr) - 0.5) > 1e-6) & (np.abs(fc - np.floor(fc) - 0.5) > 1e-6)
    np.testing.assert_array_equal(rows[off_edge], np.round(fr[off_edge]).astype(np.int64))
    np.testing.assert_array_equal(cols[off_edge], np.round(fc[off_edge]).astype(np.int64))


@bounded
@given(grid_frames(), seeds)
def test_on_map_is_the_index_range(frame, seed):
    rows, cols = _int_cells(frame, np.random.default_rng(seed))
    want = [0 <= r < frame.n_rows and 0 <= c < frame.n_cols for r, c in zip(rows, cols, strict=True)]
    np.testing.assert_array_equal(frames.on_map(frame, rows, cols), want)


def test_frame_shape_and_the_docstring_example():
    frame = GridFrame(n_rows=4, n_cols=6, resolution=0.5, origin=(10.0, 20.0, 0.0))
    assert frame.shape == (4, 6)
    assert frames.cell_to_grid(frame, 0, 0) == (0.25, 1.75)
    assert frames.grid_to_map(frame, *frames.cell_to_grid(frame, 0, 0)) == (10.25, 21.75)
    rows, cols = frames.cell_containing(frame, np.array([0.25, 2.0]), np.array([1.75, 0.0]))
    assert rows.tolist() == [0, 3] and cols.tolist() == [0, 4]


# --- maps' pair is the composition --------------------------------------------------------


@bounded
@given(grid_frames(), seeds)
def test_maps_cell_world_pair_is_the_composition(frame, seed):
    rng = np.random.default_rng(seed)
    grid = OccupancyMap(np.full(frame.shape, FREE, np.int8), frame.resolution, frame.origin)
    assert grid.frame == frame
    rows, cols = _cells(frame, rng)
    world = cell_to_world(grid, rows, cols)
    x, y = frames.grid_to_map(frame, *frames.cell_to_grid(frame, rows, cols))
    np.testing.assert_array_equal(world, np.stack([x, y], axis=-1))
    # the formula the maps module had before `frames`
    ox, oy, oyaw = frame.origin
    u = (cols + 0.5) * frame.resolution
    v = (frame.n_rows - rows - 0.5) * frame.resolution
    c, s = math.cos(oyaw), math.sin(oyaw)
    np.testing.assert_allclose(world[:, 0], ox + c * u - s * v, rtol=REL, atol=REL * _scale(frame))
    np.testing.assert_allclose(world[:, 1], oy + s * u + c * v, rtol=REL, atol=REL * _scale(frame))
    back_r, back_c = world_to_cell(grid, world)
    want_r, want_c = frames.grid_to_cell(frame, *frames.map_to_grid(frame, world[:, 0], world[:, 1]))
    np.testing.assert_array_equal(back_r, want_r)
    np.testing.assert_array_equal(back_c, want_c)
    tol = REL * (frame.n_rows + frame.n_cols + 1) * 3 + REL * _scale(frame) / frame.resolution
    np.testing.assert_allclose(back_r, rows, rtol=REL, atol=tol)
    np.testing.assert_allclose(back_c, cols, rtol=REL, atol=tol)
