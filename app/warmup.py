"""Load the search kernels in the background while the page loads (`localizer.warm_up`).

The first search in a process pays for loading the Numba kernels from their cache, or
for compiling them once after an install or a library change. `start_warm_up` runs
`localizer.warm_up` once per process in a daemon thread and sets `KERNELS_WARM` when it
ends, well or not; a search waits for it rather than compete for the CPU, and says how
long the wait is likely to be (`waiting_text`).

Measured on the 2-core development machine: loading from the cache takes about 2 s,
compiling about 2 minutes.
"""

from __future__ import annotations

import logging
import math
import threading
import time

import numpy as np

from localizer import LaserScan, OccupancyMap, warm_up
from localizer.api import beam_fit

#: Set once the background warm-up has ended (successfully or not).
KERNELS_WARM = threading.Event()
#: Taken by the first `start_warm_up` call and never released: one warm-up per process.
_warm_up_started = threading.Lock()
#: ``time.monotonic()`` when the warm-up started and ended (``None`` until then).
_times: dict[str, float | None] = {"start": None, "end": None}

#: Seconds to load the kernels from the Numba cache, and to compile them (measured).
LOAD_S = 2.0
COMPILE_S = 120.0


def _warm_up_beam_fit() -> None:
    """Load the ray model's per-beam kernel too (the page colours the scan by fit with it)."""
    data = np.zeros((5, 5), np.int8)
    data[[0, -1], :] = 100
    data[:, [0, -1]] = 100
    grid = OccupancyMap(data, 0.1, (0.0, 0.0, 0.0), source="warm-up")
    scan = LaserScan(np.full(8, 0.15), -math.pi, math.pi / 4, 0.01, 1.0, source="warm-up")
    beam_fit(grid, [scan], (0.25, 0.25, 0.0))


def warm_up_kernels() -> None:
    """Run `localizer.warm_up` (which logs a failure and never raises), then set `KERNELS_WARM`."""
    if _times["start"] is None:
        _times["start"] = time.monotonic()
    try:
        if warm_up():
            try:
                _warm_up_beam_fit()
            except Exception:  # a warm-up must never take the page down
                logging.getLogger(__name__).warning("beam-fit warm-up failed", exc_info=True)
    finally:
        _times["end"] = time.monotonic()
        KERNELS_WARM.set()


def start_warm_up() -> None:
    """Start `warm_up_kernels` in a daemon thread, once per process."""
    if _warm_up_started.acquire(blocking=False):
        _times["start"] = time.monotonic()
        threading.Thread(target=warm_up_kernels, name="globloc-warm-up", daemon=True).start()


def seconds_so_far() -> float:
    """How long the warm-up has run (or ran), in seconds; 0 before it started."""
    start, end = _times["start"], _times["end"]
    if start is None:
        return 0.0
    return (end if end is not None else time.monotonic()) - start


def preparing_text(elapsed: float) -> str:
    """The status line before any click while the kernels load: what it waits for, and how long.

    >>> print(preparing_text(0.5))  # doctest: +NORMALIZE_WHITESPACE
    ⏳ Preparing the search (about 2 s; once after an install, about 2 min). You can press
    **Run search** now: it starts when ready.
    """
    if elapsed < 2.0 * LOAD_S + 1.0:
        eta = f"about {LOAD_S:.0f} s; once after an install, about {COMPILE_S / 60:.0f} min"
    elif elapsed < COMPILE_S:
        eta = f"compiling the search kernels, once after an install: about {COMPILE_S - elapsed:.0f} s to go"
    else:
        eta = f"compiling the search kernels, once after an install: {elapsed:.0f} s so far (a busy machine?)"
    return f"⏳ Preparing the search ({eta}). You can press **Run search** now: it starts when ready."


def waiting_text(elapsed: float) -> str:
    """What a search waiting for the kernels tells the user after ``elapsed`` seconds.

    Honest about both cases: a few seconds from the cache, about two minutes when they
    compile (once after an install); past the cached time it says it is compiling.
    """
    if elapsed < 2.0 * LOAD_S + 1.0:
        return (f"Loading the search kernels (about {LOAD_S:.0f} s; the first run after an install "
                f"compiles them, about {COMPILE_S / 60:.0f} min). The search starts by itself.")
    if elapsed < COMPILE_S:
        return (f"Compiling the search kernels, once after an install: {elapsed:.0f} s so far, "
                f"about {COMPILE_S - elapsed:.0f} s to go. The search starts by itself.")
    return (f"Compiling the search kernels, once after an install: {elapsed:.0f} s so far, longer "
            "than usual (a busy machine?). The search starts by itself.")
