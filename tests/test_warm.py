"""The warm-up (`localizer.warm`): when a helper process compiles beside this one, and that it
never hangs or fails the caller.
"""

from __future__ import annotations

import subprocess
import sys
import time

import pytest

import localizer
from localizer import warm


def test_no_helper_once_the_kernels_are_cached() -> None:
    assert localizer.warm_up()  # loads (conftest already did)
    assert warm._start_helper() is None


def test_no_helper_on_one_core(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(warm, "cached_fraction", lambda: 0.0)
    monkeypatch.setattr("localizer.kernels.threads.threads", lambda: 1)
    assert warm._start_helper() is None


def test_a_cold_cache_starts_one_helper_of_this_checkout(monkeypatch: pytest.MonkeyPatch) -> None:
    started: list[list[str]] = []

    class FakePopen:
        def __init__(self, args: list[str], env: dict[str, str], **kwargs: object) -> None:
            started.append(args)
            self.env = env

    monkeypatch.setattr(warm, "cached_fraction", lambda: 0.0)
    monkeypatch.setattr("localizer.kernels.threads.threads", lambda: 2)
    monkeypatch.setattr(warm.os, "cpu_count", lambda: 2)
    monkeypatch.setattr(warm.subprocess, "Popen", FakePopen)
    helper = warm._start_helper()
    assert started == [[sys.executable, "-m", "localizer.warm"]]
    root = str(warm.Path(warm.__file__).resolve().parents[1])
    assert helper is not None and helper.env["PYTHONPATH"].split(warm.os.pathsep)[0] == root


def test_a_hung_helper_is_killed_and_the_warm_up_still_works(monkeypatch: pytest.MonkeyPatch) -> None:
    hung = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)"])
    monkeypatch.setattr(warm, "_start_helper", lambda: hung)
    monkeypatch.setattr(warm, "HELPER_TIMEOUT_S", 0.5)
    t0 = time.monotonic()
    assert warm.warm_up()
    assert time.monotonic() - t0 < 30.0
    assert hung.poll() is not None  # killed, not left behind


def test_a_failing_warm_up_kills_its_helper_and_says_so(monkeypatch: pytest.MonkeyPatch,
                                                        caplog: pytest.LogCaptureFixture) -> None:
    helper = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)"])
    monkeypatch.setattr(warm, "_start_helper", lambda: helper)

    def broken(*args: object, **kwargs: object) -> None:
        raise RuntimeError("kernel cache unreadable")

    monkeypatch.setattr(warm, "_search_kernels", broken)
    with caplog.at_level("WARNING"):
        assert not warm.warm_up()
    assert "warm-up failed" in caplog.text
    assert helper.poll() is not None


def test_the_helpers_share_runs_in_a_process_of_its_own() -> None:
    """What the helper runs (``python -m localizer.warm``) works as a script, with the kernels
    this suite has already compiled: exit status 0, nothing printed.
    """
    done = subprocess.run([sys.executable, "-m", "localizer.warm"], capture_output=True, text=True, timeout=120,
                          cwd=str(warm.Path(warm.__file__).resolve().parents[1]))
    assert done.returncode == 0, done.stderr
    assert done.stdout == ""
