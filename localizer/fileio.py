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

What a command may *replace* (`Guard`, the one rule for every file a user names: ``--out``,
``serve --out``, ``bench --out-dir`` and ``--json``): never a file that is an input of the same
command (the same file by device and inode, through any symlink or hard link, or a file
inside an input folder), even with ``--force``; and an existing file only when globloc
wrote it (its content says so: `is_pose_yaml`, `is_saved_map_yaml`, ...) or it is empty,
unless ``--force`` is given. A typo of tab completion then costs an error line, not a map.

Reading: `open_regular` opens a file only when it is a regular one (a FIFO would block
``open`` forever, ``/dev/zero`` never ends), and `read_limited` reads one within a limit.
"""

from __future__ import annotations

import contextlib
import os
import re
import stat
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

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


OWN_PROBE_BYTES = 64 << 10
"""How much of an existing file `Guard` reads to recognise it as globloc's (its own files are smaller)."""


@dataclass(frozen=True)
class Guard:
    """What a writer must not replace (the rule in the module docstring).

    Attributes
    ----------
    ours : recognises, from the first `OWN_PROBE_BYTES` of a file, one that this writer wrote.
    what : what the writer writes, for the message ("pose file").
    inputs : ``(flag, path)`` of the command's inputs, never replaced (``("--map", m.yaml)``).
    force : replace an existing file that is not globloc's (``--force``); never an input.
    """

    ours: Callable[[bytes], bool]
    what: str
    inputs: Sequence[tuple[str, Path]] = ()
    force: bool = False


