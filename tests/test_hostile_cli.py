"""Every hostile case of issue 9 through the CLI: exit 2, one line on stderr, no traceback,
within 5 s and 500 MB peak RSS for the process.

Starting ``globloc`` costs about 1.5 s of imports, so the cases run in children forked
from one warm process (`_serve`, started once per module) that has imported what
``globloc localize`` imports: each child runs `localizer.cli.main` as the console script
does, with stdout and stderr on files, and its peak RSS and CPU time come from
``wait4``. Its time counts the parent's imports too. A forked child does not count the
shared-library pages it never touches, so its RSS is raised by the difference between a
fresh ``python -m localizer.cli`` and a child on the same trivial error (measured once).
A hang is a child still running after `HANG_S`. `test_a_fresh_process_on_the_10000_png`
checks one case in a real fresh process.
"""

from __future__ import annotations

import contextlib
import json
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.test_hostile_files import CASES, Case, valid_map, valid_scan

LIMIT_S = 5.0
LIMIT_RSS_MB = 500.0
HANG_S = 60.0
ROOT = Path(__file__).resolve().parent.parent


def _serve(import_s: float) -> None:
    """The warm process: one JSON request per line on stdin, one JSON answer per line on stdout.

    ``import_s`` is the CPU time the process took to import this module (and the library).
    """
    import signal

    from localizer import api, cli, maps, scans  # noqa: F401  (what `globloc localize` imports)

    answer = sys.stdout
    for line in sys.stdin:
        req = json.loads(line)
        out_path, err_path = req["stdout"], req["stderr"]
        pipe = os.pipe() if req.get("closed_pipe") else None
        start = time.monotonic()
        pid = os.fork()
        if pid == 0:  # the child: globloc with its own stdout and stderr
            signal.alarm(int(HANG_S))
            if pipe is not None:
                os.close(pipe[0])  # nobody reads: the first write gets EPIPE
                os.dup2(pipe[1], 1)
            else:
                os.dup2(os.open(out_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC), 1)
            os.dup2(os.open(err_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC), 2)
            def guarded_replace(src: str, dst: str, real: object = os.replace) -> None:
                if os.path.realpath(dst).startswith(("/dev/", "/proc/", "/sys/")):  # never, whatever the code does
                    raise AssertionError(f"tried to replace {dst}")
                real(src, dst)  # type: ignore[operator]

            os.replace = guarded_replace  # type: ignore[assignment]
            try:
                rc = cli.main(req["argv"])
            except SystemExit as exc:
                rc = exc.code if isinstance(exc.code, int) else 2
            except BaseException:
                import traceback

                traceback.print_exc()
                rc = 99
            with contextlib.suppress(BrokenPipeError):
                sys.stdout.flush()
            sys.stderr.flush()
            os._exit(rc)
        if pipe is not None:
            os.close(pipe[0])
            os.close(pipe[1])
        _, status, usage = os.wait4(pid, 0)
        answer.write(json.dumps({
            "rc": os.waitstatus_to_exitcode(status),
            "wall_s": time.monotonic() - start,
            "cpu_s": usage.ru_utime + usage.ru_stime + import_s,
            "rss_mb": usage.ru_maxrss / 1024.0,
            "import_s": import_s,
        }) + "\n")
        answer.flush()


class _Harness:
    def __init__(self) -> None:
        env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)}
        boot = "import time; t = time.process_time(); from tests.test_hostile_cli import _serve; " \
               "_serve(time.process_time() - t)"
        self.proc = subprocess.Popen([sys.executable, "-c", boot], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     text=True, cwd=ROOT, env=env)
        self.rss_offset_mb = 0.0
        trivial = ["localize", "--map", "/nonexistent/map.yaml", "--scan", "x.yaml"]
        with tempfile.TemporaryDirectory() as tmp:
            child = float(str(self.run(trivial, Path(tmp))["rss_mb"]))
        self.rss_offset_mb = max(0.0, float(str(_fresh(trivial)["rss_mb"])) - child)

    def run(self, argv: list[str], folder: Path, closed_pipe: bool = False) -> dict[str, object]:
        assert self.proc.stdin is not None and self.proc.stdout is not None
        out, err = folder / "stdout.txt", folder / "stderr.txt"
        req = {"argv": argv, "stdout": str(out), "stderr": str(err), "closed_pipe": closed_pipe}
        self.proc.stdin.write(json.dumps(req) + "\n")
        self.proc.stdin.flush()
        answer: dict[str, object] = json.loads(self.proc.stdout.readline())
        answer["rss_mb"] = float(str(answer["rss_mb"])) + self.rss_offset_mb
        answer["stdout"] = "" if closed_pipe else out.read_text(errors="replace")
        answer["stderr"] = err.read_text(errors="replace")
        return answer

    def close(self) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.close()
        self.proc.wait(timeout=30)


