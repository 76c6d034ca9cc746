"""Kernels on several threads without Numba's ``prange``: shares of one loop, one per thread.

A share kernel (decorated with `share`) runs its loop over ``range(start, n, stride)``
and writes only the output rows of its own items. `split` calls it once per share: one
thread after another takes the next share until none is left, the caller's thread
among them. So results do not depend on the thread count or the schedule, and
interleaved shares balance uneven items (the roots of a branch and bound) as dynamic
chunks do.

Why not ``prange``:

- Compile time. Numba's parallel transform of each ``prange`` loop took most of the cold
  compile: 60 s for `localizer.warm_up` on 2 cores, against about half that without.
- Two Python threads (a server's search and the watchdog) may call kernels at once;
  Numba's workqueue layer, the one it falls back to without OpenMP or TBB, aborts the
  process then. Plain threads over ``nogil`` kernels have no such layer.

`share` still compiles with ``parallel=True``: without a ``prange`` nothing runs in
parallel, but Numba's parallel lowering made the branch and bound's inner loop about 25%
faster than the plain pipeline on the same body (measured on one thread, same cases).

The thread count is Numba's (``NUMBA_NUM_THREADS``, `numba.set_num_threads`).
"""

from __future__ import annotations

import itertools
import threading
import warnings
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any

import numba
from numba import njit
from numba.core.errors import NumbaPerformanceWarning

#: The decorator of share kernels: ``kernel(start, stride, ...)``.
share = njit(cache=True, nogil=True, parallel=True)

_lock = threading.Lock()
_compiling = threading.Lock()
_pool: ThreadPoolExecutor | None = None


def threads() -> int:
    """The threads a kernel call may use now (Numba's setting for this thread, at least 1)."""
    return max(1, int(numba.get_num_threads()))


def _executor() -> ThreadPoolExecutor:
    global _pool
    with _lock:
        if _pool is None:
            workers = max(1, int(numba.config.NUMBA_NUM_THREADS) - 1)
            _pool = ThreadPoolExecutor(workers, thread_name_prefix="globloc-kernel")
        return _pool


_ready: set[Callable[..., Any]] = set()  # the share kernels that have run in this process


def _compile(kernel: Callable[..., Any], n: int, args: tuple[Any, ...]) -> None:
    """Compile (or load) ``kernel`` for these argument types with an empty share, without
    Numba's warning that a share kernel has no ``prange`` to parallelize (it has none by
    design).
    """
    with _compiling, warnings.catch_warnings():
        warnings.simplefilter("ignore", NumbaPerformanceWarning)
        kernel(max(n, 0), 1, *args)


def split(kernel: Callable[..., Any], n: int, *args: Any, shares: int = 0, min_share: int = 1) -> None:
    """Run ``kernel(s, m, *args)`` for every share ``s = 0 .. m - 1`` of ``n`` items.

    ``m`` is ``shares`` (at least the thread count, at most ``n``); 0 means one share per
    thread, for items of even cost. Fewer than ``2 * min_share`` items run in the
    caller's thread alone (handing them over would cost more than they take). Returns
    when every share is done.
    """
    if kernel not in _ready:
        if getattr(kernel, "signatures", None) == []:  # a share kernel's first call in this process
            _compile(kernel, n, args)
        _ready.add(kernel)  # asking Numba for its signatures costs more than a small share
    k = min(threads(), n // max(min_share, 1))
    if k <= 1:
        kernel(0, 1, *args)
        return
    m = max(1, min(n, max(shares, k)))
    counter = itertools.count()  # next() is atomic under the GIL

    def work() -> None:
        for s in counter:
            if s >= m:
                return
            kernel(s, m, *args)

    futures: list[Future[None]] = [_executor().submit(work) for _ in range(min(k, m) - 1)]
    try:
        work()
    finally:
        for f in futures:
            f.result()