def check_target(path: str | os.PathLike[str], create_parents: bool = True, guard: Guard | None = None) -> Target:
    """Check that ``path`` may be written, without writing; raise `OutputError` if not.

    Run it before long work, so that a bad ``--out`` fails at once; with ``guard``, an
    existing file is replaced only as `Guard` allows.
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
    if guard is not None:
        _check_replace(given, real, st, guard)
    return Target(given, real, missing)


def _check_replace(given: Path, real: Path, st: os.stat_result | None, guard: Guard) -> None:
    """Raise `OutputError` when ``guard`` forbids replacing ``real`` (``st``: its stat, or ``None``)."""
    for flag, source in guard.inputs:
        if _same_or_inside(real, st, Path(source)):
            raise OutputError(f"{given}: is an input of this command ({flag} {source}); "
                              "not replacing it (pick another file)")
    if st is None or st.st_size == 0 or guard.force:
        return
    why = None
    if st.st_uid != os.geteuid():
        why = f"owned by another user (uid {st.st_uid})"
    elif not st.st_mode & 0o222:
        why = "read-only"
    elif not guard.ours(_probe(real)):
        why = f"not a {guard.what} that globloc wrote"
    if why is not None:
        raise OutputError(f"{given}: exists and is {why}; not replacing it (--force replaces it)")


def _same_or_inside(real: Path, st: os.stat_result | None, source: Path) -> bool:
    """Whether the file ``real`` is the input ``source``, or lies inside the input folder ``source``."""
    try:
        src = os.stat(source)
    except (OSError, ValueError):
        return False
    if stat.S_ISDIR(src.st_mode):
        return Path(os.path.realpath(source)) in real.parents
    return st is not None and (st.st_dev, st.st_ino) == (src.st_dev, src.st_ino)


def _probe(real: Path) -> bytes:
    """The head of an existing regular file, or ``b""`` when it cannot be read (then it is not ours)."""
    try:
        with open_regular(real) as raw:
            return raw.read(OWN_PROBE_BYTES + 1)
    except (OSError, ValueError):
        return b""


_N = r"[-+]?(?:[0-9][0-9.eE+-]*|\.inf|\.nan)"  # a YAML float or int
_POSE_YAML = re.compile(
    r"(?:#[^\n]*\n)*header:\n  stamp:\n    sec: [0-9]+\n    nanosec: [0-9]+\n  frame_id: \"[A-Za-z0-9_./-]*\"\n"
    rf"pose:\n  pose:\n    position:\n(?:      [xyz]: {_N}\n){{3}}"
    rf"    orientation:\n(?:      [xyzw]: {_N}\n){{4}}"
    r"  covariance: \[[-+0-9.eEinfa,\s]*\]\n(?:#[^\n]*\n)*"
)
_MAP_YAML = re.compile(
    rf"image: [^\n/]+\.pgm\nmode: trinary\nresolution: {_N}\norigin: \[{_N}, {_N}, {_N}\]\nnegate: 0\n"
    r"occupied_thresh: 0\.65\nfree_thresh: 0\.196\n"
)


def is_pose_yaml(head: bytes) -> bool:
    """Whether ``head`` is a whole pose file as globloc writes it (`localizer.export.pose_with_covariance_yaml`)."""
    return _POSE_YAML.fullmatch(head.decode("ascii", "replace")) is not None


def is_saved_map_yaml(head: bytes) -> bool:
    """Whether ``head`` is a whole map YAML as `localizer.maps.save_map` writes it (``bench --out-dir``)."""
    return _MAP_YAML.fullmatch(head.decode("ascii", "replace")) is not None


def is_profile_yaml(head: bytes) -> bool:
    """Whether ``head`` begins a map profile as ``globloc calibrate`` writes it."""
    return head.startswith(b"# globloc map profile:")


def is_bench_json(head: bytes) -> bool:
    """Whether ``head`` begins a ``globloc bench --json`` file (``{"command": [...``)."""
    return head.startswith(b'{"command": [')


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


def atomic_write(path: str | os.PathLike[str], content: bytes, *, create_parents: bool = True,
                 guard: Guard | None = None) -> Path:
    """Write ``content`` to ``path`` atomically, as a regular file (see the module docstring).

    Returns ``path`` (as a `Path`). Raises `OutputError` for a path that is not to be
    written (or, with ``guard``, not to be replaced) and `OSError` when writing fails (the
    old file is then untouched and no temporary file is left).
    """
    target = check_target(path, create_parents, guard)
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


def open_regular(path: str | os.PathLike[str]) -> BinaryIO:
    """``open(path, "rb")``, for a regular file only; else `ValueError` naming what it is.

    Opened without blocking and checked on the open descriptor, so that a FIFO (whose
    ``open`` would wait for a writer forever) or a device swapped in after a ``stat`` is
    refused, never read.
    """
    fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    try:
        mode = os.fstat(fd).st_mode
        if not stat.S_ISREG(mode):
            kind = next((k for test, k in _KINDS if test(mode)), "a special file")
            raise ValueError(f"not a regular file but {kind}")
        os.set_blocking(fd, True)
        return os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise


def read_capped(raw: BinaryIO, most: int) -> bytes:
    """The bytes of an open file up to ``most + 1`` (one more tells the caller it is over).

    Read in steps from the size the file says it has, so that no buffer of ``most`` bytes
    is allocated for a small file, and a file of unknown size (``/proc``: size 0) is
    read no further than the cap.
    """
    try:
        size = os.fstat(raw.fileno()).st_size
    except (OSError, ValueError, AttributeError):
        size = 0
    chunks: list[bytes] = []
    got, step = 0, min(size, most) + 1 if size else 1 << 16
    while got <= most:
        chunk = raw.read(min(step, most + 1 - got))
        if not chunk:
            break
        chunks.append(chunk)
        got += len(chunk)
        step = 1 << 20
    return chunks[0] if len(chunks) == 1 else b"".join(chunks)


def read_limited(path: Path, what: str, limit: str, error: type[LocalizerError]) -> bytes:
    """The bytes of a regular file, refused (as ``error``) when over the limit named ``limit`` (`localizer.limits`)."""
    most = getattr(limits.active(), limit)
    try:
        with open_regular(path) as raw:
            size = os.fstat(raw.fileno()).st_size
            if size > most:
                raise error(f"{path}: {what} file has {size} bytes, {limits.over(limit, 'bytes')}")
            data = read_capped(raw, most)  # a file whose size stat does not tell (/proc) is read with the cap
    except (OSError, ValueError) as err:
        raise error(f"{path}: cannot read {what} ({getattr(err, 'strerror', None) or err})") from err
    if len(data) > most:  # grew while read, or stat did not tell
        raise error(f"{path}: {what} file has more than {most} bytes (its size on disk says {size}), "
                    f"{limits.over(limit, 'bytes')}")
    return data
