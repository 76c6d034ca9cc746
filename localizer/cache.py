"""Prepared maps kept on disk, so that a fresh process on a known map skips the EDT and pyramids.

A one-shot ``globloc localize`` used to rebuild the distance field and the branch-and-bound
pyramids on every call: 0.2-1.3 s on the shared maps, more than the search itself. The
cache keeps them under ``$GLOBLOC_CACHE_DIR``, else ``$XDG_CACHE_HOME/globloc``, else
``~/.cache/globloc``:

- **Keyed by content**: one folder per `PreparedMap.key` (the map's content hash and the
  padding) and `FORMAT` (bumped whenever what is stored or how it is computed changes),
  one ``.npz`` file per item (``field``, ``pyramid-7``, ``free-<region>-7``).
- **Never trusted blindly**: each file holds a CRC-32 of every array, its key and its
  item name, and what it holds is checked as a user's file would be: a regular file
  (never a FIFO or device, which would hang or never end), every member's uncompressed
  size declared within `item_bytes` before anything is inflated (a zip bomb reads as
  corrupt), and the arrays of the names, dtypes and dimensions the item has, finite and
  consistent (`_SPECS`). A file that fails any of this is a cache miss: removed, rebuilt.
- **Atomic** (`localizer.fileio.atomic_write`): a reader sees a whole file or none.
- **Bounded**: after a write, the oldest entries (by last use) go until the cache is under
  `DEFAULT_MAX_BYTES`. Only what the cache can prove it wrote is removed: a folder named
  exactly as an entry *and* holding the `MARKER` file with that name in it, and in it only
  the cache's own files (a folder is removed only once empty); never the one just written.
- **Its own files only**: an entry folder or file that is a symlink is not read or written.
- **Optional**: a cache that cannot be read or written costs at most one warning line per
  process (silence with ``quiet``; `MapCache.problem` says what went wrong), never an
  error; ``--no-cache`` (or ``GLOBLOC_NO_CACHE=1``) turns it off.
"""

from __future__ import annotations

import contextlib
import io
import json
import logging
import os
import re
import stat
import zipfile
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import IO

import numpy as np

from . import limits
from .errors import OutputError, one_line
from .fileio import TEMP_SUFFIX, atomic_write, open_regular, read_capped

FORMAT = 1
"""Version of what is stored; entries of another version are ignored (and evicted by age)."""

DEFAULT_MAX_BYTES = 2 << 30

MARKER = "globloc-entry"
"""The file in each entry folder that holds the folder's name: the proof that the cache made it."""

_log = logging.getLogger(__name__)
_PROBLEMS: dict[Path, str] = {}  # the first problem of each cache root in this process

_ENTRY = re.compile(r"v\d+-[0-9a-f]{64}-pad[0-9.e+-]+")  # always fullmatch: "$" matches before a "\n"
_ITEM_FILE = re.compile(r"[A-Za-z0-9_.,+-]+\.npz")
_OFF = ("1", "true", "yes", "on")
_MEMBERS = 16


def item_bytes() -> int:
    """The most bytes one cached item may inflate to: a float64 field of the ``cells`` limit, and a bit."""
    return 8 * limits.active().cells + (1 << 20)


def _is_float(a: np.ndarray) -> bool:
    return a.dtype == np.float64


def _is_uint8(a: np.ndarray) -> bool:
    return a.dtype == np.uint8


def _is_int(a: np.ndarray) -> bool:
    return a.dtype.kind in "iu" and a.dtype.itemsize <= 8


#: Per item kind (the name's start): per array, its test of dtype and its dimensions.
_SPECS: dict[str, dict[str, tuple[Callable[[np.ndarray], bool], int]]] = {
    "field": {"distance": (_is_float, 2)},
    "pyramid": {"levels": (_is_uint8, 3), "scalars": (_is_float, 1)},
    "free": {"flat": (_is_uint8, 1), "offsets": (_is_int, 1), "widths": (_is_int, 1), "heights": (_is_int, 1)},
    # the map's calibration (`localizer.calibrate_io`): its JSON as bytes, every field checked when parsed
    "profile": {"json": (_is_uint8, 1)},
}


