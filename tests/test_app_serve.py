"""``globloc serve`` before its server starts (issue 9): host and port checked, limits, warnings.

A bad ``--host`` or ``--port`` exits with 2 and one line, at once (viser used to hang on
both); a host other than loopback prints a warning; the ``--max-*`` flags of
`localizer.cli` are taken. The page's own guards (`app.guard`) are tested here too.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from app import guard
from app.cli import DEMO_MAP, DEMO_SCAN, check_address
from localizer import ConfigError, MapError, OccupancyMap

ROOT = Path(__file__).resolve().parent.parent
SERVE = [sys.executable, "-c", "import sys; from app.cli import main; sys.exit(main())", "serve"]


def _serve(*args: str, timeout: float = 20.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*SERVE, *args], cwd=ROOT, capture_output=True, text=True, timeout=timeout,
                          env={**os.environ, "PYTHONPATH": str(ROOT)})


@pytest.mark.parametrize(("args", "expect"), [
    (("--port", "70000"), "--port must lie in [0, 65535], got 70000"),
    (("--port", "-1"), "--port must lie in [0, 65535], got -1"),
    (("--host", "256.1.1.1", "--port", "0"), "--host 256.1.1.1: not a valid IP address"),
    (("--host", "10.255.255.1", "--port", "0"), "--host 10.255.255.1: cannot listen there"),
    (("--host", "bad host", "--port", "0"), "not an IP address or a host name"),
    (("--host", "nosuchhost.invalid", "--port", "0"), "--host nosuchhost.invalid: cannot resolve it"),
    (("--port", "http"), "argument --port: invalid int value"),
    (("--max-beams", "10", "--port", "0"), "over the limit of 10 (--max-beams)"),
])
def test_serve_refuses_in_one_line_before_starting(args: tuple[str, ...], expect: str) -> None:
    t0 = time.monotonic()
    done = _serve(*args)
    assert time.monotonic() - t0 < 15.0
    assert done.returncode == 2, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("globloc: error: ") and expect in lines[0], done.stderr
    assert "Traceback" not in done.stderr and "open http" not in done.stdout


def test_a_host_other_than_loopback_is_warned_about() -> None:
    proc = subprocess.Popen([*SERVE, "--host", "0.0.0.0", "--port", "0"], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env={**os.environ, "PYTHONPATH": str(ROOT)})
    try:
        assert proc.stderr is not None
        line = proc.stderr.readline()
        assert line.startswith("globloc: warning: --host 0.0.0.0 is not loopback: anyone who can reach"), line
    finally:
        proc.terminate()
        proc.wait(timeout=20)


@pytest.mark.parametrize(("host", "loopback"), [("127.0.0.1", True), ("localhost", True), ("0.0.0.0", False)])
def test_check_address_says_whether_the_host_is_loopback(host: str, loopback: bool) -> None:
    assert check_address(host, 8080) is loopback


def test_check_address_names_the_bad_value() -> None:
    with pytest.raises(ConfigError, match=r"--host bad\\x1bhost: not an IP address"):
        check_address("bad\x1bhost", 8080)


def _grid(resolution: float, origin: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> OccupancyMap:
    data = np.zeros((20, 20), np.int8)
    data[[0, -1], :] = 100
    return OccupancyMap(data, resolution, origin, source="bad.yaml")


@pytest.mark.parametrize(("resolution", "origin"), [(1e300, (0.0, 0.0, 0.0)), (math.inf, (0.0, 0.0, 0.0)),
                                                    (0.05, (1e308, 0.0, 0.0)), (0.05, (math.nan, 0.0, 0.0)),
                                                    (1e6, (0.0, 0.0, 0.0))])
def test_a_map_the_page_cannot_draw_is_refused(resolution: float, origin: tuple[float, float, float]) -> None:
    with pytest.raises(MapError, match="bad.yaml: "):  # the map itself refuses it now; the page's guard too
        guard.check_map(_grid(resolution, origin))


def test_the_demo_map_can_be_drawn() -> None:
    from localizer import load_map

    guard.check_map(load_map(DEMO_MAP))
    assert DEMO_SCAN.is_file()


@pytest.mark.parametrize(("value", "expected"), [(3.0, 3), (1e300, 50), (-7.0, 1), (math.nan, 5), ("x", 5)])
def test_bounded_numbers_never_overflow(value: object, expected: int) -> None:
    assert guard.bounded_int(value, 1, 50, 5) == expected  # type: ignore[arg-type]
