"""Hostile cache folders (issue 19, items 4, 5, 6, 9 and 10): the cache deletes only what it
wrote, never hangs on a special file, never inflates a bomb, refuses entries whose checksum
holds but whose contents do not, and costs at most one line when it cannot save.

Every hostile entry is built here, under ``tmp_path``.
"""

import io
import os
import subprocess
import sys
import tracemalloc
import zipfile
from pathlib import Path

import numpy as np
import pytest

from localizer import limits
from localizer.api import localize
from localizer.cache import FORMAT, MapCache
from localizer.prepared import prepare
from localizer.search.bnb import tree_depth
from localizer.search.config import BnbConfig

from .synth import raycast, room_map

ROOT = Path(__file__).resolve().parent.parent
MARKER = "globloc-entry"  # localizer.cache.MARKER (spelled out: the test must fail on the code before it)


def _depth(prepared):
    return tree_depth(prepared, BnbConfig())


# --- item 4: eviction deletes only what the cache can prove it wrote ---------------------------


@pytest.mark.parametrize("suffix", ["\n", ""])
def test_eviction_never_deletes_a_folder_without_the_marker(tmp_path, suffix):
    """A folder named like an entry (also one with a trailing newline, which "$" matched) is not one."""
    foreign = tmp_path / (f"v{FORMAT}-{'0' * 64}-pad2.0" + suffix)
    foreign.mkdir()
    (foreign / "field.npz").write_bytes(b"x" * 50_000)  # even with an item's name inside
    cache = MapCache(tmp_path, max_bytes=1)
    prepare(room_map(), cache=cache)
    prepare(room_map(width_m=7.0), cache=cache)  # evicts the first entry, never the foreign folder
    assert (foreign / "field.npz").read_bytes() == b"x" * 50_000
    assert foreign not in [p for _, _, p in cache.entries()]


def test_eviction_keeps_what_a_user_put_inside_an_entry(tmp_path):
    cache = MapCache(tmp_path, max_bytes=1)
    first = prepare(room_map(), cache=cache)
    folder = cache.folder(first.key)
    assert (folder / MARKER).read_text() == folder.name
    (folder / "notes.txt").write_text("mine")
    prepare(room_map(width_m=7.0), cache=cache)
    assert cache.load(first.key, "field") is None  # the cache's own files went ...
    assert (folder / "notes.txt").read_text() == "mine"  # ... the user's stayed, and so did the folder
    assert sorted(p.name for p in folder.iterdir()) == ["notes.txt"]


def test_a_marker_of_another_name_is_no_proof(tmp_path):
    cache = MapCache(tmp_path, max_bytes=1)
    first = prepare(room_map(), cache=cache)
    folder = cache.folder(first.key)
    (folder / MARKER).write_text("v1-somewhere-else")
    assert folder not in [p for _, _, p in cache.entries()]


# --- item 5: a FIFO inside an entry --------------------------------------------------------------


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="no FIFOs here")
def test_a_fifo_in_an_entry_is_a_miss_not_a_hang(tmp_path):
    code = (
        "import os, sys\n"
        "from pathlib import Path\n"
        "sys.path.insert(0, '.')\n"
        "from localizer.cache import MapCache\n"
        "from localizer.prepared import prepare\n"
        "from tests.synth import room_map\n"
        f"cache = MapCache(Path({str(tmp_path)!r}))\n"
        "key = prepare(room_map()).key\n"
        "cache.folder(key).mkdir(parents=True)\n"
        "os.mkfifo(cache.folder(key) / 'field.npz')\n"
        "p = prepare(room_map(), cache=cache)\n"
        "assert p.field.distance.size and cache.load(key, 'field') is None\n"
        "print('ok')\n"
    )
    done = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0 and done.stdout.strip() == "ok", done.stderr
    assert done.stderr.count("\n") <= 1  # at most one warning line


# --- item 6: a zip bomb in the cache ----------------------------------------------------------------


