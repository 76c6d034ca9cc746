"""Tests of localizer.prepared: pyramids built once and kept, allowed cells, identity, threads."""

from __future__ import annotations

import contextlib
import dataclasses
import math
import threading
import time

import numpy as np
import pytest

from localizer import prepared as prepared_mod
from localizer.api import localize, refine_pose
from localizer.errors import LocalizerError
from localizer.field import build_field
from localizer.maps import FREE, OCCUPIED, UNKNOWN, OccupancyMap
from localizer.prepared import FREE_PYRAMIDS_KEPT, PreparedMap, map_content_hash, prepare
from localizer.pyramid import build_pyramid, free_pyramid
from localizer.settings import Settings

from .synth import raycast, room_map


def _random_map(origin=(0.0, 0.0, 0.0), shape=(23, 31), res=0.1, seed=1):
    rng = np.random.default_rng(seed)
    data = rng.choice([FREE, OCCUPIED, UNKNOWN], size=shape, p=[0.7, 0.1, 0.2]).astype(np.int8)
    return OccupancyMap(data, res, origin)


# --- pyramids built once ------------------------------------------------------------------


def test_each_pyramid_is_built_once_and_kept():
    p = prepare(_random_map(), pad_m=0.3)
    assert not p.has_pyramid(3)
    first = p.pyramid(3)
    assert p.has_pyramid(3) and not p.has_pyramid(4)
    assert p.pyramid(3) is first
    other = p.pyramid(4)
    assert other is not first and p.has_pyramid(4) and p.pyramid(3) is first
    np.testing.assert_array_equal(first.levels, build_pyramid(p.field, 3).levels)
    assert first.depth == 3 and other.depth == 4


def test_free_pyramids_are_kept_for_the_last_few_regions():
    p = prepare(_random_map(), pad_m=0.3)
    regions = [None] + [(0.0, 0.0, 0.5 + 0.3 * i, 2.0) for i in range(FREE_PYRAMIDS_KEPT + 1)]
    first = p.free_pyramid(regions[0], 3)
    assert p.free_pyramid(regions[0], 3) is first
    np.testing.assert_array_equal(first.flat, free_pyramid(p.allowed(None), 3).flat)
    assert p.free_pyramid(regions[0], 2) is not first  # the depth is part of the key
    kept = {}
    for region in regions[1:]:
        kept[region] = p.free_pyramid(region, 3)
        assert len(p._free) <= FREE_PYRAMIDS_KEPT
    # the oldest went; the newest are the same objects
    assert p.free_pyramid(regions[0], 3) is not first
    for region in regions[-(FREE_PYRAMIDS_KEPT - 1) :]:
        assert p.free_pyramid(region, 3) is kept[region]
    # least recently *used* goes first: touching an entry keeps it
    p2 = prepare(_random_map(), pad_m=0.3)
    a = p2.free_pyramid(regions[1], 3)
    for region in regions[2 : 1 + FREE_PYRAMIDS_KEPT]:
        p2.free_pyramid(region, 3)
    assert p2.free_pyramid(regions[1], 3) is a  # touched: now the newest
    p2.free_pyramid(regions[0], 3)  # one more: regions[2] goes
    assert p2.free_pyramid(regions[1], 3) is a
    assert len(p2._free) == FREE_PYRAMIDS_KEPT


def _ask_at_once(ask):
    """Call ``ask`` from two threads released together; returns both results."""
    start = threading.Barrier(2)
    got = [None, None]

    def run(k):
        start.wait()
        got[k] = ask()

    threads = [threading.Thread(target=run, args=(k,)) for k in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=30)
    return got


def test_two_threads_build_one_pyramid_once(monkeypatch):
    built = []

    def slow_build(field, depth):
        built.append(depth)
        time.sleep(0.2)  # long enough for the other thread to ask meanwhile
        return build_pyramid(field, depth)

    monkeypatch.setattr(prepared_mod, "build_pyramid", slow_build)
    p = prepare(_random_map(), pad_m=0.3)
    got = _ask_at_once(lambda: p.pyramid(3))
    assert built == [3]
    assert got[0] is got[1] is not None


