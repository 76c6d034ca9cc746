"""Property tests of every reader and of the map loader on random and damaged input.

Each reader gets random bytes and mutations (bit flips, overwritten, deleted and
inserted bytes, duplicated stretches, truncation) of small valid files: it must return
its result or raise one `LocalizerError` whose message is one short line, and emit no
Python warning. The runs are small and derandomized, so that CI stays fast and stable;
``scripts/fuzz.py`` runs the same checks for as long as one wants, each case in a
watched subprocess. `SEEDS`, `mutate` and `check` are shared with that script.
"""

from __future__ import annotations

import functools
import gzip
import random
import struct
import tempfile
import warnings
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from localizer import limits
from localizer.errors import LocalizerError, format_error
from localizer.images import PNG_SIGNATURE
from localizer.maps import OccupancyMap, map_from_bytes
from localizer.scans import ScanRead, Upload, list_scan_topics, read_scans, to_echo_yaml
from tests.synth import raycast, room_map
from tests.test_hostile_files import MAP_YAML, alias_bomb, blank_png, png_chunk

FUZZ = settings(max_examples=25, deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


def _echo() -> bytes:
    scan = raycast(room_map(res=0.1), (6.0, 3.0, 0.4), n_beams=24)
    return (to_echo_yaml(scan) * 2).encode()


def _carmen() -> bytes:
    from tests.test_scans_carmen import HEADER, flaser, robotlaser1

    text = HEADER + "PARAM robot_frontlaser_offset 0.1 nohost 0\nODOM 0 0 0 0 0 0 0.1 pippo 0.1\n"
    text += flaser([1, 2, 3, 4, 5], (1.0, 2.0, 0.5)) + robotlaser1([1.0, 2.0, 3.0], (0.2, 0, 0), (0, 0, 0))
    return text.encode()


def _bag(kind: str) -> bytes:
    from tests.test_scans_bag import LINKS, ros1_store, ros2_store, write_bag

    with tempfile.TemporaryDirectory() as tmp:
        path = write_bag(Path(tmp) / ("b.bag" if kind == "bag1" else "b"), kind, ros1_store(), ros2_store(),
                         tf=LINKS, count=2)
        if kind != "bag1":
            (path,) = [f for f in path.iterdir() if f.suffix in (".db3", ".mcap")]
        return path.read_bytes()


def _odom_bag() -> bytes:
    """A ROS 2 bag (.db3) of scans with ``nav_msgs/Odometry``: the odometry reader's seed."""
    from tests.test_scans_bag import ros2_store
    from tests.test_scans_odom import odom_msg, write_drive_bag

    with tempfile.TemporaryDirectory() as tmp:
        odom = [odom_msg(ros2_store(), 5.0 + 0.25 * i, 0.1 * i, 0.0, 0.05 * i) for i in range(12)]
        path = write_drive_bag(Path(tmp) / "b", "db3", odom=odom)
        (path,) = [f for f in path.iterdir() if f.suffix == ".db3"]
        return path.read_bytes()


def _compressed_bag(kind: str, compress: str) -> bytes:
    """A small honest compressed bag: ROS 1 with bz2 or lz4 chunks, or MCAP with zstd chunks."""
    from tests.bombs import _scan_bag

    with tempfile.TemporaryDirectory() as tmp:
        path = _scan_bag(Path(tmp) / ("b.bag" if kind == "bag1" else "b"), kind, compress=compress)
        if kind != "bag1":
            (path,) = [f for f in path.iterdir() if f.suffix == ".mcap"]
        return path.read_bytes()


@functools.cache
def _compressed_db3() -> tuple[bytes, bytes]:
    """``metadata.yaml`` and the ``.db3`` of a ROS 2 bag compressed per message (zstd)."""
    from tests.bombs import compressed_db3

    with tempfile.TemporaryDirectory() as tmp:
        bag = compressed_db3(Path(tmp), "message")
        (db3,) = [f for f in bag.iterdir() if f.suffix == ".db3"]
        return (bag / "metadata.yaml").read_bytes(), db3.read_bytes()


_CACHE_KEY = "ab" * 32 + "-pad1.0"


def _cache_entry() -> bytes:
    """A prepared-map cache entry (``field.npz``) as `localizer.cache.MapCache.save` writes it."""
    from localizer.cache import MapCache

    with tempfile.TemporaryDirectory() as tmp:
        cache = MapCache(Path(tmp))
        cache.save(_CACHE_KEY, "field", {"distance": np.linspace(0.0, 3.0, 48, dtype=np.float32).reshape(6, 8)})
        return (cache.folder(_CACHE_KEY) / "field.npz").read_bytes()


def _pcd() -> bytes:
    from tests.ros_fixtures import pcd_bytes

    return pcd_bytes(np.array([[1.0, 0.0, 0.5], [0.0, 2.0, 0.5], [-3.0, 0.0, 0.5], [0.5, -0.5, 0.4]]), "binary")


def _pgm() -> bytes:
    img = np.full((12, 16), 254, np.uint8)
    img[0, :] = img[-1, :] = img[:, 0] = img[:, -1] = 0
    return bytes(cv2.imencode(".pgm", img)[1].tobytes())


def _png() -> bytes:
    img = np.full((12, 16, 3), 254, np.uint8)
    img[3:5, 3:9] = (0, 0, 0)
    return bytes(cv2.imencode(".png", img)[1].tobytes())


_MAP_TEXT = MAP_YAML.format(image="m.pgm", resolution=0.05, origin="[-1.0, 2.0, 0.5]") + "mode: trinary\n"

#: Reader name → (file name for the upload, builder of a small valid file).
SEEDS: dict[str, tuple[str, Callable[[], bytes]]] = {
    "echo": ("scan.yaml", _echo),
    "echo_gz": ("scan.yaml.gz", lambda: gzip.compress(_echo(), mtime=0)),
    "carmen": ("run.log", _carmen),
    "carmen_gz": ("run.log.gz", lambda: gzip.compress(_carmen(), mtime=0)),
    "bag1": ("run.bag", lambda: _bag("bag1")),
    "db3": ("run.db3", lambda: _bag("db3")),
    "mcap": ("run.mcap", lambda: _bag("mcap")),
    "odom_db3": ("odom.db3", _odom_bag),
    "pcd": ("cloud.pcd", _pcd),
    "bag1_bz2": ("run.bag", lambda: _compressed_bag("bag1", "bz2")),
    "bag1_lz4": ("run.bag", lambda: _compressed_bag("bag1", "lz4")),
    "mcap_zstd": ("run.mcap", lambda: _compressed_bag("mcap", "storage")),
    "db3_zstd_dir": ("metadata.yaml", lambda: _compressed_db3()[0]),
    "cache_entry": ("field.npz", _cache_entry),
    "map_yaml": ("m.yaml", lambda: _MAP_TEXT.encode()),
    "map_pgm": ("m.pgm", _pgm),
    "map_png": ("m.png", _png),
}


#: Readers whose valid seed is refused: a compressed ROS 2 bag is refused before it is inflated.
REFUSED_SEEDS = frozenset({"db3_zstd_dir"})


@functools.cache
def seed(reader: str) -> bytes:
    """The valid seed file of ``reader`` (built once)."""
    return SEEDS[reader][1]()


def mutate(data: bytes, rng: random.Random, steps: int | None = None) -> bytes:
    """A damaged copy of ``data``: a few random flips, overwrites, cuts, insertions and copies."""
    out = bytearray(data)
    for _ in range(steps if steps is not None else rng.choice((1, 1, 2, 3, 8))):
        n = len(out)
        op = rng.randrange(7)
        at = rng.randrange(n + 1) if n else 0
        if op == 0 and n:
            out[min(at, n - 1)] ^= 1 << rng.randrange(8)
        elif op == 1 and n:
            out[min(at, n - 1)] = rng.choice((0, 0xFF, 0x0A, 0x2D, 0x2A, 0x26, 0x7F, rng.randrange(256)))
        elif op == 2:
            del out[at : at + rng.choice((1, 4, 64, 1024))]
        elif op == 3:
            out[at:at] = bytes(rng.randrange(256) for _ in range(rng.choice((1, 4, 16))))
        elif op == 4 and n:
            size = rng.choice((8, 64, 512))
            src = rng.randrange(n)
            out[at:at] = out[src : src + size] * rng.choice((1, 2, 10))
        elif op == 5:
            del out[at:]
        else:
            token = rng.choice(
                (b"1e300", b"-1e308", b".nan", b".inf", b"*a", b"&a", b"\x1b[2J", b"\n---\n", b"99999999")
            )
            out[at:at] = token
    return bytes(out)


def fix_png_crcs(data: bytes) -> bytes:
    """``data`` with the CRC of every whole PNG chunk recomputed, so that the damage reaches libpng."""
    if not data.startswith(PNG_SIGNATURE):
        return data
    out, pos = bytearray(data[:8]), 8
    while pos + 12 <= len(data):
        (length,) = struct.unpack_from(">I", data, pos)
        end = pos + 12 + length
        if end > len(data):
            break
        out += png_chunk(data[pos + 4 : pos + 8], data[pos + 8 : end - 4])
        pos = end
    return bytes(out + data[pos:])


def check(reader: str, data: bytes) -> str:
    """Run ``reader`` on ``data``: ``"ok"``, or ``"refused"`` after one good `LocalizerError`.

    Raises AssertionError (with what went wrong) on anything else: another exception, a
    message that is not one short line, a Python warning, an out-of-range result.
    """
    name = SEEDS[reader][0]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            result = _read(reader, name, data)
        except LocalizerError as err:
            line = format_error(err)
            assert "\n" not in line and "\r" not in line and len(line) <= 400, line
            assert all(ch == " " or ch.isprintable() for ch in line), line
            outcome = "refused"
        else:
            _check_result(result)
            outcome = "ok"
    assert not caught, [str(w.message) for w in caught]
    return outcome


def _read(reader: str, name: str, data: bytes) -> ScanRead | OccupancyMap | None:
    if reader == "cache_entry":  # the loader never raises: it returns the arrays or None
        from localizer.cache import MapCache

        with tempfile.TemporaryDirectory() as tmp:
            cache = MapCache(Path(tmp))
            cache.folder(_CACHE_KEY).mkdir()
            (cache.folder(_CACHE_KEY) / name).write_bytes(data)
            arrays = cache.load(_CACHE_KEY, "field")
        assert arrays is None or all(isinstance(a, np.ndarray) for a in arrays.values())
        return None
    if reader == "db3_zstd_dir":  # a bag folder: its metadata.yaml damaged, its storage file whole
        with tempfile.TemporaryDirectory() as tmp:
            (Path(tmp) / "metadata.yaml").write_bytes(data)
            (Path(tmp) / "db3_message.db3").write_bytes(_compressed_db3()[1])  # the name it gives
            return read_scans(Path(tmp))
    if reader == "map_yaml":
        return map_from_bytes(data.decode("utf-8", "surrogateescape"), seed("map_pgm"), source=name)
    if reader in ("map_pgm", "map_png"):
        return map_from_bytes(_MAP_TEXT.replace("m.pgm", name), data, source="m.yaml")
    if reader in ("bag1", "db3", "mcap", "bag1_bz2", "bag1_lz4", "mcap_zstd"):  # the topic picker reads it first
        try:
            assert all(isinstance(t, str) for t in list_scan_topics(Upload(name, data)))
        except LocalizerError as err:
            assert "\n" not in format_error(err)
    return read_scans(Upload(name, data))


def _check_result(result: ScanRead | OccupancyMap | None) -> None:
    if result is None:  # checked by its reader
        return
    if isinstance(result, OccupancyMap):
        rows, cols = result.shape
        assert 0 < rows * cols <= limits.active().cells
        assert 1e-4 <= result.resolution <= 100 and all(abs(v) <= 1e7 for v in result.origin)
        return
    assert len(result) >= 1
    for scan in result:
        assert scan.ranges.dtype == np.float64 and 0 < scan.ranges.size <= limits.active().beams
        assert np.isfinite([scan.angle_min, scan.angle_increment, scan.stamp]).all()
        points = scan.points()
        assert np.isfinite(points).all() and (np.abs(points) <= limits.RANGE_M).all()
        for pose in (scan.T_base_lidar, scan.reference_pose, scan.odom_pose):
            assert pose is None or all(np.isfinite(pose))


READERS = sorted(SEEDS)


@pytest.mark.parametrize("reader", READERS)
def test_the_seeds_are_valid(reader: str) -> None:
    assert check(reader, seed(reader)) == ("refused" if reader in REFUSED_SEEDS else "ok")


@pytest.mark.parametrize("reader", READERS)
@FUZZ
@given(data=st.binary(max_size=512))
def test_random_bytes(reader: str, data: bytes) -> None:
    check(reader, data)


@pytest.mark.parametrize("reader", READERS)
@FUZZ
@given(rng_seed=st.integers(0, 2**32 - 1))
def test_mutations(reader: str, rng_seed: int) -> None:
    check(reader, mutate(seed(reader), random.Random(rng_seed)))


@pytest.mark.parametrize("reader", READERS)
@FUZZ
@given(cut=st.floats(0.0, 1.0))
def test_truncations(reader: str, cut: float) -> None:
    data = seed(reader)
    check(reader, data[: int(len(data) * cut)])


@FUZZ
@given(text=st.text(max_size=300))
@example(text=alias_bomb(9))
@example(text=_MAP_TEXT.replace("0.05", "1.0e+300"))
@example(text=_MAP_TEXT.replace("[-1.0, 2.0, 0.5]", "[1e308, 0, 0]"))
@example(text=_MAP_TEXT.replace("m.pgm", "'\x1b[31m\\nx.pgm'"))
@example(text="resolution: " + "9" * 5000)
def test_map_yaml_text(text: str) -> None:
    check("map_yaml", text.encode("utf-8", "surrogatepass"))


@pytest.mark.parametrize(
    "image",
    [
        b"P5\n100000 100000\n255\n",
        b"P5\n64 64\n255\n" + bytes(100),
        b"P2\n64 64\n255\n" + b"0 " * 100,
        b"\x89PNG\r\n\x1a\n",
        b"BM" + bytes(60),
        b"\xff\xd8\xff\xc0\x00\x11\x08\xff\xff\xff\xff\x01\x01\x11\x00",
    ],
)
def test_fixed_damaged_images(image: bytes) -> None:
    assert check("map_pgm", image) == "refused"


def test_the_10000_png_is_refused_from_its_header() -> None:
    assert check("map_png", blank_png(10000, 10000)) == "refused"


@pytest.mark.parametrize(
    "text",
    [
        "ranges: &r [1, 2]\nagain: *r\nangle_min: 0\nangle_increment: 0.1\nrange_min: 0\nrange_max: 5\n",
        "angle_min: 1e300\nangle_increment: 0.1\nrange_min: 0\nrange_max: 5\nranges: [1, 2]\n",
        "header: {stamp: {sec: 1e300}}\nangle_min: 0\nangle_increment: 0.1\nrange_min: 0\nrange_max: 5\n"
        "ranges: [1, 2]\n",
        "angle_min: 0\nangle_increment: 0.1\nrange_min: 0\nrange_max: 1e308\nranges: [1e300, 2]\n",
        "---\n" * 1000,
    ],
)
def test_fixed_damaged_echo(text: str) -> None:
    check("echo", text.encode())


@FUZZ
@given(rng_seed=st.integers(0, 2**32 - 1), reader=st.sampled_from(["map_png", "map_pgm"]))
def test_damaged_images_print_nothing(rng_seed: int, reader: str) -> None:
    """Mutations that keep the PNG CRCs valid reach libpng; it must not print (fd 2 is watched)."""
    import os
    import tempfile as tf

    data = fix_png_crcs(mutate(seed(reader), random.Random(rng_seed)))
    with tf.TemporaryFile() as err:
        saved = os.dup(2)
        os.dup2(err.fileno(), 2)
        try:
            check(reader, data)
        finally:
            os.dup2(saved, 2)
            os.close(saved)
        err.seek(0)
        assert err.read() == b""
