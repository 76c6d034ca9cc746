"""Prepared maps shared by the tabs: the same map in two tabs is prepared once.

Each tab has its own `app.state.AppState`; the `localizer.PreparedMap` under it (the
distance field and, on first search, the pyramids) depends only on the map, so
`SharedMaps` keeps the last few by content (`localizer.prepared.map_content_hash`) and
name, and hands the same one to every tab that loads that map. A `PreparedMap` is safe
to search from several threads at once. Underneath, the library's disk cache
(`localizer.cache.MapCache`, the same one as ``globloc localize``) keeps the distance
field and pyramids across restarts.
"""

from __future__ import annotations

import threading
from collections import OrderedDict

from localizer import OccupancyMap, PreparedMap, prepare
from localizer.cache import MapCache
from localizer.prepared import map_content_hash

#: Prepared maps kept (the serve map and the last few uploads).
KEPT = 4


class SharedMaps:
    """A small least-recently-used store of prepared maps."""

    def __init__(self, kept: int = KEPT) -> None:
        self.kept = kept
        self._maps: OrderedDict[tuple[str, str, str], PreparedMap] = OrderedDict()
        self._lock = threading.Lock()

    def prepare(self, grid: OccupancyMap) -> PreparedMap:
        """``grid`` prepared, from the store or built (outside the lock) and kept."""
        key = (map_content_hash(grid), grid.source, grid.frame_id)
        with self._lock:
            found = self._maps.get(key)
            if found is not None:
                self._maps.move_to_end(key)
                return found
        built = prepare(grid, cache=MapCache.default())
        with self._lock:
            found = self._maps.setdefault(key, built)
            self._maps.move_to_end(key)
            while len(self._maps) > self.kept:
                self._maps.popitem(last=False)
        return found

    def __len__(self) -> int:
        with self._lock:
            return len(self._maps)