def test_two_threads_build_one_free_pyramid_once(monkeypatch):
    built = []
    both_in = threading.Barrier(2, timeout=1.0)

    def racing_build(allowed, depth):
        built.append(depth)
        with contextlib.suppress(threading.BrokenBarrierError):
            both_in.wait()  # returns only if the other thread builds at the same time
        return free_pyramid(allowed, depth)

    monkeypatch.setattr(prepared_mod, "free_pyramid", racing_build)
    p = prepare(_random_map(), pad_m=0.3)
    got = _ask_at_once(lambda: p.free_pyramid(None, 3))
    assert built == [3]
    assert got[0] is got[1]


# --- allowed cells ------------------------------------------------------------------------


def _allowed_per_cell(grid, region):
    """Each cell on its own: free, and its centre inside ``region`` (edges included)."""
    n_rows, n_cols = grid.shape
    ox, oy, oyaw = grid.origin
    c, s = math.cos(oyaw), math.sin(oyaw)
    out = np.zeros((n_rows, n_cols), bool)
    for r in range(n_rows):
        for col in range(n_cols):
            u = (col + 0.5) * grid.resolution
            v = (n_rows - r - 0.5) * grid.resolution
            x, y = ox + c * u - s * v, oy + s * u + c * v
            inside = region is None or (region[0] <= x <= region[2] and region[1] <= y <= region[3])
            out[r, col] = grid.data[r, col] == FREE and inside
    return out


@pytest.mark.parametrize("origin", [(0.0, 0.0, 0.0), (1.5, -2.0, 2.5)])
def test_allowed_equals_a_per_cell_computation(origin):
    grid = _random_map(origin)
    p = prepare(grid, pad_m=0.3)
    xs = [origin[0] + dx for dx in (-3.5, -1.2, 0.0, 0.65, 1.3, 3.2)]
    ys = [origin[1] + dy for dy in (-3.1, -0.9, 0.0, 0.55, 1.7, 2.6)]
    regions = [None, (xs[0], ys[0], xs[-1], ys[-1]), (xs[2], ys[2], xs[4], ys[4]), (xs[1], ys[3], xs[3], ys[5]),
               (100.0, 100.0, 101.0, 101.0)]
    # a region edge through a row of cell centres: centres on the edge are inside
    edge = (origin[0] + 0.05, origin[1] + 0.05, origin[0] + 1.05, origin[1] + 1.05)
    regions.append(edge)
    for region in regions:
        got = p.allowed(region)
        assert got.dtype == bool and got.shape == grid.shape
        np.testing.assert_array_equal(got, _allowed_per_cell(grid, region), err_msg=str(region))
    assert not p.allowed((100.0, 100.0, 101.0, 101.0)).any()
    n_free = int(p.allowed(None).sum())
    assert n_free == int((grid.data == FREE).sum())
    assert any(0 < int(p.allowed(r).sum()) < n_free for r in regions)  # some region cuts the map


def test_allowed_is_a_copy():
    p = prepare(_random_map(), pad_m=0.3)
    mask = p.allowed(None)
    mask[:] = False
    assert p.allowed(None).any() and p.field.free.any()


# --- identity -----------------------------------------------------------------------------


