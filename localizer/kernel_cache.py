"""Whether the Numba kernels are in the on-disk cache, and how long a warm-up will take.

A server asks before its first search so that the page can say "preparing the search
(about N s)" ahead of the first click (`localizer.api.warm_up` does the work). Numba has
no public call for this; `cached_fraction` reads each kernel's cache index (the one
`cache=True` writes next to the module, or under ``NUMBA_CACHE_DIR``), which Numba
checks against the source file's stamp the same way, and says "not cached" whenever
that private API is not there.
"""

from __future__ import annotations

import contextlib
import importlib

#: The kernel modules (`localizer.kernels`).
KERNEL_MODULES = ("common", "cost", "pyramid", "bnb", "ray", "edt", "refine")
#: Seconds to load every kernel from the cache, and to compile them all (measured on the
#: 2-core development machine: a cold compile of `localizer.warm_up`, empty NUMBA_CACHE_DIR,
#: took 16 s wall once the kernels ran on plain threads (`kernels.threads`); a quarter more
#: for the server and page beside it).
LOAD_S = 2.0
COMPILE_S = 20.0


def _dispatchers() -> list[object]:
    out: list[object] = []
    for name in KERNEL_MODULES:
        module = importlib.import_module(f"localizer.kernels.{name}")
        out.extend(v for v in vars(module).values()
                   if hasattr(v, "_cache") and hasattr(v, "py_func") and getattr(v, "__module__", "") == module.__name__
                   and getattr(v, "targetoptions", {}).get("inline", "never") == "never")
    return out


def cached_fraction() -> float:
    """The share of the kernels whose compiled code is in the cache for today's source (0..1)."""
    kernels = _dispatchers()
    if not kernels:
        return 0.0
    hits = 0
    for kernel in kernels:
        # a private API of Numba: absent or changed means "not known to be cached"
        with contextlib.suppress(Exception):
            hits += bool(kernel._cache._cache_file._load_index())  # type: ignore[attr-defined]
    return hits / len(kernels)


def warm_up_estimate_s() -> float:
    """About how many seconds `localizer.api.warm_up` will take now (load or compile)."""
    cached = cached_fraction()
    return LOAD_S + (1.0 - cached) * COMPILE_S
