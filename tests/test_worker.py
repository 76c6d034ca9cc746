"""The resident worker (issue 18): ``globloc localize`` answered by ``globloc worker``, the same
output as the command run by itself, and never a worker of another user or of other code."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from localizer import worker

from .wait import wait_until

ROOT = Path(__file__).resolve().parents[1]
DEMO_MAP = ROOT / "static_maps" / "intel.yaml"
DEMO_SCAN = ROOT / "static_maps" / "intel_scan.yaml"
GLOBLOC = shutil.which("globloc", path=str(Path(sys.executable).parent))

pytestmark = pytest.mark.skipif(GLOBLOC is None, reason="needs the globloc console script of this venv")


def _env(runtime: Path, **extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k != "GLOBLOC_NO_WORKER"}
    env.update(XDG_RUNTIME_DIR=str(runtime), **extra)
    return env


@pytest.fixture()
def runtime(tmp_path: Path) -> Path:
    folder = tmp_path / "run"
    folder.mkdir(mode=0o700)
    return folder


@pytest.fixture()
def running(runtime: Path, tmp_path: Path):
    """A worker for this test's own runtime folder (no other test or user sees it)."""
    log = tmp_path / "worker.log"
    with log.open("w") as out:
        proc = subprocess.Popen([GLOBLOC, "worker", "--idle-minutes", "5"], env=_env(runtime), stdout=out,
                                stderr=subprocess.STDOUT)
    try:
        wait_until(lambda: "ready" in log.read_text() or proc.poll() is not None, timeout=300.0,
                   what="the worker is ready")
        assert proc.poll() is None, log.read_text()
        yield proc
    finally:
        subprocess.run([GLOBLOC, "worker", "--stop"], env=_env(runtime), capture_output=True, timeout=60)
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()


def _localize(runtime: Path, cwd: Path, *args: str, **env: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([GLOBLOC, "localize", *args], env=_env(runtime, **env), cwd=cwd, capture_output=True,
                          text=True, timeout=300)


def _without_time(text: str) -> str:
    return re.sub(r"time: total .*\n", "", text)


def test_the_worker_answers_as_the_command_itself_would(running, runtime: Path, tmp_path: Path) -> None:
    args = ("--map", str(DEMO_MAP), "--scan", str(DEMO_SCAN), "--out", "pose.yaml")
    alone = _localize(runtime, tmp_path, *args, GLOBLOC_NO_WORKER="1")
    (tmp_path / "pose.yaml").unlink()
    served = _localize(runtime, tmp_path, *args)
    assert served.returncode == alone.returncode == 0, served.stderr
    assert _without_time(served.stdout) == _without_time(alone.stdout)
    assert (tmp_path / "pose.yaml").is_file()  # written in the client's folder, not the worker's
    # an error is the same one line, exit 2
    bad = _localize(runtime, tmp_path, "--map", str(tmp_path / "missing.yaml"), "--scan", str(DEMO_SCAN))
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1 and bad.stderr.startswith("globloc: error:")
    # a bad flag: argparse's usage and exit 2, as without a worker
    flag = _localize(runtime, tmp_path, "--no-such-flag")
    assert flag.returncode == 2 and "unrecognized arguments" in flag.stderr
    assert subprocess.run([GLOBLOC, "worker", "--status"], env=_env(runtime), capture_output=True,
                          timeout=60).returncode == 0


def test_the_client_runs_the_command_itself_without_a_worker_of_its_own_code(running, runtime: Path,
                                                                             monkeypatch) -> None:
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(runtime))
    argv = ["localize", "--map", str(DEMO_MAP), "--scan", str(DEMO_SCAN)]
    monkeypatch.setattr(worker, "code_id", lambda: "other code")
    assert worker.forward(argv) is None  # the worker says "other code"; the client runs it itself
    monkeypatch.undo()
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(runtime))
    assert worker.forward(["localize", "--ros"]) is None  # a live node is never forwarded
    assert worker.forward(["bench"]) is None
    monkeypatch.setenv("GLOBLOC_NO_WORKER", "1")
    assert worker.forward(argv) is None
    monkeypatch.delenv("GLOBLOC_NO_WORKER")
    answer = worker.forward(argv)
    assert answer is not None and answer[0] == 0 and "verdict: trusted" in answer[1]


def test_a_folder_others_may_enter_is_never_used(runtime: Path, monkeypatch) -> None:
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(runtime))
    folder = worker.socket_path().parent
    folder.mkdir(mode=0o755)
    os.chmod(folder, 0o755)
    assert worker.forward(["localize", "--map", "m.yaml"]) is None
    with pytest.raises(worker.ConfigError, match="0700"):
        worker.run_worker(lambda argv: 0, idle_s=0.1)


@pytest.mark.skipif(os.getuid() != 0, reason="needs root to act as another user")
def test_another_user_never_reaches_the_worker(running, runtime: Path, monkeypatch) -> None:
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(runtime))
    os.chmod(runtime, 0o755)  # even with the runtime folder open, the worker's own folder is 0700
    argv = ["localize", "--map", str(DEMO_MAP), "--scan", str(DEMO_SCAN)]
    child = os.fork()
    if child == 0:  # another user: nobody
        try:
            os.setgid(65534)
            os.setuid(65534)
            os._exit(0 if worker.forward(argv) is None and not worker.status() else 1)
        except BaseException as err:
            os.write(2, f"{type(err).__name__}: {err}\n".encode())
            os._exit(2)
    _, status = os.waitpid(child, 0)
    assert os.waitstatus_to_exitcode(status) == 0
    assert worker.forward(argv) is not None  # while this user is answered


def test_an_idle_worker_ends_by_itself_and_removes_its_socket(runtime: Path, tmp_path: Path) -> None:
    proc = subprocess.run([GLOBLOC, "worker", "--idle-minutes", "0.02"], env=_env(runtime), capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0 and "ready" in proc.stdout, proc.stderr
    assert not (runtime / "globloc" / "worker.sock").exists()
    bad = subprocess.run([GLOBLOC, "worker", "--idle-minutes", "nan"], env=_env(runtime), capture_output=True,
                         text=True, timeout=300)
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1


def test_a_second_worker_is_refused_in_one_line(running, runtime: Path) -> None:
    started = time.monotonic()
    again = subprocess.run([GLOBLOC, "worker"], env=_env(runtime), capture_output=True, text=True, timeout=300)
    assert again.returncode == 2 and "already runs" in again.stderr and again.stderr.count("\n") == 1
    assert time.monotonic() - started < 300
    assert running.poll() is None  # the first one goes on
