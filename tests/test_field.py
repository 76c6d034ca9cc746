import math

import numpy as np
import pytest
import scipy.ndimage as ndi

from localizer.errors import ConfigError, MapError
from localizer.field import build_field
from localizer.kernels.common import _sample
from localizer.kernels.edt import squared_distances
from localizer.maps import FREE, OCCUPIED, UNKNOWN, OccupancyMap, cell_to_world


def test_edt_is_exact_against_scipy_and_unknown_is_not_occupied():
    rng = np.random.default_rng(3)
    data = rng.choice([FREE, OCCUPIED, UNKNOWN], size=(40, 55), p=[0.7, 0.05, 0.25]).astype(np.int8)
    grid = OccupancyMap(data, 0.05, (1.0, -2.0, 0.3))
    f = build_field(grid, pad_m=0.5)
    expected = ndi.distance_transform_edt(~np.pad(data == OCCUPIED, f.pad)) * 0.05
    np.testing.assert_allclose(f.distance, expected, atol=1e-6)
    assert f.pad == 10


@pytest.mark.parametrize("shape", [(1, 1), (1, 9), (9, 1), (5, 130), (130, 5), (61, 47)])
@pytest.mark.parametrize("share", [0.001, 0.05, 0.5, 1.0])
def test_squared_distances_are_the_exact_integers(shape, share):
    rng = np.random.default_rng(shape[0] * 1000 + shape[1])
    obstacle = rng.random(shape) < share
    obstacle.flat[rng.integers(obstacle.size)] = True
    expected = np.round(ndi.distance_transform_edt(~obstacle) ** 2)
    np.testing.assert_array_equal(squared_distances(obstacle), expected)


def test_the_field_is_the_same_on_every_call():
    """OpenCV's precise EDT differed in the last float32 bit between calls on one image."""
    rng = np.random.default_rng(1)
    data = rng.choice([FREE, OCCUPIED, UNKNOWN], size=(23, 31), p=[0.7, 0.1, 0.2]).astype(np.int8)
    grid = OccupancyMap(data, 0.1, (0.0, 0.0, 0.0))
    first = build_field(grid).distance
    for _ in range(20):
        assert np.array_equal(build_field(grid).distance, first)


def test_padding_keeps_field_smooth_beyond_map_edge():
    data = np.zeros((5, 5), np.int8)
    data[:, 4] = OCCUPIED  # wall on the right edge
    f = build_field(OccupancyMap(data, 1.0, (0.0, 0.0, 0.0)), pad_m=3.0)
    row = f.distance[f.pad + 2]
    # beyond the wall the distance keeps growing 1, 2, 3 cells, no cliff
    np.testing.assert_allclose(row[f.pad + 4 : f.pad + 8], [0, 1, 2, 3])


def test_bilinear_sample_hits_cell_centres_and_interpolates():
    data = np.zeros((5, 5), np.int8)
    data[2, 2] = OCCUPIED
    grid = OccupancyMap(data, 0.5, (0.0, 0.0, 0.0))
    f = build_field(grid, pad_m=1.0)
    def sample(u, v):
        return _sample(f.view(), u, v)
    # centre of the occupied cell (row 2, col 2) in the grid frame
    centre = cell_to_world(grid, np.array([2]), np.array([2]))[0]
    assert sample(*centre) == pytest.approx(0.0)
    assert sample(centre[0] + 0.5, centre[1]) == pytest.approx(0.5)
    assert sample(centre[0] + 0.25, centre[1]) == pytest.approx(0.25)
    assert sample(100.0, 100.0) == f.outside
    assert sample(math.nan, 0.0) == f.outside


def test_map_without_obstacles_is_rejected():
    grid = OccupancyMap(np.zeros((4, 4), np.int8), 0.05, (0, 0, 0), source="empty.yaml")
    with pytest.raises(MapError, match="empty.yaml: map has no occupied cells"):
        build_field(grid)


def test_bad_padding_is_rejected():
    data = np.zeros((4, 4), np.int8)
    data[0, 0] = OCCUPIED
    with pytest.raises(ConfigError, match="pad_m"):
        build_field(OccupancyMap(data, 0.05, (0, 0, 0)), pad_m=math.nan)


def test_tiny_resolution_cannot_blow_up_the_padding():
    data = np.zeros((4, 4), np.int8)
    data[0, 0] = OCCUPIED
    with pytest.raises(MapError, match="tiny.yaml: .*too large a distance field"):
        build_field(OccupancyMap(data, 1e-4, (0, 0, 0), source="tiny.yaml"))
