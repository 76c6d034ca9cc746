"""Files read and written safely: bounded reads, and writes of regular files only, atomically.

`read_limited` reads a file only when it is within a limit of `localizer.limits`;
`atomic_write` writes map files and pose exports.

What `atomic_write` does with the path it is given:

* **a regular file, or nothing yet**: the bytes go to a temporary file in the same folder,
  are flushed to disk, and replace the path with one ``os.replace``; readers see the old
  file or the new one, never half, and a failed write (a full disk, a kill) leaves the
  old file as it was.
* **a device, FIFO, socket or folder** (``/dev/null``, ...), or anything under ``/proc``,
  ``/sys`` or ``/dev/fd``, or a symlink through them (``/dev/stdout``, also when stdout is
  a file): refused with `OutputError`; nothing is written.
* **a symlink**: written *through*: its target is replaced (atomically, in the target's
  folder) and the link stays. A link to a special file is refused as that file is; a
  link loop is refused.
* **a missing folder**: created (with its parents) when ``create_parents`` is true (the
  default; the CLI says so on stderr, see `check_target`), refused otherwise. A dangling
  symlink whose target folder is missing is refused.
* **stale temporary files**: temporaries are named ``.NAME.PID.RANDOM.globloc-tmp``; before
  writing, those of the same target left by a process that no longer runs (or older than
  `STALE_AFTER_S`) are removed.
"""

from __future__ import annotations

import contextlib
import os
import stat
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from . import limits
from .errors import LocalizerError, OutputError

TEMP_SUFFIX = ".globloc-tmp"
"""The suffix of `atomic_write`'s temporary files."""

STALE_AFTER_S = 600.0
"""A temporary file older than this is stale even if its process id is in use again."""

_KINDS = (
    (stat.S_ISDIR, "a folder"),
    (stat.S_ISCHR, "a character device"),
    (stat.S_ISBLK, "a block device"),
    (stat.S_ISFIFO, "a FIFO"),
    (stat.S_ISSOCK, "a socket"),
)
_KERNEL_TREES = ("/proc", "/sys", "/dev/fd")


def _read_umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


_UMASK = _read_umask()  # read once: os.umask is process-wide, so never toggle it in threads


@dataclass(frozen=True)
class Target:
    """Where `atomic_write` will put the bytes for a path (see `check_target`).

    Attributes
    ----------
    path : the path as given.
    real : the file that will be replaced: ``path``, or a symlink's final target.
    missing_folder : the folder that writing creates, or ``None`` when it exists.
    """

    path: Path
    real: Path
    missing_folder: Path | None


def check_target(path: str | os.PathLike[str], create_parents: bool = True) -> Target:
    """Check that ``path`` may be written, without writing; raise `OutputError` if not.

    Run it before long work, so that a bad ``--out`` fails at once.
    """
    given = Path(path)
    real = Path(os.path.realpath(given))
    is_link = given.is_symlink()
    try:
        st = os.stat(real)
    except FileNotFoundError:
        st = None
    except OSError as err:
        what = "a symlink loop" if is_link else (err.strerror or str(err))
        raise OutputError(f"{given}: cannot write there ({what})") from err
    if st is not None:
        for test, kind in _KINDS:
            if test(st.st_mode):
                through = f" (the symlink points to {real})" if is_link else ""
                raise OutputError(f"{given}: not a regular file but {kind}{through}; globloc writes regular files only")
    kernel = next((hop for hop in (*_links(given), real) if _in_kernel_tree(hop)), None)
    if kernel is not None:
        raise OutputError(
            f"{given}: not a regular file but a kernel file ({kernel}); globloc writes regular files only"
        )
    folder = real.parent
    missing = None
    if not folder.exists():
        if is_link:
            raise OutputError(f"{given}: the symlink points into a missing folder {folder}")
        if not create_parents:
            raise OutputError(f"{given}: folder {folder} does not exist")
        missing = folder
    elif not folder.is_dir():
        raise OutputError(f"{given}: {folder} is not a folder")
    return Target(given, real, missing)


