"""A resident ``globloc worker``: one-shot ``globloc localize`` calls without the start-up cost.

A fresh ``globloc localize`` spends most of its time before the search: importing NumPy,
SciPy and Numba and loading the compiled kernels (about 1.5 s on 2 cores), for a search
of about 0.05 s. ``globloc worker`` pays that once and keeps running; the console script
(`app.cli.main`) then hands each ``localize`` command line to it over a Unix socket and
prints what it answers, so the call costs the client's own start (like ``dmypy``).

Safe with several users and maps:

* **one worker per user**: the socket lives in a folder of that user's only
  (``$XDG_RUNTIME_DIR/globloc``, else ``/tmp/globloc-UID``, mode 0700, checked to be the
  user's before use), and the worker answers only a peer of its own uid (``SO_PEERCRED``);
* **the same code**: the client sends a fingerprint of the installed code (paths and
  mtimes of its modules); a worker of other code says so and the client runs the
  command itself, so an upgrade never answers with old code;
* **the same command**: the worker runs the command line as the CLI would, in the
  client's folder and with the client's ``GLOBLOC_*`` and cache variables, one request at a
  time, and answers the exit code, stdout and stderr; maps are read afresh each time (the
  disk cache keeps their prepared fields), so an edited map is never stale;
* **no worker, or one that fails**: the client runs the command itself, as before.

The worker ends after `IDLE_S` without a request, or on ``globloc worker --stop``.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import os
import socket
import stat
import struct
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from .errors import ConfigError

if TYPE_CHECKING:
    import argparse

PROTOCOL = 1
IDLE_S = 1800.0
"""A worker with no request for this long ends (30 minutes)."""
MAX_REQUEST_BYTES = 1 << 20
"""A request is a command line: more than this is no request."""
MAX_ANSWER_BYTES = 64 << 20
_ENV_PREFIXES = ("GLOBLOC_", "XDG_CACHE_HOME", "HOME", "NUMBA_NUM_THREADS")
#: The commands a worker answers: ``localize`` from files (a live ``--ros`` node stays in its own process).
FORWARDED = ("localize",)


def socket_path() -> Path:
    """Where this user's worker listens (the folder is made, 0700, if missing)."""
    runtime = os.environ.get("XDG_RUNTIME_DIR", "")
    base = Path(runtime) / "globloc" if runtime and os.path.isdir(runtime) else Path(f"/tmp/globloc-{os.getuid()}")
    return base / "worker.sock"


def _private_folder(folder: Path, create: bool) -> bool:
    """Whether ``folder`` is a folder of this user's that nobody else may enter (made so when ``create``)."""
    if create:
        with contextlib.suppress(FileExistsError):
            folder.mkdir(mode=0o700, parents=True)
    try:
        st = os.lstat(folder)
    except OSError:
        return False
    return stat.S_ISDIR(st.st_mode) and st.st_uid == os.getuid() and not st.st_mode & 0o077


def code_id() -> str:
    """A fingerprint of the installed code: a worker answers only a client of the same."""
    root = Path(__file__).resolve().parent.parent
    h = hashlib.sha256(str(root).encode())
    for package in ("localizer", "app"):
        for path in sorted((root / package).rglob("*.py")):
            with contextlib.suppress(OSError):
                st = path.stat()
                h.update(f"{path.relative_to(root)}:{st.st_mtime_ns}:{st.st_size};".encode())
    return h.hexdigest()[:32]


def _env_subset() -> dict[str, str]:
    return {k: v for k, v in os.environ.items() if k.startswith(_ENV_PREFIXES)}


def _send(conn: socket.socket, doc: dict[str, object]) -> None:
    data = json.dumps(doc).encode()
    conn.sendall(struct.pack("!I", len(data)) + data)


def _receive(conn: socket.socket, most: int) -> dict[str, object]:
    head = _read_exactly(conn, 4)
    (size,) = struct.unpack("!I", head)
    if size > most:
        raise ValueError(f"a message of {size} bytes, over {most}")
    doc = json.loads(_read_exactly(conn, size))
    if not isinstance(doc, dict):
        raise ValueError("not a JSON object")
    return doc


def _read_exactly(conn: socket.socket, n: int) -> bytes:
    chunks, got = [], 0
    while got < n:
        chunk = conn.recv(min(n - got, 1 << 20))
        if not chunk:
            raise ConnectionError("the other side closed the connection")
        chunks.append(chunk)
        got += len(chunk)
    return b"".join(chunks)


