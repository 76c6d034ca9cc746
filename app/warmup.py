"""Load the search kernels in the background while the page loads (`localizer.warm_up`).

The first search in a process pays for loading the Numba kernels from their cache, or
for compiling them once after an install or a library change. `start_warm_up` runs
`localizer.warm_up` once per process in a daemon thread and sets `KERNELS_WARM` when it
ends, well or not; a search waits for it rather than compete for the CPU, and says how
long the wait is likely to be (`preparing_text`, `waiting_text`), by the library's own
estimate (`localizer.warm_up_estimate_s`: a load from the cache, or a compile).
"""

from __future__ import annotations

import functools
import threading
import time

from localizer import warm_up, warm_up_estimate_s
from localizer.kernel_cache import LOAD_S

#: Set once the background warm-up has ended (successfully or not).
KERNELS_WARM = threading.Event()
#: Taken by the first `start_warm_up` call and never released: one warm-up per process.
_warm_up_started = threading.Lock()
#: ``time.monotonic()`` when the warm-up started and ended (``None`` until then).
_times: dict[str, float | None] = {"start": None, "end": None}



@functools.cache
def expected_s() -> float:
    """How long the warm-up should take, by the library's estimate, asked once per process.

    Asked before the warm-up runs (`warm_up_kernels`): once the kernels are loaded, the
    cache says "loaded" and the estimate would shrink to a load while a compile goes on.
    """
    return warm_up_estimate_s()


def warm_up_kernels() -> None:
    """Run `localizer.warm_up` (which logs a failure and never raises), then set `KERNELS_WARM`."""
    if _times["start"] is None:
        _times["start"] = time.monotonic()
    try:
        expected_s()  # before the kernels load (see there)
        warm_up()  # the beam fit the page colours scans with included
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


def _compiling(estimate: float) -> bool:
    """Whether ``estimate`` is a compile (more than twice a load from the cache)."""
    return estimate > 2.0 * LOAD_S


def preparing_text(elapsed: float, estimate: float | None = None) -> str:
    """The status line before any click while the kernels load: what it waits for, and how long.

    ``estimate``: the warm-up's expected seconds (default `expected_s`, the library's).

    >>> print(preparing_text(0.5, 2.0))  # doctest: +NORMALIZE_WHITESPACE
    ⏳ Preparing the search (about 2 s). You can press **Run search** now: it starts when ready.
    >>> print(preparing_text(30.0, 77.0))  # doctest: +NORMALIZE_WHITESPACE
    ⏳ Preparing the search (compiling the search kernels, once after an install: about 47 s to go).
    You can press **Run search** now: it starts when ready.
    """
    estimate = expected_s() if estimate is None else estimate
    what = "compiling the search kernels, once after an install" if _compiling(estimate) else "loading"
    if elapsed >= estimate + LOAD_S + 1.0:
        eta = f"{what}: {elapsed:.0f} s so far (a busy machine?)"
    elif _compiling(estimate):
        eta = f"{what}: about {max(estimate - elapsed, 1.0):.0f} s to go"
    else:
        eta = f"about {estimate:.0f} s"
    return f"⏳ Preparing the search ({eta}). You can press **Run search** now: it starts when ready."


def waiting_text(elapsed: float, estimate: float | None = None) -> str:
    """What a search waiting for the kernels tells the user after ``elapsed`` seconds.

    Honest about both cases, by the library's estimate (``estimate``, default
    `expected_s`): a few seconds from the cache, longer when they compile (once after an
    install); past the estimate it says so.
    """
    estimate = expected_s() if estimate is None else estimate
    what = ("Compiling the search kernels, once after an install" if _compiling(estimate)
            else "Loading the search kernels")
    if elapsed >= estimate + LOAD_S + 1.0:
        return f"{what}: {elapsed:.0f} s so far, longer than usual (a busy machine?). The search starts by itself."
    if _compiling(estimate):
        return (f"{what}: {elapsed:.0f} s so far, about {max(estimate - elapsed, 1.0):.0f} s to go. "
                "The search starts by itself.")
    return f"{what} (about {estimate:.0f} s). The search starts by itself."
