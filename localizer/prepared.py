"""A map ready to search: its distance field, and the pyramids built once and kept.

`prepare` builds the distance field (the EDT, method.md §3); the branch-and-bound
pyramids and free-space pyramids are built on first use and kept in the `PreparedMap`,
so every later query on the same map skips them. A `PreparedMap` is passed explicitly
to `localizer.localize`; it has an identity (`PreparedMap.key`): the hash of the map's
content and the settings the prepared data depends on, so that it can be cached.
"""

from __future__ import annotations

import contextlib
import hashlib
import struct
import threading
from collections import OrderedDict
from dataclasses import dataclass
from dataclasses import field as dc_field

import numpy as np

from . import frames
from ._types import AnyArray, BoolArray, Region
from .cache import MapCache
from .errors import LocalizerError, MapError
from .field import DEFAULT_PAD_M, DistanceField, build_field
from .frames import GridFrame
from .maps import OccupancyMap
from .pyramid import FreePyramid, Pyramid, build_pyramid, free_pyramid

#: Free-space pyramids kept per prepared map (one per search region and depth).
FREE_PYRAMIDS_KEPT = 4


def map_content_hash(grid: OccupancyMap) -> str:
    """SHA-256 of what a search reads from a map: its cells, resolution and origin.

    Examples
    --------
    >>> a = OccupancyMap(np.zeros((2, 3), np.int8), 0.05, (0.0, 0.0, 0.0))
    >>> map_content_hash(a) == map_content_hash(OccupancyMap(a.data.copy(), 0.05, (0.0, 0.0, 0.0)))
    True
    >>> map_content_hash(a) == map_content_hash(OccupancyMap(a.data, 0.05, (0.0, 0.0, 0.1)))
    False
    """
    h = hashlib.sha256()
    h.update(struct.pack("<2q4d", *grid.shape, grid.resolution, *grid.origin))
    h.update(grid.mode.encode())
    h.update(struct.pack("<2d", grid.occupied_thresh, grid.free_thresh))  # raw mode reads them
    h.update(np.ascontiguousarray(grid.data).tobytes())
    return h.hexdigest()