# ------------------------------------------------------------------------------- the client
def forward(argv: Sequence[str]) -> tuple[int, str, str] | None:
    """``(exit code, stdout, stderr)`` of ``argv`` as this user's worker ran it, or ``None``.

    ``None`` when the command is not one a worker answers, when no worker of this code
    runs, or when it fails in any way: then the caller runs the command itself.
    """
    if not argv or argv[0] not in FORWARDED or "--ros" in argv:
        return None
    if os.environ.get("GLOBLOC_NO_WORKER", "").strip().lower() in ("1", "true", "yes", "on"):
        return None
    answer = _ask({"argv": list(argv), "cwd": os.getcwd(), "env": _env_subset()}, None, MAX_ANSWER_BYTES)
    if answer is None:
        return None
    rc, out, err = answer.get("rc"), answer.get("stdout"), answer.get("stderr")
    if not isinstance(rc, int) or not isinstance(out, str) or not isinstance(err, str):
        return None  # "other code", or not a worker's answer
    return rc, out, err


def stop() -> bool:
    """Ask this user's worker to end; whether one was running."""
    return _control("stop")


def status() -> bool:
    """Whether a worker of this code answers for this user."""
    return _control("status")


def _control(what: str) -> bool:
    answer = _ask({"control": what}, 5.0, MAX_REQUEST_BYTES)
    return answer is not None and answer.get("ok") is True


def _ask(doc: dict[str, object], answer_s: float | None, most: int) -> dict[str, object] | None:
    """The answer of this user's worker to ``doc`` (``None``: no worker, or it failed).

    ``answer_s``: how long to wait for the answer (``None``: as long as a search takes).
    """
    path = socket_path()
    if not _private_folder(path.parent, create=False):
        return None
    try:
        with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as conn:
            conn.settimeout(0.5)
            conn.connect(str(path))
            conn.settimeout(answer_s)
            _send(conn, {"protocol": PROTOCOL, "code": code_id(), **doc})
            return _receive(conn, most)
    except (OSError, ValueError, ConnectionError):
        return None


# ------------------------------------------------------------------------------- the worker
def run_worker(run: Callable[[list[str]], int], idle_s: float = IDLE_S,
               ready: Callable[[Path], None] | None = None) -> int:
    """Serve this user's requests with ``run`` (the CLI's ``main``) until idle for ``idle_s`` seconds.

    Raises `ConfigError` when another worker already answers, or the socket's folder is
    not this user's alone.
    """
    path = socket_path()
    if not _private_folder(path.parent, create=True):
        raise ConfigError(f"{path.parent}: not a folder of this user's alone (mode 0700); the worker needs one")
    if status():
        raise ConfigError(f"a globloc worker already runs for this user ({path}); globloc worker --stop ends it")
    with contextlib.suppress(FileNotFoundError):
        path.unlink()  # a socket left by a worker that was killed
    me = code_id()
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as server:
        server.bind(str(path))
        os.chmod(path, 0o600)
        server.listen(8)
        if ready is not None:
            ready(path)
        try:
            _serve(server, run, me, idle_s)
        finally:
            with contextlib.suppress(OSError):
                if path.exists() and stat.S_ISSOCK(path.lstat().st_mode):
                    path.unlink()
    return 0


def _serve(server: socket.socket, run: Callable[[list[str]], int], me: str, idle_s: float) -> None:
    last = time.monotonic()
    while True:
        server.settimeout(max(0.1, idle_s - (time.monotonic() - last)))
        try:
            conn, _ = server.accept()
        except TimeoutError:
            return
        with conn:
            if not _same_user(conn):
                continue
            try:
                conn.settimeout(10.0)  # a request arrives at once; only the answer may take long
                request = _receive(conn, MAX_REQUEST_BYTES)
                conn.settimeout(None)
            except (OSError, ValueError, ConnectionError):
                continue
            if request.get("protocol") == PROTOCOL and request.get("control") == "stop":  # of any code
                with contextlib.suppress(OSError):
                    _send(conn, {"ok": True})
                return
            if request.get("protocol") != PROTOCOL or request.get("code") != me:
                with contextlib.suppress(OSError):
                    _send(conn, {"other_code": True})
                continue
            if "control" in request:  # status
                with contextlib.suppress(OSError):
                    _send(conn, {"ok": True})
                continue
            answer = _answer(request, run)
            with contextlib.suppress(OSError):
                _send(conn, answer)
            last = time.monotonic()


