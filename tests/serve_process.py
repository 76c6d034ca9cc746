"""``globloc serve`` as its own process, as a user starts it: for tests that watch the process
itself (its memory, threads and log), not only its page."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SERVE = [sys.executable, "-c", "import sys; from app.cli import main; sys.exit(main())", "serve", "--port", "0"]


def start_serve(stderr: int = subprocess.STDOUT) -> tuple[subprocess.Popen[str], int]:
    """Start ``globloc serve`` on the demo and return it with its port, once it printed its URL.

    ``stderr``: `subprocess.STDOUT` (merged with the URL's stream) or `subprocess.PIPE`
    (kept apart, for a test that reads the server's log).
    """
    proc = subprocess.Popen(SERVE, cwd=ROOT, stdout=subprocess.PIPE, stderr=stderr, text=True,
                            env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert proc.stdout is not None
    for line in proc.stdout:
        found = re.search(r"globloc: open http://[\w.]+:(\d+)", line)
        if found:
            return proc, int(found.group(1))
    proc.kill()
    raise AssertionError(f"globloc serve printed no URL: {proc.communicate(timeout=20)}")
