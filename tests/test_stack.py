"""Stacked scans: standing still agrees, driving does not, and a smear is never searched."""

import math

import numpy as np
import pytest

from localizer import Settings, localize
from localizer.errors import ConfigError
from localizer.model import ModelConfig
from localizer.stack import StackConfig, check_stack

from .synth import raycast, room_map


def _standing(pose, n=3, seed=0):
    grid = room_map()
    return grid, [raycast(grid, pose, n_beams=240, noise=0.01, seed=seed + k) for k in range(n)]


def test_a_standing_robot_agrees_with_itself():
    _, scans = _standing((2.3, 2.1, 0.4))
    check = check_stack(scans, ModelConfig())
    assert not check.moved and check.moved_scans == ()
    assert check.spread_m < 0.03 and check.spread_yaw < math.radians(0.5)
    assert all(o > 0.9 for o in check.overlaps)
    assert check.note == ""


@pytest.mark.parametrize("step", [(0.4, 0.0, 0.0), (0.0, 0.0, math.radians(8.0)), (1.5, 0.8, 0.5)])
def test_a_driving_robot_is_caught(step):
    grid = room_map()
    first = (2.3, 2.1, 0.4)
    second = (first[0] + step[0], first[1] + step[1], first[2] + step[2])
    scans = [raycast(grid, first, n_beams=240, noise=0.01, seed=1), raycast(grid, second, n_beams=240, seed=2)]
    check = check_stack(scans, ModelConfig())
    assert check.moved and check.moved_scans == (1,)
    assert "moved" in check.note and "#2" in check.note


def test_one_scan_or_none_valid_never_moves():
    _, scans = _standing((2.3, 2.1, 0.4), n=1)
    assert not check_stack(scans, ModelConfig()).moved


def test_localize_flags_a_moving_stack_and_searches_what_agrees_with_the_first():
    grid = room_map()
    first = (2.3, 2.1, 0.4)
    scans = [raycast(grid, first, n_beams=240, noise=0.01, seed=1),
             raycast(grid, (3.5, 2.6, 1.2), n_beams=240, noise=0.01, seed=2)]
    hyps = localize(grid, scans)
    assert hyps.moved and not hyps.trusted
    assert hyps.stack is not None and hyps.stack.moved_scans == (1,)
    x, y, yaw = hyps.best.pose
    assert math.hypot(x - first[0], y - first[1]) < 0.1  # from the first scan alone
    doc = hyps.to_dict()
    assert doc["moved"] is True and doc["stack"]["moved_scans"] == [1]


def test_stack_check_can_be_turned_off():
    grid, scans = _standing((2.3, 2.1, 0.4))
    hyps = localize(grid, scans, Settings.from_options(stack_enabled=False))
    assert hyps.stack is None and not hyps.moved


@pytest.mark.parametrize("kwargs, match", [
    ({"stack_tolerance_m": 0.0}, "stack_tolerance_m"),
    ({"stack_tolerance_yaw": -1.0}, "stack_tolerance_yaw"),
    ({"stack_min_overlap": 1.5}, "stack_min_overlap"),
])
def test_bad_stack_config(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        Settings.from_options(**kwargs)


def test_stack_config_defaults():
    c = StackConfig()
    assert c.enabled and c.tolerance_m == 0.1 and np.isclose(c.tolerance_yaw, math.radians(2.0))
