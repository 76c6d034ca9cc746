"""Prepared maps kept on disk, so that a fresh process on a known map skips the EDT and pyramids.

A one-shot ``globloc localize`` used to rebuild the distance field and the branch-and-bound
pyramids on every call: 0.2-1.3 s on the shared maps, more than the search itself. The
cache keeps them under ``$GLOBLOC_CACHE_DIR``, else ``$XDG_CACHE_HOME/globloc``, else
``~/.cache/globloc``:

- **Keyed by content**: one folder per `PreparedMap.key` (the map's content hash and the
  padding) and `FORMAT` (bumped whenever what is stored or how it is computed changes),
  one ``.npz`` file per item (``field``, ``pyramid-7``, ``free-<region>-7``).
- **Never trusted blindly**: each file holds a CRC-32 of every array, its key and its
  item name; a file that does not load, does not match, or fails its checksum is removed
  and rebuilt.
- **Atomic** (`localizer.fileio.atomic_write`): a reader sees a whole file or none.
- **Bounded**: after a write, the oldest entries (by last use) go until the cache is under
  `DEFAULT_MAX_BYTES`; only folders named as entries are ever removed, and never the one
  just written.
- **Its own files only**: an entry folder or file that is a symlink is not read or written.
- **Optional**: a cache that cannot be read or written is skipped with a log line, never an
  error; ``--no-cache`` (or ``GLOBLOC_NO_CACHE=1``) turns it off.
"""

from __future__ import annotations

import contextlib
import io
import json
import logging
import os
import re
import shutil
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import OutputError, one_line
from .fileio import atomic_write

FORMAT = 1
"""Version of what is stored; entries of another version are ignored (and evicted by age)."""

DEFAULT_MAX_BYTES = 2 << 30

_log = logging.getLogger(__name__)
_WARNED: set[Path] = set()


_ENTRY = re.compile(r"^v\d+-[0-9a-f]{64}-pad[0-9.e+-]+$")
_OFF = ("1", "true", "yes", "on")


def default_root() -> Path | None:
    """Where the cache lives (see the module docstring); ``None`` without a home folder."""
    explicit = os.environ.get("GLOBLOC_CACHE_DIR")
    if explicit:
        return Path(explicit)
    xdg = os.environ.get("XDG_CACHE_HOME")
    if xdg:
        return Path(xdg) / "globloc"
    try:
        return Path.home() / ".cache" / "globloc"
    except RuntimeError:  # no HOME and no passwd entry (a container run as another uid)
        return None


def _checksum(arrays: dict[str, np.ndarray]) -> dict[str, int]:
    return {name: zlib.crc32(np.ascontiguousarray(a).data) for name, a in arrays.items()}


@dataclass(frozen=True)
class MapCache:
    """The on-disk cache of prepared maps; `load` and `save` never raise."""

    root: Path
    max_bytes: int = DEFAULT_MAX_BYTES

    @classmethod
    def default(cls) -> MapCache | None:
        """The user's cache; ``None`` when ``GLOBLOC_NO_CACHE`` is 1/true/yes/on, or there is nowhere to keep it."""
        if os.environ.get("GLOBLOC_NO_CACHE", "").strip().lower() in _OFF:
            return None
        root = default_root()
        if root is None:
            _log.warning("globloc cache: no home folder and no GLOBLOC_CACHE_DIR; not caching")
            return None
        return cls(root)

    def folder(self, key: str) -> Path:
        """The folder of the entry of ``key``."""
        return self.root / f"v{FORMAT}-{key}"

    def _path(self, key: str, item: str) -> Path:
        return self.folder(key) / f"{item}.npz"

    def load(self, key: str, item: str) -> dict[str, np.ndarray] | None:
        """The arrays saved under ``(key, item)``, or ``None`` (missing, corrupt or stale)."""
        path = self._path(key, item)
        try:
            if path.is_symlink() or self.folder(key).is_symlink():
                raise ValueError("a symlink, not the cache's own file")
            with np.load(path, allow_pickle=False) as npz:
                arrays = {name: npz[name] for name in npz.files}
            meta = json.loads(bytes(arrays.pop("__meta__")).decode())
            if meta.get("key") != key or meta.get("item") != item or meta.get("format") != FORMAT:
                raise ValueError("entry of another map or version")
            if meta.get("crc32") != _checksum(arrays):
                raise ValueError("checksum mismatch")
        except (FileNotFoundError, NotADirectoryError):
            return None
        except Exception as exc:  # a corrupt entry is rebuilt, never trusted
            _log.warning("globloc cache: dropping %s (%s)", path, exc)
            with contextlib.suppress(OSError):
                path.unlink()
            return None
        with contextlib.suppress(OSError):
            os.utime(self.folder(key))  # last use, for eviction
        return arrays

    def save(self, key: str, item: str, arrays: dict[str, np.ndarray]) -> bool:
        """Keep ``arrays`` under ``(key, item)``, then evict the oldest entries over the bound.

        Returns whether the entry was written (a failure is logged, never raised).
        """
        meta = {"key": key, "item": item, "format": FORMAT, "crc32": _checksum(arrays)}
        buffer = io.BytesIO()
        payload = {"__meta__": np.frombuffer(json.dumps(meta).encode(), np.uint8), **arrays}
        np.savez(buffer, **payload)  # type: ignore[arg-type]  # (names are not savez's flags)
        try:
            if self.folder(key).is_symlink() or self._path(key, item).is_symlink():
                raise OutputError(f"{self.folder(key)}: a symlink in the cache; not writing through it")
            atomic_write(self._path(key, item), buffer.getvalue())
            os.utime(self.folder(key))
        except (OSError, OutputError) as exc:
            if self.root not in _WARNED:  # once per process, not once per pyramid
                _WARNED.add(self.root)
                _log.warning("globloc cache: not saved (%s)", one_line(str(exc)))
            return False
        self.evict(keep=self.folder(key))
        return True

    def entries(self) -> list[tuple[float, int, Path]]:
        """``(last use, bytes, folder)`` of every entry, oldest first (other folders are not entries)."""
        out = []
        with contextlib.suppress(OSError):
            for folder in self.root.iterdir():
                if not _ENTRY.match(folder.name) or not folder.is_dir() or folder.is_symlink():
                    continue
                with contextlib.suppress(OSError):
                    size = sum(f.stat().st_size for f in folder.iterdir() if f.is_file())
                    out.append((folder.stat().st_mtime, size, folder))
        return sorted(out)

    def evict(self, keep: Path | None = None) -> list[Path]:
        """Remove the oldest entries (but ``keep``) until the cache holds at most ``max_bytes``."""
        entries = self.entries()
        total = sum(size for _, size, _ in entries)
        removed = []
        for _, size, folder in entries:
            if total <= self.max_bytes:
                break
            if folder == keep:
                continue
            shutil.rmtree(folder, ignore_errors=True)
            total -= size
            removed.append(folder)
        return removed
