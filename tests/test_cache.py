"""The prepared-map cache on disk (issue 12): the same results, corrupt entries rebuilt and
never trusted, bounded size, and never an error when the disk says no."""

import logging
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from localizer.api import localize
from localizer.cache import FORMAT, MapCache
from localizer.prepared import prepare
from localizer.search.bnb import tree_depth
from localizer.search.config import BnbConfig

from .synth import raycast, room_map

ROOT = Path(__file__).resolve().parent.parent


def _fill(prepared):
    depth = tree_depth(prepared, BnbConfig())
    return prepared.pyramid(depth), prepared.free_pyramid(None, depth)


def test_a_cached_map_gives_the_same_field_pyramids_and_result(tmp_path):
    grid = room_map()
    cache = MapCache(tmp_path)
    first = prepare(grid, cache=cache)
    pyr, free = _fill(first)
    folder = cache.folder(first.key)
    assert sorted(p.name for p in folder.iterdir()) == ["field.npz", f"free-all-{pyr.depth}.npz",
                                                         "globloc-entry", f"pyramid-{pyr.depth}.npz"]
    again = prepare(grid, cache=cache)
    np.testing.assert_array_equal(again.field.distance, first.field.distance)
    pyr2, free2 = _fill(again)
    np.testing.assert_array_equal(pyr2.levels, pyr.levels)
    assert (pyr2.outside, pyr2.quantum) == (pyr.outside, pyr.quantum)
    np.testing.assert_array_equal(free2.flat, free.flat)
    scan = raycast(grid, (3.1, 2.4, 0.4), noise=0.01)
    a, b = localize(prepare(grid), [scan]), localize(grid, [scan], cache=cache)
    assert [c.pose for c in a.candidates] == [c.pose for c in b.candidates]
    assert [c.cost for c in a.candidates] == [c.cost for c in b.candidates]