def _same_user(conn: socket.socket) -> bool:
    try:
        creds = conn.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, struct.calcsize("3i"))
    except (OSError, AttributeError):
        return False
    _, uid, _ = struct.unpack("3i", creds)
    return bool(uid == os.getuid())


def _answer(request: dict[str, object], run: Callable[[list[str]], int]) -> dict[str, object]:
    argv, cwd, env = request.get("argv"), request.get("cwd"), request.get("env")
    if not (isinstance(argv, list) and all(isinstance(a, str) for a in argv) and argv and argv[0] in FORWARDED
            and isinstance(cwd, str) and isinstance(env, dict)
            and all(isinstance(k, str) and isinstance(v, str) and k.startswith(_ENV_PREFIXES) for k, v in env.items())):
        return {"other_code": True}
    out, err = io.StringIO(), io.StringIO()
    with _as_client(cwd, {str(k): str(v) for k, v in env.items()}), \
            contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            rc = run(list(argv))
        except SystemExit as done:  # argparse: a bad flag, or --help
            rc = done.code if isinstance(done.code, int) else (0 if done.code is None else 2)
    return {"rc": rc, "stdout": out.getvalue(), "stderr": err.getvalue()}


@contextlib.contextmanager
def _as_client(cwd: str, env: dict[str, str]) -> Iterator[None]:
    """The client's folder and variables for one request, the worker's own again after it."""
    here, before = os.getcwd(), _env_subset()
    try:
        for key in before:
            if key not in env:
                del os.environ[key]
        os.environ.update(env)
        os.chdir(cwd)
        yield
    finally:
        os.chdir(here)
        for key in list(_env_subset()):
            del os.environ[key]
        os.environ.update(before)


def print_answer(answer: tuple[int, str, str]) -> int:
    """Print a worker's answer as the command would have; a stdout that cannot take it is one line, exit 2."""
    rc, out, err = answer
    if err:
        with contextlib.suppress(OSError, ValueError):
            sys.stderr.write(err)
            sys.stderr.flush()
    try:
        sys.stdout.write(out)
        sys.stdout.flush()
    except BrokenPipeError:
        with contextlib.suppress(OSError, ValueError):
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
            os.close(devnull)
    except OSError as failure:
        with contextlib.suppress(OSError, ValueError):
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
            os.close(devnull)
            print(f"globloc: error: stdout: cannot write the output ({failure.strerror or failure})",
                  file=sys.stderr)
        return 2
    return rc


# ------------------------------------------------------------------------------- the command
def add_worker_parser(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """``globloc worker [--idle-minutes M] [--stop | --status]``."""
    worker = sub.add_parser("worker", help="keep a resident worker that answers this user's 'globloc localize' "
                                           "at once (no start-up cost); runs in the foreground")
    worker.add_argument("--idle-minutes", type=float, default=IDLE_S / 60.0, metavar="M",
                        help=f"end after M minutes [min] without a request ({IDLE_S / 60.0:g})")
    what = worker.add_mutually_exclusive_group()
    what.add_argument("--stop", action="store_true", help="end this user's worker")
    what.add_argument("--status", action="store_true", help="say whether a worker of this code runs (exit 0) "
                                                            "or not (exit 1)")


def cmd_worker(args: argparse.Namespace, run: Callable[[list[str]], int]) -> int:
    """``globloc worker``: serve this user's ``localize`` calls with ``run`` until idle."""
    import math

    if args.stop:
        print("stopped this user's globloc worker" if stop() else "no globloc worker runs for this user")
        return 0
    if args.status:
        running = status()
        print(f"a globloc worker runs for this user ({socket_path()})" if running
              else "no globloc worker of this code runs for this user")
        return 0 if running else 1
    if not (math.isfinite(args.idle_minutes) and 0.0 < args.idle_minutes <= 7 * 24 * 60):
        raise ConfigError(f"--idle-minutes must lie in (0, 10080], got {args.idle_minutes!r}")
    if status():  # before the warm-up: say it at once
        raise ConfigError(f"a globloc worker already runs for this user ({socket_path()}); globloc worker --stop "
                          "ends it")
    from .warm import warm_up

    warm_up()  # load (or compile) the kernels once, before the first request

    def ready(path: Path) -> None:
        print(f"globloc worker: ready on {path}; 'globloc localize' uses it (ends after "
              f"{args.idle_minutes:g} min idle, or with globloc worker --stop)", flush=True)

    return run_worker(run, args.idle_minutes * 60.0, ready)