@pytest.fixture(scope="module")
def harness() -> Iterator[_Harness]:
    h = _Harness()
    yield h
    h.close()


@pytest.fixture(scope="module")
def folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("hostile_cli")


def _check_one_line(result: dict[str, object], expect: str) -> None:
    err = str(result["stderr"])
    assert result["rc"] == 2, result
    lines = err.splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("globloc: error: ") and expect in lines[0], lines[0]
    assert "Traceback" not in err
    assert float(str(result["cpu_s"])) < LIMIT_S, result
    assert float(str(result["rss_mb"])) < LIMIT_RSS_MB, result


@pytest.mark.parametrize("case", CASES, ids=lambda c: c.name)
def test_hostile_case_exits_2_with_one_line(harness: _Harness, folder: Path, case: Case) -> None:
    sub = folder / case.name
    sub.mkdir()
    result = harness.run(case.build(sub), sub)
    _check_one_line(result, case.expect)


def test_json_into_a_closed_pipe_is_quiet(harness: _Harness, tmp_path: Path) -> None:
    out = tmp_path / "sub" / "pose.yaml"
    argv = ["localize", "--map", str(valid_map(tmp_path)), "--scan", str(valid_scan(tmp_path)), "--json",
            "--out", str(out)]
    result = harness.run(argv, tmp_path, closed_pipe=True)
    assert result["rc"] == 0, result
    assert result["stderr"] == f"globloc: note: created folder {out.parent}\n"
    assert out.is_file()  # the pipe broke, the run went on


def test_out_symlink_is_written_through(harness: _Harness, tmp_path: Path) -> None:
    target = tmp_path / "real.yaml"
    target.write_text("")  # empty: globloc may replace it (a file of other content needs --force, issue 19)
    link = tmp_path / "link.yaml"
    link.symlink_to(target)
    argv = ["localize", "--map", str(valid_map(tmp_path)), "--scan", str(valid_scan(tmp_path)), "--out", str(link)]
    result = harness.run(argv, tmp_path)
    assert result["rc"] == 0 and result["stderr"] == "", result
    assert link.is_symlink() and target.read_text().startswith("header:")


_FRESH = """
import atexit, os, sys
def _peak():  # VmHWM is this process's own peak; ru_maxrss would include the forking parent's
    with open("/proc/self/status") as f, open(os.environ["GLOBLOC_TEST_PEAK"], "w") as out:
        out.write(next(line.split()[1] for line in f if line.startswith("VmHWM:")))
atexit.register(_peak)
from localizer.cli import main
sys.exit(main(sys.argv[1:]))
"""


def _fresh(argv: list[str]) -> dict[str, object]:
    """Run the CLI in a fresh interpreter; its rc, stderr, CPU time and peak RSS (its own VmHWM)."""
    with tempfile.TemporaryFile() as err, tempfile.TemporaryDirectory() as tmp:
        peak = Path(tmp) / "peak_kb"
        env = {**os.environ, "GLOBLOC_TEST_PEAK": str(peak)}
        proc = subprocess.Popen([sys.executable, "-c", _FRESH, *argv], stdout=subprocess.DEVNULL,
                                stderr=err, cwd=ROOT, env=env)
        start = time.monotonic()
        _, status, usage = os.wait4(proc.pid, 0)
        proc.returncode = os.waitstatus_to_exitcode(status)
        err.seek(0)
        text = err.read().decode(errors="replace")
        rss_mb = int(peak.read_text()) / 1024.0
    return {"rc": proc.returncode, "stderr": text, "cpu_s": usage.ru_utime + usage.ru_stime,
            "rss_mb": rss_mb, "wall_s": time.monotonic() - start}


def test_a_fresh_process_on_the_10000_png(tmp_path: Path) -> None:
    """The same contract for a real ``python -m localizer.cli`` process, imports included."""
    argv = next(c for c in CASES if c.name == "png_10000x10000").build(tmp_path)
    _check_one_line(_fresh(argv), "image of 10000x10000 pixels is too large")
