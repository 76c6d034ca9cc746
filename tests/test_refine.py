"""The local grid descent kernel against the NumPy descent it replaced, step for step."""

import numpy as np

from localizer import frames
from localizer.model import ModelConfig, costs_grid, scan_points
from localizer.prepared import prepare
from localizer.search.common import refine_grid

from .synth import raycast, room_map

_NEIGHBOURS = np.array([(i, j, k) for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1)], dtype=np.float64)


def _allowed(frame, allowed, poses):
    rows, cols = frames.cell_containing(frame, poses[:, 0], poses[:, 1])
    ok = frames.on_map(frame, rows, cols)
    out = np.zeros(len(poses), dtype=bool)
    out[ok] = allowed[rows[ok], cols[ok]]
    return out


def _reference(field, points, model, seeds, xy_step, yaw_step, levels, allowed, max_moves=6):
    """The descent as NumPy ran it before `kernels.refine`: all seeds at once, move by move."""
    poses = np.array(seeds, dtype=np.float64, copy=True)
    evaluations = 0
    schedule = [(xy_step / 2**lvl, yaw_step / 2**lvl, True) for lvl in range(1, levels + 1)]
    schedule.append((schedule[-1][0] if schedule else xy_step, schedule[-1][1] if schedule else yaw_step, False))
    for step_xy, step_yaw, inflate in schedule:
        pts = points.inflated(step_xy / 2, step_yaw / 2) if inflate else points
        scale = np.array([step_xy, step_xy, step_yaw])
        active = np.ones(len(poses), dtype=bool)
        for _ in range(max_moves):
            idx = np.nonzero(active)[0]
            if len(idx) == 0:
                break
            trial = poses[idx, None, :] + _NEIGHBOURS[None, :, :] * scale
            flat = trial.reshape(-1, 3)
            J = costs_grid(field, pts, model, flat)
            J[~_allowed(field.frame, allowed, flat)] = np.inf
            evaluations += len(flat)
            J = J.reshape(len(idx), len(_NEIGHBOURS))
            best = np.argmin(J, axis=1)
            stay = (best == 13) | ~np.isfinite(J[np.arange(len(idx)), best])
            moved = idx[~stay]
            poses[moved] = trial[~stay, best[~stay]]
            active[:] = False
            active[moved] = True
    return poses, evaluations


def _room(n_beams):
    """The synthetic room's field, the default model and a scan's points from (2.3, 2.1, 0.4)."""
    grid = room_map()
    model = ModelConfig()
    return prepare(grid).field, model, scan_points([raycast(grid, (2.3, 2.1, 0.4), n_beams=n_beams)], model)


def test_descent_matches_the_numpy_descent_bit_for_bit():
    field, model, points = _room(180)
    rng = np.random.default_rng(3)
    seeds_map = np.column_stack([rng.uniform(-0.5, 10.5, 40), rng.uniform(-0.5, 6.5, 40), rng.uniform(-4, 4, 40)])
    seeds = frames.poses_map_to_grid(field.frame, seeds_map)  # some in walls, some off the map
    allowed = field.free.copy()
    allowed[:, : allowed.shape[1] // 3] = False  # a region edge the descent must not cross
    for levels in (0, 2, 3):
        got, n_got = refine_grid(field, points, model, seeds, 0.05, 0.02, levels, allowed=allowed)
        want, n_want = _reference(field, points, model, seeds, 0.05, 0.02, levels, allowed)
        assert np.array_equal(got, want)
        assert n_got == n_want


def test_descent_of_no_seeds_and_of_seeds_with_nowhere_to_go():
    field, model, points = _room(60)
    poses, n = refine_grid(field, points, model, np.empty((0, 3)), 0.05, 0.02, 2)
    assert poses.shape == (0, 3) and n == 0
    seeds = frames.poses_map_to_grid(field.frame, np.array([[2.3, 2.1, 0.4], [50.0, 50.0, 0.0]]))
    poses, n = refine_grid(field, points, model, seeds, 0.05, 0.02, 2, allowed=np.zeros_like(field.free))
    assert np.array_equal(poses, seeds)  # every neighbour is forbidden: each seed stays put
    assert n == 2 * 27 * 3