def test_content_hash_follows_what_a_search_reads():
    grid = _random_map((1.0, 2.0, 0.5))
    h = map_content_hash(grid)
    assert len(h) == 64 and h == map_content_hash(dataclasses.replace(grid, data=grid.data.copy()))
    assert prepare(grid).content_hash == h
    # not what it does not read
    assert map_content_hash(dataclasses.replace(grid, source="elsewhere.yaml")) == h
    assert map_content_hash(dataclasses.replace(grid, extra={"note": 1})) == h
    changed = []
    for r, c in [(0, 0), (11, 17), (22, 30)]:
        for value in {FREE, OCCUPIED, UNKNOWN} - {int(grid.data[r, c])}:
            data = grid.data.copy()
            data[r, c] = value
            changed.append(dataclasses.replace(grid, data=data))
    changed += [
        dataclasses.replace(grid, resolution=0.1000001),
        dataclasses.replace(grid, origin=(1.0 + 1e-9, 2.0, 0.5)),
        dataclasses.replace(grid, origin=(1.0, 2.0 - 1e-9, 0.5)),
        dataclasses.replace(grid, origin=(1.0, 2.0, 0.5 + 1e-12)),
        dataclasses.replace(grid, mode="raw"),
        dataclasses.replace(grid, mode="scale"),
        dataclasses.replace(grid, data=grid.data.reshape(31, 23)),  # same bytes, other shape
    ]
    hashes = [map_content_hash(g) for g in changed]
    assert h not in hashes
    assert len(set(hashes)) == len(hashes)


def test_key_holds_the_content_and_the_padding():
    grid = _random_map()
    a, b = prepare(grid, pad_m=0.3), prepare(grid, pad_m=0.5)
    assert a.content_hash == b.content_hash and a.key != b.key
    assert a.key == prepare(grid, pad_m=0.3).key and a.content_hash in a.key
    assert a.frame == grid.frame and a.field.pad == 3 and b.field.pad == 5


def test_prepare_needs_an_occupancy_map():
    grid = _random_map()
    with pytest.raises(LocalizerError, match="OccupancyMap"):
        prepare(build_field(grid))  # type: ignore[arg-type]


# --- a prepared map searches as the bare map ----------------------------------------------


def _same(a, b):
    """Two `Hypotheses` equal bit for bit (timing aside)."""
    assert len(a.candidates) == len(b.candidates)
    for x, y in zip(a.candidates, b.candidates, strict=True):
        assert x.pose == y.pose and x.cost == y.cost and x.inlier_fraction == y.inlier_fraction
        assert x.probability == y.probability or (math.isnan(x.probability) and math.isnan(y.probability))
        assert x.covariance_ok == y.covariance_ok and x.covariance_note == y.covariance_note
        assert (x.covariance is None) == (y.covariance is None)
        if x.covariance is not None:
            np.testing.assert_array_equal(x.covariance, y.covariance)
    assert a.ambiguous == b.ambiguous and a.ambiguity_note == b.ambiguity_note
    assert a.stats == b.stats and a.n_points == b.n_points


@pytest.mark.parametrize("method", ["bnb", "grid"])
def test_search_on_a_prepared_map_equals_the_bare_map(method):
    grid = room_map(width_m=5.0, height_m=4.0)
    scan = raycast(grid, (2.6, 2.4, 0.4), n_beams=120, noise=0.01)
    settings = Settings.from_options(method=method, top_k=3)
    bare = localize(grid, [scan], settings)
    p = prepare(grid)
    first = localize(p, [scan], settings)
    again = localize(p, [scan], settings)  # the pyramids now come from the prepared map
    _same(bare, first)
    _same(bare, again)
    if method == "bnb":
        depth = next(d for d in range(1, 13) if p.has_pyramid(d))
        assert p.pyramid(depth) is p.pyramid(depth)
        assert again.timing["pyramid_s"] == 0.0
    guess = (2.7, 2.3, 0.5)
    a, b = refine_pose(grid, [scan], guess, settings), refine_pose(p, [scan], guess, settings)
    assert a.pose == b.pose and a.cost == b.cost
    np.testing.assert_array_equal(a.covariance, b.covariance)


def test_prepared_map_is_what_localize_prepares():
    grid = _random_map()
    p = prepare(grid)
    assert isinstance(p, PreparedMap)
    np.testing.assert_array_equal(p.field.distance, build_field(grid).distance)
    assert p.grid is grid and p.frame == p.field.frame
