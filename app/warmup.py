"""Load the search kernels in the background while the page loads (`localizer.warm_up`).

The first search in a process pays for loading the Numba kernels from cache (about 1 s)
or compiling them (a minute after the library changed). `start_warm_up` runs
`localizer.warm_up` once per process in a daemon thread and sets `KERNELS_WARM` when it
ends, well or not; a search waits for it rather than compete for the CPU.
"""

from __future__ import annotations

import threading

from localizer import warm_up

#: Set once the background warm-up has ended (successfully or not).
KERNELS_WARM = threading.Event()
#: Taken by the first `start_warm_up` call and never released: one warm-up per process.
_warm_up_started = threading.Lock()


def warm_up_kernels() -> None:
    """Run `localizer.warm_up` (which logs a failure and never raises), then set `KERNELS_WARM`."""
    try:
        warm_up()
    finally:
        KERNELS_WARM.set()


def start_warm_up() -> None:
    """Start `warm_up_kernels` in a daemon thread, once per process."""
    if _warm_up_started.acquire(blocking=False):
        threading.Thread(target=warm_up_kernels, name="globloc-warm-up", daemon=True).start()