def _bomb(path: Path, inflated: int) -> None:
    """An .npz of one float64 array of zeros, ``inflated`` bytes once inflated (a few kB on disk)."""
    header = io.BytesIO()
    np.lib.format.write_array_header_1_0(header, {"descr": "<f8", "fortran_order": False,
                                                  "shape": (inflated // 8,)})
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zf, zf.open("distance.npy", "w", force_zip64=True) as m:
        m.write(header.getvalue())
        zeros = bytes(1 << 20)
        for _ in range(inflated >> 20):
            m.write(zeros)


def test_a_zip_bomb_in_the_cache_is_refused_before_inflating(tmp_path):
    previous = limits.active()
    limits.configure(cells=1_000_000)  # an item may inflate to 9 MB
    try:
        cache = MapCache(tmp_path)
        key = prepare(room_map()).key
        cache.folder(key).mkdir(parents=True)
        path = cache.folder(key) / "field.npz"
        _bomb(path, 64 << 20)
        assert path.stat().st_size < 1 << 20
        tracemalloc.start()
        try:
            assert cache.load(key, "field") is None
            _, peak = tracemalloc.get_traced_memory()
        finally:
            tracemalloc.stop()
        assert peak < 4 << 20, peak
    finally:
        limits.configure(previous)


def test_an_array_header_larger_than_its_member_is_refused(tmp_path):
    """A member that declares few bytes but whose .npy header asks for a huge array."""
    header = io.BytesIO()
    np.lib.format.write_array_header_1_0(header, {"descr": "<f8", "fortran_order": False, "shape": (1 << 40,)})
    path = tmp_path / "x.npz"
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr("distance.npy", header.getvalue() + bytes(64))
    from localizer.cache import read_npz

    with pytest.raises(ValueError, match="bytes in a member"):
        read_npz(path, 1 << 20)


# --- item 10: a valid checksum over wrong contents -----------------------------------------------


def _bad_items(prepared, depth):
    rows, cols = prepared.field.distance.shape
    free = prepared.free_pyramid(None, depth)
    good_free = {"flat": free.flat, "offsets": free.offsets, "widths": free.widths, "heights": free.heights}
    return {
        "nan field": ("field", {"distance": np.full((rows, cols), np.nan)}),
        "inf field": ("field", {"distance": np.full((rows, cols), np.inf)}),
        "negative field": ("field", {"distance": -np.ones((rows, cols))}),
        "field of floats32": ("field", {"distance": np.ones((rows, cols), np.float32)}),
        "field of one dimension": ("field", {"distance": np.ones(rows * cols)}),
        "field of another name": ("field", {"other": np.ones((rows, cols))}),
        "pyramid without levels": (f"pyramid-{depth}", {"scalars": np.array([1.0, 0.1])}),
        "pyramid of floats": (f"pyramid-{depth}", {"levels": np.zeros((depth, rows, cols)),
                                                    "scalars": np.array([1.0, 0.1])}),
        "pyramid of a NaN quantum": (f"pyramid-{depth}", {"levels": np.zeros((depth, rows, cols), np.uint8),
                                                           "scalars": np.array([1.0, np.nan])}),
        "pyramid of one scalar": (f"pyramid-{depth}", {"levels": np.zeros((depth, rows, cols), np.uint8),
                                                        "scalars": np.array([1.0])}),
        "free pyramid of wrong offsets": (f"free-all-{depth}", {**good_free, "offsets": good_free["offsets"] * 2}),
        "free pyramid of 2-D flat": (f"free-all-{depth}", {**good_free, "flat": good_free["flat"][None, :]}),
        "free pyramid of float sizes": (f"free-all-{depth}", {**good_free, "widths": good_free["widths"] * 1.0}),
    }


BAD = ["nan field", "inf field", "negative field", "field of floats32", "field of one dimension",
       "field of another name", "pyramid without levels", "pyramid of floats", "pyramid of a NaN quantum",
       "pyramid of one scalar", "free pyramid of wrong offsets", "free pyramid of 2-D flat",
       "free pyramid of float sizes"]


@pytest.mark.parametrize("bad", BAD)
def test_a_checksummed_entry_of_wrong_contents_is_a_miss(tmp_path, bad, caplog):
    grid = room_map()
    clean = prepare(grid)
    depth = _depth(clean)
    item, arrays = _bad_items(clean, depth)[bad]
    cache = MapCache(tmp_path)
    assert cache.save(clean.key, item, arrays)  # saved with a valid checksum
    assert cache.load(clean.key, item) is None  # but refused when read
    assert cache.save(clean.key, item, arrays)
    prepared = prepare(grid, cache=cache)
    np.testing.assert_array_equal(prepared.field.distance, clean.field.distance)
    scan = raycast(grid, (3.1, 2.4, 0.4), noise=0.01)
    got = localize(prepared, [scan])
    want = localize(clean, [scan])
    assert [c.pose for c in got.candidates] == [c.pose for c in want.candidates]
    warnings = [r for r in caplog.records if r.name == "localizer.cache"]
    assert len(warnings) <= 1


# --- item 9: a cache that cannot save costs one line at most --------------------------------------


def _globloc(*argv, env, **kw):
    return subprocess.run([sys.executable, "-m", "app.cli", *argv], capture_output=True, text=True, cwd=ROOT,
                          env=env, timeout=300, **kw)


def _bad_caches(tmp_path):
    blocker = tmp_path / "afile"
    blocker.write_text("x")
    (tmp_path / "loop_a").symlink_to(tmp_path / "loop_b")
    (tmp_path / "loop_b").symlink_to(tmp_path / "loop_a")
    caches = {"under a file": blocker / "cache", "a symlink loop": tmp_path / "loop_a"}
    if Path("/dev/full").exists():
        caches["a device"] = Path("/dev/full")
    return caches


def test_prepare_with_a_cache_that_cannot_save_says_one_line(tmp_path):
    for what, root in _bad_caches(tmp_path).items():
        done = _globloc("prepare", "static_maps/intel.yaml", env={**os.environ, "GLOBLOC_CACHE_DIR": str(root)})
        assert done.returncode == 2, (what, done.stderr)
        lines = done.stderr.splitlines()
        assert len(lines) == 1 and lines[0].startswith("globloc: error: ") and "could not keep" in lines[0], \
            (what, done.stderr)


def test_localize_with_a_cache_that_cannot_save_goes_on_with_one_warning(tmp_path):
    demo = ["--map", "static_maps/intel.yaml", "--scan", "static_maps/intel_scan.yaml", "--json"]
    for what, root in _bad_caches(tmp_path).items():
        done = _globloc("localize", *demo, env={**os.environ, "GLOBLOC_CACHE_DIR": str(root)})
        assert done.returncode == 0, (what, done.stderr)
        lines = done.stderr.splitlines()
        assert len(lines) <= 1 and all(line.startswith("globloc: warning: ") for line in lines), (what, lines)


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="no /dev/full here")
def test_stdout_on_a_full_device_is_one_line_and_exit_2(tmp_path):
    env = {**os.environ, "GLOBLOC_CACHE_DIR": str(tmp_path / "cache")}
    for argv in (["localize", "--map", "static_maps/intel.yaml", "--scan", "static_maps/intel_scan.yaml"],
                 ["prepare", "static_maps/intel.yaml"], ["localize", "--help"]):
        with open("/dev/full", "w") as full:
            done = subprocess.run([sys.executable, "-m", "app.cli", *argv], stdout=full, stderr=subprocess.PIPE,
                                  text=True, cwd=ROOT, env=env, timeout=300)
        lines = done.stderr.splitlines()
        if argv[-1] == "--help":  # argparse's own: still no traceback
            assert "Traceback" not in done.stderr
            continue
        assert done.returncode == 2, done.stderr
        assert len(lines) == 1 and "stdout: cannot write" in lines[0], done.stderr


def test_a_closed_stderr_is_no_crash(tmp_path):
    """An error to report while stderr's reader has gone: exit 2 all the same, no hang."""
    proc = subprocess.Popen([sys.executable, "-m", "app.cli", "localize", "--map", str(tmp_path / "none.yaml"),
                             "--scan", str(tmp_path / "none.yaml")], cwd=ROOT, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE)
    assert proc.stderr is not None
    proc.stderr.close()
    assert proc.wait(timeout=120) == 2


def test_mutated_entries_are_a_miss_or_whole(tmp_path):
    """A small fuzz of the cache loader: flipped, cut and spliced bytes of a real entry."""
    from localizer.cache import check_item

    cache = MapCache(tmp_path)
    prepared = prepare(room_map(), cache=cache)
    path = cache.folder(prepared.key) / "field.npz"
    seed = path.read_bytes()
    rng = np.random.default_rng(19)
    for _ in range(300):
        data = bytearray(seed)
        kind = rng.integers(3)
        if kind == 0:
            for pos in rng.integers(0, len(data), rng.integers(1, 8)):
                data[pos] ^= 1 << int(rng.integers(8))
        elif kind == 1:
            data = data[: int(rng.integers(0, len(data)))]
        else:
            at = int(rng.integers(0, len(data)))
            data[at:at] = os.urandom(int(rng.integers(1, 64)))
        path.write_bytes(bytes(data))
        got = cache.load(prepared.key, "field")
        if got is not None:
            check_item("field", got)
            assert got["distance"].shape == prepared.field.distance.shape