def _in_kernel_tree(path: Path) -> bool:
    return any(path == Path(t) or Path(t) in path.parents for t in _KERNEL_TREES)


def _links(path: Path) -> list[Path]:
    """The paths a chain of symlinks goes through (``/dev/stdout`` → ``/proc/self/fd/1`` → ...)."""
    hops: list[Path] = []
    current = Path(os.path.abspath(path))
    for _ in range(40):
        try:
            target = os.readlink(current)
        except OSError:
            break
        current = Path(os.path.abspath(current.parent / target))
        hops.append(current)
    return hops


def atomic_write(path: str | os.PathLike[str], content: bytes, *, create_parents: bool = True) -> Path:
    """Write ``content`` to ``path`` atomically, as a regular file (see the module docstring).

    Returns ``path`` (as a `Path`). Raises `OutputError` for a path that is not to be
    written and `OSError` when writing fails (the old file is then untouched and no
    temporary file is left).
    """
    target = check_target(path, create_parents)
    real = target.real
    if target.missing_folder is not None:
        real.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_temporaries(real)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{real.name}.{os.getpid()}.", suffix=TEMP_SUFFIX, dir=real.parent)
    try:
        os.fchmod(fd, 0o666 & ~_UMASK)  # mkstemp makes 0600; a saved map should read like any file
        with os.fdopen(fd, "wb") as tmp:
            tmp.write(content)
            tmp.flush()
            os.fsync(tmp.fileno())
        os.replace(tmp_name, real)
    except BaseException:
        Path(tmp_name).unlink(missing_ok=True)
        raise
    _sync_folder(real.parent)
    return target.path


def remove_stale_temporaries(real: Path) -> list[Path]:
    """Remove `atomic_write` temporaries of ``real`` whose writer is gone; return those removed."""
    prefix = f".{real.name}."
    removed: list[Path] = []
    try:
        entries = list(os.scandir(real.parent))
    except OSError:
        return removed
    now = time.time()
    for entry in entries:
        name = entry.name
        if not (name.startswith(prefix) and name.endswith(TEMP_SUFFIX)):
            continue
        pid_text = name[len(prefix) :].split(".", 1)[0]
        try:
            old = now - entry.stat(follow_symlinks=False).st_mtime > STALE_AFTER_S
        except OSError:
            continue
        if old or (pid_text.isdigit() and not _running(int(pid_text))):
            with contextlib.suppress(OSError):
                os.unlink(entry.path)
                removed.append(Path(entry.path))
    return removed


def _running(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (OverflowError, OSError):  # not ours to signal (PermissionError): it runs
        return True
    return True


def _sync_folder(folder: Path) -> None:
    """Flush the folder entry of a replaced file (best effort: not every file system can)."""
    with contextlib.suppress(OSError):
        fd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def is_file(path: Path, what: str, error: type[LocalizerError]) -> bool:
    """``path.is_file()``, with the errors it lets through (a name too long) as ``error``."""
    try:
        return path.is_file()
    except (OSError, ValueError) as err:
        raise error(f"{path}: cannot read {what} ({getattr(err, 'strerror', None) or err})") from err


def read_limited(path: Path, what: str, limit: str, error: type[LocalizerError]) -> bytes:
    """The bytes of a file, refused (as ``error``) when over the limit named ``limit`` (`localizer.limits`)."""
    most = getattr(limits.active(), limit)
    try:
        size = path.stat().st_size
        if size > most:
            raise error(f"{path}: {what} file has {size} bytes, {limits.over(limit, 'bytes')}")
        with path.open("rb") as raw:
            content = raw.read(most + 1)  # a file whose size stat does not tell (/proc) is read with the cap
    except OSError as err:
        raise error(f"{path}: cannot read {what} ({err.strerror or err})") from err
    if len(content) > most:
        raise error(f"{path}: {what} file has more than {most} bytes (its size on disk says {size}), "
                    f"{limits.over(limit, 'bytes')}")
    return content