def check_item(item: str, arrays: dict[str, np.ndarray]) -> None:
    """Raise `ValueError` unless ``arrays`` are what the item ``item`` holds (see `_SPECS`).

    Names, dtypes and dimensions; floats finite (an all-NaN field would make a search
    that never ends), distances and sizes non-negative, the free pyramid's offsets its
    levels' running sizes (else the kernels would read out of bounds).
    """
    spec = _SPECS.get(item.split("-", 1)[0])
    if spec is None or set(arrays) != set(spec):
        raise ValueError(f"arrays {sorted(arrays)} are not those of {item}")
    for name, (dtype_ok, ndim) in spec.items():
        a = arrays[name]
        if not dtype_ok(a) or a.ndim != ndim:
            raise ValueError(f"{name} is {a.dtype} of {a.ndim} dimensions")
        if a.dtype.kind == "f" and not np.isfinite(a).all():
            raise ValueError(f"{name} holds non-finite values")
    if "distance" in arrays and arrays["distance"].size and float(arrays["distance"].min()) < 0:
        raise ValueError("negative distances")
    if "scalars" in arrays and (arrays["scalars"].shape != (2,) or not float(arrays["scalars"][1]) > 0):
        raise ValueError("scalars are not (outside, quantum > 0)")
    if "offsets" in arrays:
        h, w, off = (arrays[n].astype(np.int64) for n in ("heights", "widths", "offsets"))
        if not (len(h) == len(w) == len(off) >= 1) or (h < 1).any() or (w < 1).any():
            raise ValueError("free pyramid levels of no size")
        sizes = h * w
        if int(off[0]) != 0 or not np.array_equal(off[1:], np.cumsum(sizes)[:-1]) or \
                int(sizes.sum()) != len(arrays["flat"]):
            raise ValueError("free pyramid offsets do not match its levels")


def read_npz(path: Path, most: int) -> dict[str, np.ndarray]:
    """The arrays of an ``.npz`` file, read as a user's file: a regular file, inflated within ``most`` bytes.

    Each member's declared size is checked before a byte is inflated (``zipfile`` reads a
    member no further than it declares), and each array's header before it is allocated;
    anything else raises `ValueError` or `OSError`.
    """
    with open_regular(path) as raw:
        size = os.fstat(raw.fileno()).st_size
        if size > most:
            raise ValueError(f"{size} bytes, over {most}")
        data = read_capped(raw, most)
    with zipfile.ZipFile(io.BytesIO(data)) as zf:
        members = zf.infolist()
        if len(members) > _MEMBERS or sum(m.file_size for m in members) > most:
            raise ValueError(f"{len(members)} members of {sum(m.file_size for m in members)} bytes, over {most}")
        out = {}
        for member in members:
            if member.compress_type not in (zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED) or \
                    not member.filename.endswith(".npy"):
                raise ValueError(f"member {member.filename!r} is not a plain .npy")
            with zf.open(member) as fp:
                out[member.filename[:-4]] = _read_npy(fp, member.file_size)
    return out