@dataclass(frozen=True, eq=False)
class PreparedMap:
    """A map with its distance field and lazily built search pyramids.

    Attributes
    ----------
    grid : the map.
    field : its distance field.
    content_hash : `map_content_hash` of ``grid``.
    pad_m : the padding of ``field`` [m], the one setting the field depends on.
    cells : (rows, cols) uint8, 0 free, 1 occupied, 2 unknown: the map as the ray model
        reads it (`map_cells`).

    The pyramid getters are thread-safe: two searches on one prepared map build each
    pyramid once.
    """

    grid: OccupancyMap
    field: DistanceField
    content_hash: str
    pad_m: float = DEFAULT_PAD_M
    cells: AnyArray | None = None
    cache: MapCache | None = None
    _pyramids: dict[int, Pyramid] = dc_field(default_factory=dict, repr=False)
    _free: OrderedDict[tuple[Region | None, int], FreePyramid] = dc_field(default_factory=OrderedDict, repr=False)
    _lock: threading.Lock = dc_field(default_factory=threading.Lock, repr=False)

    @property
    def key(self) -> str:
        """Identity of the prepared data: the map's content hash and the settings used."""
        return self.key_of(self.content_hash, self.pad_m)

    @staticmethod
    def key_of(content_hash: str, pad_m: float) -> str:
        """`key` from its parts."""
        return f"{content_hash}-pad{pad_m!r}"

    @property
    def frame(self) -> GridFrame:
        """Where the map's cells lie (`localizer.frames`)."""
        return self.field.frame

    def has_pyramid(self, depth: int) -> bool:
        """Whether the pyramid of ``depth`` levels is built already."""
        with self._lock:
            return depth in self._pyramids

    def pyramid(self, depth: int) -> Pyramid:
        """The min-pooled pyramid of ``depth`` levels: from memory, the disk cache, or built."""
        with self._lock:
            found = self._pyramids.get(depth)
            if found is None:
                found = self._cached_pyramid(depth)
                self._pyramids[depth] = found
            return found

    def _cached_pyramid(self, depth: int) -> Pyramid:
        item = f"pyramid-{depth}"
        stored = self.cache.load(self.key, item) if self.cache is not None else None
        if stored is not None and stored["levels"].shape == (depth, *self.field.distance.shape):
            outside, quantum = stored["scalars"].tolist()
            return Pyramid(stored["levels"], outside, quantum)
        built = build_pyramid(self.field, depth)
        if self.cache is not None:
            self.cache.save(self.key, item, {"levels": built.levels,
                                             "scalars": np.array([built.outside, built.quantum])})
        return built

    def allowed(self, region: Region | None) -> BoolArray:
        """Mask (rows, cols) of the cells a pose may stand on: free, and inside ``region``.

        A cell is inside when its centre is (`localizer.frames`).
        """
        allowed: BoolArray = np.array(self.field.free, dtype=bool)
        if region is None:
            return allowed
        frame = self.frame
        u, v = frames.cell_to_grid(frame, np.arange(frame.n_rows)[:, None], np.arange(frame.n_cols)[None, :])
        x, y = frames.grid_to_map(frame, u, v)
        xmin, ymin, xmax, ymax = region
        inside: BoolArray = allowed & (x >= xmin) & (x <= xmax) & (y >= ymin) & (y <= ymax)
        return inside

    def free_pyramid(self, region: Region | None, depth: int) -> FreePyramid:
        """The free-space pyramid of `allowed` (``region``), kept for the last few regions."""
        key = (region, depth)
        with self._lock:
            found = self._free.get(key)
            if found is not None:
                self._free.move_to_end(key)
                return found
            built = self._cached_free_pyramid(region, depth)
            self._free[key] = built
            while len(self._free) > FREE_PYRAMIDS_KEPT:
                self._free.popitem(last=False)
        return built


    def _cached_free_pyramid(self, region: Region | None, depth: int) -> FreePyramid:
        item = "free-" + ("all" if region is None else "_".join(f"{v!r}" for v in region)) + f"-{depth}"
        stored = self.cache.load(self.key, item) if self.cache is not None else None
        if stored is not None and _fits(stored, depth, self.frame):
            return FreePyramid(stored["flat"], stored["offsets"], stored["widths"], stored["heights"])
        built = free_pyramid(self.allowed(region), depth)
        if self.cache is not None:
            self.cache.save(self.key, item, {"flat": built.flat, "offsets": built.offsets,
                                             "widths": built.widths, "heights": built.heights})
        return built


def _fits(stored: dict[str, np.ndarray], depth: int, frame: GridFrame) -> bool:
    """Whether a stored free-space pyramid has the levels of this map (else the kernels would
    read out of bounds).
    """
    h, w = stored["heights"], stored["widths"]
    return (len(h) == len(w) == len(stored["offsets"]) == depth + 1 and int(h[0]) == frame.n_rows
            and int(w[0]) == frame.n_cols and len(stored["flat"]) == int(np.sum(h * w)))


def map_cells(grid: OccupancyMap) -> AnyArray:
    """The map as uint8 classes: 0 free, 1 occupied, 2 unknown (scale/raw values in between too)."""
    cells = np.full(grid.shape, 2, np.uint8)
    cells[grid.free] = 0
    cells[grid.occupied] = 1
    return cells


def prepare(grid: OccupancyMap, pad_m: float = DEFAULT_PAD_M, cache: MapCache | None = None) -> PreparedMap:
    """Build the distance field of ``grid`` (the pyramids follow on first search).

    With ``cache`` (`localizer.cache.MapCache`), the field and the pyramids are read from
    it when it holds them for this map, and written to it when built.

    Raises
    ------
    MapError
        When the map has no occupied cell or is too large.
    """
    if not isinstance(grid, OccupancyMap):
        raise LocalizerError(f"prepare needs an OccupancyMap, got {type(grid).__name__}")
    content = map_content_hash(grid)
    key = PreparedMap.key_of(content, float(pad_m))
    stored = cache.load(key, "field") if cache is not None else None
    field = None
    if stored is not None:
        with contextlib.suppress(MapError):  # not this map's field after all: rebuild it
            field = build_field(grid, pad_m, distance=stored["distance"])
    if field is None:
        field = build_field(grid, pad_m)
        if cache is not None:
            cache.save(key, "field", {"distance": field.distance})
    return PreparedMap(grid, field, content, float(pad_m), map_cells(grid), cache)
