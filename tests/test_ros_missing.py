"""Without the ``globloc[ros]`` extra: ``--ros`` is one line naming the install, and the rest works.

A subprocess hides rclpy and the message packages behind an import hook (they are
installed here for the other ROS tests), exactly as a core-only install sees them.
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from app.cli import DEMO_MAP, DEMO_SCAN

ROOT = Path(__file__).resolve().parent.parent
RUNNER = textwrap.dedent(
    """
    import importlib.abc, sys
    HIDDEN = {"rclpy", "nav_msgs", "sensor_msgs", "geometry_msgs", "tf2_msgs"}
    class Hide(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path, target=None):
            if name.split(".")[0] in HIDDEN:
                raise ModuleNotFoundError(f"No module named {name!r}", name=name)
            return None
    sys.meta_path.insert(0, Hide())
    import localizer, localizer.ros, localizer.ros.cli  # importing needs no rclpy
    from app.cli import main
    sys.exit(main(sys.argv[1:]))
    """
)


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-c", RUNNER, *args], capture_output=True, text=True, timeout=300,
                          cwd=ROOT)


@pytest.mark.parametrize("command", [["localize", "--ros"], ["localize", "--ros", "--publish", "--map",
                                                              str(DEMO_MAP)], ["serve", "--ros", "--port", "0"]])
def test_ros_without_the_extra_is_one_line_naming_the_install(command: list[str]) -> None:
    proc = _run(*command)
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert proc.stdout == ""
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("globloc: error: ROS 2 support is not installed")
    assert "pip install 'globloc[ros]'" in lines[0]


def test_everything_else_works_without_the_extra(tmp_path: Path) -> None:
    out = tmp_path / "pose.yaml"
    proc = _run("localize", "--map", str(DEMO_MAP), "--scan", str(DEMO_SCAN), "--json", "--out", str(out))
    assert proc.returncode == 0, proc.stderr[-2000:]
    best = json.loads(proc.stdout)["candidates"][0]
    assert abs(best["x"] - 4.74) < 0.1 and abs(best["y"] + 0.39) < 0.1
    assert "frame_id" in out.read_text()