@pytest.mark.parametrize("damage", ["bitflip", "truncate", "empty", "garbage", "other_map"])
def test_a_damaged_entry_is_rebuilt_and_never_trusted(tmp_path, damage, caplog):
    grid = room_map()
    cache = MapCache(tmp_path)
    good = prepare(grid, cache=cache).field.distance.copy()
    path = cache.folder(prepare(grid).key) / "field.npz"
    data = bytearray(path.read_bytes())
    if damage == "bitflip":  # inside the array data: the zip still opens, the checksum does not match
        data[len(data) // 2] ^= 0x10
        path.write_bytes(bytes(data))
    elif damage == "truncate":
        path.write_bytes(bytes(data[: len(data) // 3]))
    elif damage == "empty":
        path.write_bytes(b"")
    elif damage == "garbage":
        path.write_bytes(os.urandom(4096))
    else:  # a valid entry of another map, copied under this key
        other = MapCache(tmp_path / "other")
        p = prepare(room_map(width_m=8.0), cache=other)
        path.write_bytes((other.folder(p.key) / "field.npz").read_bytes())
    with caplog.at_level(logging.WARNING, logger="localizer.cache"):
        rebuilt = prepare(grid, cache=cache)
    np.testing.assert_array_equal(rebuilt.field.distance, good)
    assert "dropping" in caplog.text
    assert cache.load(rebuilt.key, "field") is not None  # written again, whole


def test_the_oldest_entries_go_when_the_cache_is_full(tmp_path):
    cache = MapCache(tmp_path)
    maps = [room_map(width_m=w) for w in (6.0, 7.0, 8.0)]
    keys = []
    for k, grid in enumerate(maps):
        keys.append(prepare(grid, cache=cache).key)
        os.utime(cache.folder(keys[-1]), (1000.0 + k, 1000.0 + k))
    sizes = {key: sum(f.stat().st_size for f in cache.folder(key).iterdir()) for key in keys}
    small = MapCache(tmp_path, max_bytes=sizes[keys[1]] + sizes[keys[2]])
    assert small.evict() == [small.folder(keys[0])]
    assert [p.name for _, _, p in small.entries()] == [f"v{FORMAT}-{keys[1]}", f"v{FORMAT}-{keys[2]}"]


def test_a_cache_that_cannot_be_written_is_skipped(tmp_path, caplog):
    blocker = tmp_path / "not-a-folder"
    blocker.write_text("x")
    with caplog.at_level(logging.WARNING, logger="localizer.cache"):
        prepared = prepare(room_map(), cache=MapCache(blocker))
    assert prepared.field.distance.size and "cannot write" in caplog.text


def test_no_cache_when_the_user_turns_it_off(monkeypatch, tmp_path):
    monkeypatch.setenv("GLOBLOC_NO_CACHE", "1")
    assert MapCache.default() is None
    monkeypatch.setenv("GLOBLOC_NO_CACHE", "0")
    monkeypatch.setenv("GLOBLOC_CACHE_DIR", str(tmp_path))
    assert MapCache.default() == MapCache(tmp_path)


def _globloc(*argv, env):
    return subprocess.run([sys.executable, "-m", "app.cli", *argv], capture_output=True, text=True, cwd=ROOT,
                          env=env, timeout=300)


def test_globloc_prepare_then_localize_reads_the_cache(tmp_path):
    env = {**os.environ, "GLOBLOC_CACHE_DIR": str(tmp_path / "cache")}
    demo = ["--map", "static_maps/intel.yaml", "--scan", "static_maps/intel_scan.yaml", "--json"]
    off = _globloc("localize", *demo, "--no-cache", env=env)
    assert off.returncode == 0 and not (tmp_path / "cache").exists()  # --no-cache writes nothing
    done = _globloc("prepare", "static_maps/intel.yaml", env=env)
    assert done.returncode == 0 and done.stdout.startswith("prepared static_maps/intel.yaml in ")
    entries = list((tmp_path / "cache").iterdir())
    assert len(entries) == 1 and len(list(entries[0].iterdir())) == 4  # three items and the marker
    on = _globloc("localize", *demo, env=env)
    assert on.returncode == 0
    import json

    a, b = json.loads(off.stdout), json.loads(on.stdout)
    assert a["candidates"] == b["candidates"]
    assert b["timing"]["pyramid_s"] < a["timing"]["pyramid_s"] or b["timing"]["pyramid_s"] < 0.05


def test_eviction_removes_only_entries_and_never_the_newest(tmp_path):
    mine = tmp_path / "my-photos"
    mine.mkdir()
    (mine / "a.jpg").write_bytes(b"x" * 100_000)
    cache = MapCache(tmp_path, max_bytes=1)  # smaller than any entry
    p = prepare(room_map(), cache=cache)
    assert mine.exists() and (mine / "a.jpg").exists()
    assert cache.load(p.key, "field") is not None  # the entry just written stays
    older = prepare(room_map(width_m=7.0), cache=cache)
    assert cache.load(older.key, "field") is not None and cache.load(p.key, "field") is None


def test_a_symlink_in_the_cache_is_neither_read_nor_written_through(tmp_path):
    cache = MapCache(tmp_path / "cache")
    key = prepare(room_map()).key
    victim = tmp_path / "victim.txt"
    victim.write_text("keep me")
    cache.folder(key).mkdir(parents=True)
    (cache.folder(key) / "field.npz").symlink_to(victim)
    prepared = prepare(room_map(), cache=cache)
    assert victim.read_text() == "keep me" and prepared.field.distance.size


def test_globloc_prepare_says_so_when_it_cannot_keep_the_map(tmp_path):
    blocker = tmp_path / "afile"
    blocker.write_text("x")
    env = {**os.environ, "GLOBLOC_CACHE_DIR": str(blocker / "cache")}
    done = _globloc("prepare", "static_maps/intel.yaml", env=env)
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert lines[-1].startswith("globloc: error: ") and "could not keep field" in lines[-1]


def test_the_cache_is_optional_without_a_home(monkeypatch):
    monkeypatch.delenv("GLOBLOC_CACHE_DIR", raising=False)
    monkeypatch.delenv("XDG_CACHE_HOME", raising=False)

    def no_home():
        raise RuntimeError("Could not determine home directory.")

    monkeypatch.setattr(Path, "home", staticmethod(no_home))
    assert MapCache.default() is None
    monkeypatch.setenv("GLOBLOC_NO_CACHE", "false")
    monkeypatch.setenv("GLOBLOC_CACHE_DIR", "/tmp/x")
    assert MapCache.default() == MapCache(Path("/tmp/x"))
