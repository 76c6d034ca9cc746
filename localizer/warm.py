"""Load every Numba kernel before the first search, or compile them, once after an install,
on two cores at once.

A process that calls `warm_up` pays for loading the kernels from Numba's cache (about
1 s) or, with a cold cache, for compiling them (16-35 s of one core on the 2-core
development machine, as busy as it was). Numba compiles one kernel at a time per
process, so with a cold cache and a second core `warm_up` starts one helper process
(``python -m localizer.warm``) that compiles the scoring kernels (J at poses, the ray
model) while this process compiles the branch and bound's, the larger share. Both
write the same cache; this process then waits for the helper and runs the whole
warm-up, which loads what the helper compiled. A helper that fails or hangs costs
nothing but the time: whatever it did not compile is compiled here.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from .kernel_cache import cached_fraction
from .maps import OccupancyMap
from .prepared import PreparedMap, prepare
from .scans import LaserScan

_log = logging.getLogger(__name__)

#: Longest wait for the helper [s]; a cold compile takes about a tenth of it.
HELPER_TIMEOUT_S = 180.0
#: Below this share of kernels in the cache a helper pays (a load needs none).
HELPER_BELOW = 0.5


def _tiny() -> tuple[PreparedMap, LaserScan]:
    """A 5 x 5 room and an 8-beam scan: every kernel runs, each in a few microseconds."""
    data = np.zeros((5, 5), np.int8)
    data[[0, -1], :] = 100
    data[:, [0, -1]] = 100
    prepared = prepare(OccupancyMap(data, 0.1, (0.0, 0.0, 0.0), source="warm-up"))
    n = 8
    return prepared, LaserScan(np.full(n, 0.15), -math.pi, 2.0 * math.pi / n, 0.01, 1.0, source="warm-up")


def _search_kernels(prepared: PreparedMap, scan: LaserScan) -> None:
    """Compile (or load) the branch and bound's kernels alone (the helper does the rest); more
    hypotheses than the tiny room holds, so that the dives that fill them run too.
    """
    from .model import scan_points
    from .search.bnb import branch_and_bound
    from .settings import Settings

    s = Settings.from_options(top_k=20)
    branch_and_bound(prepared, scan_points([scan], s.model), s.model, s.search, s.bnb, s.hypotheses)


def _scoring_kernels() -> None:
    """The helper's share: the kernels `localize` runs besides the branch and bound's (J at
    poses, the fit and covariance at a pose, the ray model's beam counts and classes).
    """
    from .api import beam_fit, refine_pose
    from .model import scan_points
    from .rank import RayRanker
    from .settings import Settings

    prepared, scan = _tiny()
    pose = (0.25, 0.25, 0.0)
    refine_pose(prepared, [scan], pose)
    beam_fit(prepared, [scan], pose)
    s = Settings()
    ranker = RayRanker(prepared, s.model, s.rank)
    points = scan_points([scan], s.model)
    ranker.counts(points, np.array([pose, pose]))
    ranker.through_cells(points, pose)


def _start_helper() -> subprocess.Popen[bytes] | None:
    """The helper process, or ``None`` where one would not pay (one core, a warm cache)."""
    from .kernels.threads import threads

    if threads() < 2 or (os.cpu_count() or 1) < 2 or cached_fraction() >= HELPER_BELOW:
        return None
    root = str(Path(__file__).resolve().parents[1])  # this checkout, whatever the caller's path
    path = os.environ.get("PYTHONPATH")
    env = dict(os.environ, PYTHONPATH=root if not path else f"{root}{os.pathsep}{path}")
    try:
        return subprocess.Popen([sys.executable, "-m", "localizer.warm"], env=env, stdin=subprocess.DEVNULL,
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    except OSError:
        _log.info("no warm-up helper process; compiling in this one", exc_info=True)
        return None


def warm_up() -> bool:
    """Run a tiny search, refinement and beam fit so that Numba loads (or compiles) every
    kernel a search or the page uses now.

    The first search in a process pays for loading the kernels from Numba's cache (about
    1 s on 2 cores) or compiling them (once after an install or a library change; see
    the module notes); a server calls this in a background thread while its page loads.
    Returns whether it worked; a failure is logged, never raised: the first real search
    then pays instead.
    """
    from .api import beam_fit, localize, refine_pose

    helper = None
    try:
        helper = _start_helper()
        prepared, scan = _tiny()
        _search_kernels(prepared, scan)
        if helper is not None:
            with contextlib.suppress(subprocess.TimeoutExpired):  # killed below
                helper.wait(HELPER_TIMEOUT_S)
        localize(prepared, [scan])
        refine_pose(prepared, [scan], (0.25, 0.25, 0.0))
        beam_fit(prepared, [scan], (0.25, 0.25, 0.0))  # the page colours each scan by fit with it
    except Exception:  # a warm-up must never take the caller down
        _log.warning("search warm-up failed; the first search will be slower", exc_info=True)
        return False
    finally:
        if helper is not None and helper.poll() is None:
            helper.kill()
            helper.wait()
    return True


if __name__ == "__main__":
    _scoring_kernels()
