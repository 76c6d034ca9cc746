"""The rounds of the branch and bound: shared thresholds, per-root kernel calls, the merge.

`branch_and_bound` (`localizer.search.bnb`) builds a `Tree` per set of points and runs
`rounds` on it; each round calls the kernel on a few batches of roots (for progress and
cancel), merges the roots' distinct leaves serially with a fixed tie-break, and shares
the pruning threshold between calls only, so the result does not depend on the thread
schedule or count.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .._types import FloatArray, IntArray, Region
from ..hypotheses import HypothesisConfig
from ..kernels.bnb import BnbProblem, _bnb_batch
from ..model import ModelConfig, ScanPoints
from ..prepared import PreparedMap
from .common import Progress, report
from .headings import HeadingTables

CALLS_PER_ROUND = 4


@dataclass
class Counters:
    """Running totals over the kernel calls of one search."""

    lookups: int = 0
    nodes: int = 0
    leaves: int = 0
    searched: int = 0
    rounds: int = 0
    per_level: IntArray | None = None

    def add(self, counters: IntArray) -> None:
        """Add one kernel call's per-task counters."""
        self.lookups += int(counters[:, 0].sum() + counters[:, 1].sum())
        self.nodes += int(counters[:, 2].sum())
        self.leaves += int(counters[:, 3].sum())
        level = counters[:, 4:].sum(axis=0)
        self.per_level = level if self.per_level is None else self.per_level + level


@dataclass(frozen=True)
class Tree:
    """What every round over one set of points reads."""

    problem: BnbProblem
    n_roots: int
    k_root: int
    pool: int
    nms_cells: tuple[float, float]
    hypotheses: HypothesisConfig
    to_poses: Callable[[IntArray, IntArray, IntArray], FloatArray]


def distinct(tree: Tree, poses: FloatArray, cost: FloatArray) -> tuple[IntArray, float]:
    """The distinct poses kept, and the K-th cost (inf while fewer than K)."""
    keep = tree.hypotheses.distinct(poses, cost, tree.pool)
    tau = float(cost[keep[-1]]) if len(keep) >= tree.pool else math.inf
    return keep, tau


def rounds(
    tree: Tree, tau: float, schedule: bool, margin: float, worst: float, counters: Counters,
    progress: Progress | None, span: tuple[float, float], target: float = -math.inf,
    kernel_margin: float | None = None, retarget: Callable[[FloatArray, float], float] | None = None,
) -> tuple[FloatArray, FloatArray, float]:
    """Search rounds below every root: ``(poses, cost, exact_below)`` of distinct leaves.

    With ``schedule``, a round that finds no leaf doubles ``tau`` (J* lay above it);
    without, ``tau`` must already be >= J*. A round whose threshold cut runners-up below
    ``max(best + margin, target)`` is followed by one more up to there; ``retarget(pose,
    J)``, called between kernel calls with each new best leaf, may lower ``target`` (never
    below best + margin, which the threshold keeps). Each root keeps
    its ``tree.k_root`` best distinct leaves and prunes at its best + ``kernel_margin``
    (default ``margin``); the merged list keeps ``tree.pool``. ``exact_below``: every
    distinct leaf with J below it was found (below the final threshold, the pool's last
    cost when it is full, and every full root's last cost).
    """
    order = np.arange(tree.n_roots, dtype=np.int64)
    rad2, yaw_steps = tree.nms_cells
    k_root = tree.k_root
    k_margin = margin if kernel_margin is None else kernel_margin
    cand_poses = np.empty((0, 3))
    cand_cost = np.empty(0)
    best_seen = math.inf
    rounds = 0
    while True:
        rounds += 1
        counters.rounds += 1
        tau_run = tau if tau < worst else math.inf
        root_floor = math.inf
        # a few calls per round, for progress and cancel; the threshold is shared between
        # calls only, so the result does not depend on the thread schedule
        for n_call, tasks in enumerate(np.array_split(order, CALLS_PER_ROUND)):
            tasks = np.ascontiguousarray(tasks)
            if len(tasks):
                counters.searched += len(tasks)
                out_c, out_r, out_k, out_t, per_task = _bnb_batch(
                    tree.problem, tasks, tau_run, k_margin, k_root, rad2, yaw_steps
                )
                counters.add(per_task)
                last = out_c[:, k_root - 1]
                if np.isfinite(last).any():
                    root_floor = min(root_floor, float(last[np.isfinite(last)].min()))
                jj, qq = np.nonzero(np.isfinite(out_c))
                if len(jj):
                    new = tree.to_poses(out_r[jj, qq], out_k[jj, qq], out_t[jj, qq])
                    cand_poses = np.vstack([cand_poses, new])
                    cand_cost = np.concatenate([cand_cost, out_c[jj, qq]])
                    keep, tau_k = distinct(tree, cand_poses, cand_cost)
                    cand_poses, cand_cost = cand_poses[keep], cand_cost[keep]
                    if retarget is not None and float(cand_cost[0]) < best_seen:
                        best_seen = float(cand_cost[0])
                        target = min(target, retarget(cand_poses[0], best_seen))
                    tau_run = min(tau_run, tau_k, max(float(cand_cost[0]) + margin, target))
            done = 1.0 - 0.5**rounds * (1.0 - (n_call + 1) / CALLS_PER_ROUND)
            report(progress, span[0] + (span[1] - span[0]) * done, "branch and bound")
        if math.isinf(tau_run):
            break
        if not len(cand_cost):
            if not schedule:
                break
            tau *= 2.0  # J* lies above this round's threshold
            continue
        goal = min(max(float(cand_cost[0]) + margin, target), worst)
        full = len(cand_cost) >= tree.pool and cand_cost[tree.pool - 1] <= tau_run
        if full or tau_run >= goal:
            break
        tau = goal  # runners-up up to J* + margin were cut by this round's threshold
    return cand_poses, cand_cost, min(float(tau_run), root_floor)


@dataclass(frozen=True)
class Roots:
    """The roots of the tree: nodes ``(depth, top_j, r[m], c[m], u[m])``."""

    depth: int
    top_j: int
    r: IntArray
    c: IntArray
    u: IntArray


def problem(prepared: PreparedMap, pts: ScanPoints, tables: HeadingTables, model: ModelConfig,
             region: Region | None, roots: Roots) -> BnbProblem:
    """The kernels' bundle for one set of points."""
    f = prepared.field
    pyramid = prepared.pyramid(roots.depth)
    free = prepared.free_pyramid(region, roots.depth)
    loss = model.view()
    return BnbProblem(
        f.distance, f.pad, f.n_rows, f.n_cols, f.outside,
        pyramid.levels, pyramid.outside, pyramid.quantum,
        tables.offsets, tables.lo_r, tables.lo_c, tables.span, tables.fr, tables.fc,
        np.ascontiguousarray(0.5 / pts.sigma2), loss.loss_id, loss.param,
        free.flat, free.offsets, free.widths, free.heights,
        roots.depth, roots.top_j, roots.r, roots.c, roots.u,
    )