def _read_npy(fp: IO[bytes], declared: int) -> np.ndarray:
    """One ``.npy`` array, refused when its header asks for more bytes than the member holds."""
    fmt = np.lib.format
    version = fmt.read_magic(fp)
    if version == (1, 0):
        shape, fortran, dtype = fmt.read_array_header_1_0(fp)
    elif version == (2, 0):
        shape, fortran, dtype = fmt.read_array_header_2_0(fp)
    else:
        raise ValueError(f"npy version {version}")
    if dtype.hasobject or dtype.itemsize == 0:
        raise ValueError(f"dtype {dtype}")
    nbytes = int(np.prod(shape, dtype=np.int64)) * dtype.itemsize if shape else dtype.itemsize
    if nbytes > declared:
        raise ValueError(f"an array of {nbytes} bytes in a member of {declared}")
    array = np.empty(shape, dtype, order="F" if fortran else "C")
    flat = array.reshape(-1, order="A").view(np.uint8)  # memory order, as the file holds it
    got = 0
    while got < nbytes:
        chunk = fp.read(min(1 << 20, nbytes - got))
        if not chunk:
            raise ValueError("array data ends early")
        flat[got : got + len(chunk)] = np.frombuffer(chunk, np.uint8)
        got += len(chunk)
    return array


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
    """The on-disk cache of prepared maps; `load` and `save` never raise.

    ``quiet``: log nothing (``globloc prepare`` reports `problem` in its own one line).
    """

    root: Path
    max_bytes: int = DEFAULT_MAX_BYTES
    quiet: bool = False

    @classmethod
    def default(cls, quiet: bool = False) -> MapCache | None:
        """The user's cache; ``None`` when ``GLOBLOC_NO_CACHE`` is 1/true/yes/on, or there is nowhere to keep it."""
        if os.environ.get("GLOBLOC_NO_CACHE", "").strip().lower() in _OFF:
            return None
        root = default_root()
        if root is None:
            if not quiet:
                _log.warning("globloc cache: no home folder and no GLOBLOC_CACHE_DIR; not caching")
            return None
        return cls(root, quiet=quiet)

    def folder(self, key: str) -> Path:
        """The folder of the entry of ``key``."""
        return self.root / f"v{FORMAT}-{key}"

    def _path(self, key: str, item: str) -> Path:
        return self.folder(key) / f"{item}.npz"

    def problem(self) -> str | None:
        """The first thing that went wrong with this cache in this process, or ``None``."""
        return _PROBLEMS.get(self.root)

    def _warn(self, text: str) -> None:
        """One warning line per cache root and process, at most (every other is only kept)."""
        if self.root in _PROBLEMS:
            return
        _PROBLEMS[self.root] = one_line(text)
        if not self.quiet:
            _log.warning("globloc cache: %s", one_line(text))

    def load(self, key: str, item: str) -> dict[str, np.ndarray] | None:
        """The arrays saved under ``(key, item)``, or ``None`` (missing, corrupt or stale)."""
        path = self._path(key, item)
        try:
            if not path.parent.exists():
                return None
            if path.is_symlink() or self.folder(key).is_symlink():
                raise ValueError("a symlink, not the cache's own file")
            arrays = read_npz(path, item_bytes())
            meta = json.loads(bytes(arrays.pop("__meta__")).decode())
            if not isinstance(meta, dict) or meta.get("key") != key or meta.get("item") != item \
                    or meta.get("format") != FORMAT:
                raise ValueError("entry of another map or version")
            if meta.get("crc32") != _checksum(arrays):
                raise ValueError("checksum mismatch")
            check_item(item, arrays)
        except (FileNotFoundError, NotADirectoryError):
            return None
        except Exception as exc:  # a corrupt entry is rebuilt, never trusted
            self._warn(f"dropping {path} ({type(exc).__name__}: {exc})")
            with contextlib.suppress(OSError):
                if stat.S_ISREG(os.lstat(path).st_mode):  # a FIFO or device is not the cache's to remove
                    path.unlink()
            return None
        with contextlib.suppress(OSError):
            os.utime(self.folder(key))  # last use, for eviction
        return arrays

    def save(self, key: str, item: str, arrays: dict[str, np.ndarray]) -> bool:
        """Keep ``arrays`` under ``(key, item)``, then evict the oldest entries over the bound.

        Returns whether the entry was written (a failure is logged once, never raised).
        """
        meta = {"key": key, "item": item, "format": FORMAT, "crc32": _checksum(arrays)}
        buffer = io.BytesIO()
        payload = {"__meta__": np.frombuffer(json.dumps(meta).encode(), np.uint8), **arrays}
        np.savez(buffer, **payload)  # type: ignore[arg-type]  # (names are not savez's flags)
        folder = self.folder(key)
        try:
            if folder.is_symlink() or self._path(key, item).is_symlink() or (folder / MARKER).is_symlink():
                raise OutputError(f"{folder}: a symlink in the cache; not writing through it")
            atomic_write(self._path(key, item), buffer.getvalue())
            if not _marked(folder):
                atomic_write(folder / MARKER, folder.name.encode())
            os.utime(folder)
        except (OSError, OutputError) as exc:
            self._warn(f"not saved ({one_line(str(exc))})")
            return False
        self.evict(keep=folder)
        return True

    def entries(self) -> list[tuple[float, int, Path]]:
        """``(last use, bytes, folder)`` of every entry, oldest first.

        An entry is a folder named as one (in full) that holds its `MARKER`; nothing else
        in the cache's folder is an entry, whatever its name.
        """
        out = []
        with contextlib.suppress(OSError):
            for folder in self.root.iterdir():
                if not _ENTRY.fullmatch(folder.name) or folder.is_symlink() or not folder.is_dir() \
                        or not _marked(folder):
                    continue
                with contextlib.suppress(OSError):
                    size = sum(f.stat().st_size for f in _own_files(folder))
                    out.append((folder.stat().st_mtime, size, folder))
        return sorted(out)

    def evict(self, keep: Path | None = None) -> list[Path]:
        """Remove the oldest entries (but ``keep``) until the cache holds at most ``max_bytes``.

        Only the cache's own files go, and the folder once empty; what else a user put in
        an entry stays, with the folder.
        """
        entries = self.entries()
        total = sum(size for _, size, _ in entries)
        removed = []
        for _, size, folder in entries:
            if total <= self.max_bytes:
                break
            if folder == keep:
                continue
            for f in sorted(_own_files(folder), key=lambda f: f.name == MARKER):  # the marker last
                with contextlib.suppress(OSError):
                    f.unlink()
            with contextlib.suppress(OSError):
                folder.rmdir()
            total -= size
            removed.append(folder)
        return removed


def _marked(folder: Path) -> bool:
    """Whether ``folder`` holds the cache's `MARKER` with its own name: an entry the cache made."""
    marker = folder / MARKER
    try:
        if marker.is_symlink():
            return False
        with open_regular(marker) as raw:
            return raw.read(len(folder.name) + 1) == folder.name.encode()
    except (OSError, ValueError):
        return False


def _own_files(folder: Path) -> list[Path]:
    """The files in an entry that the cache writes: its items, its marker, `atomic_write` temporaries."""
    own = []
    for f in folder.iterdir():
        name = f.name
        if (_ITEM_FILE.fullmatch(name) or name == MARKER or (name.startswith(".") and name.endswith(TEMP_SUFFIX))) \
                and stat.S_ISREG(os.lstat(f).st_mode):
            own.append(f)
    return own
