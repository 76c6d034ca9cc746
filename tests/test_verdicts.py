"""The verdicts (issue 8): each reason fires on its own condition, and the whole pipeline
flags a symmetric corridor, a scan from another room and a moved stack, and trusts a clear
scan. The calibrated covariance is H⁻¹ scaled by the points per distinct map block."""

import dataclasses
import math

import numpy as np
import pytest

from localizer.api import localize
from localizer.covariance import CovarianceConfig, calibration_scale, pose_covariance
from localizer.field import build_field
from localizer.hypotheses import Candidate, HypothesisConfig
from localizer.model import ModelConfig, scan_points
from localizer.settings import Settings
from localizer.verdicts import ambiguity_reasons, consistency_reasons

from .synth import corridor_map, raycast, room_map

CONFIG = HypothesisConfig()


def _candidate(**kw) -> Candidate:
    base = dict(pose=(0.0, 0.0, 0.0), cost=1.0, probability=1.0, inlier_fraction=0.95,
                covariance=np.diag([1e-4, 1e-4, 1e-5]), covariance_ok=True, beams=(95, 2, 3, 0), inlier_rms=0.3)
    return Candidate(**(base | kw))


def _codes(reasons) -> list[str]:
    return [r.code for r in reasons]


def test_a_clear_best_pose_has_no_reasons():
    best = _candidate()
    assert ambiguity_reasons([best], np.array([1.0]), False, CONFIG) == []
    assert consistency_reasons(best, CONFIG) == []


def test_a_runner_up_nearly_as_likely_is_ambiguous():
    best = _candidate()
    assert _codes(ambiguity_reasons([best, best], np.array([0.6, 0.4]), False, CONFIG)) == ["runner_up"]
    assert ambiguity_reasons([best, best], np.array([0.9, 0.1]), False, CONFIG) == []


@pytest.mark.parametrize(("cov", "code"), [
    (None, "no_covariance"),
    (np.diag([0.2**2, 1e-4, 1e-5]), "poorly_constrained"),
    (np.diag([1e-4, 1e-4, math.radians(3) ** 2]), "poorly_constrained"),
])
def test_a_loose_best_pose_is_ambiguous(cov, code):
    best = _candidate(covariance=cov, covariance_ok=cov is not None)
    reasons = ambiguity_reasons([best], np.array([1.0]), False, CONFIG)
    assert _codes(reasons) == [code]
    assert all("\n" not in r.text and r.text for r in reasons)


def test_a_flat_pool_is_ambiguous():
    assert _codes(ambiguity_reasons([_candidate()], np.array([1.0]), True, CONFIG)) == ["flat"]


@pytest.mark.parametrize(("kw", "codes"), [
    (dict(inlier_fraction=0.3), ["few_inliers"]),
    (dict(inlier_rms=1.2), ["loose_fit"]),
    (dict(beams=(60, 40, 0, 0), inlier_rms=0.7), ["loose_fit", "sees_through_walls"]),  # 0.7 + 1.5 x 0.4
    (dict(beams=(70, 30, 0, 0), inlier_rms=0.1), ["sees_through_walls"]),
    (dict(beams=None, inlier_rms=0.3), []),  # without the ray model only the inliers speak
])
def test_each_consistency_reason_fires_on_its_own_condition(kw, codes):
    assert _codes(consistency_reasons(_candidate(**kw), CONFIG)) == codes


def test_a_clear_scan_in_a_room_is_trusted():
    grid = room_map()
    truth = (3.1, 2.4, 0.4)
    hyps = localize(grid, [raycast(grid, truth, noise=0.01)])
    assert hyps.trusted, (hyps.ambiguity_reasons, hyps.consistency_reasons)
    best = hyps.best.pose
    assert math.hypot(best[0] - truth[0], best[1] - truth[1]) < 0.1
    doc = hyps.to_dict()
    assert doc["consistent"] is True and doc["ambiguity_reasons"] == [] and doc["moved"] is False


def test_a_symmetric_corridor_is_flagged_ambiguous():
    grid = corridor_map(20.0)
    hyps = localize(grid, [raycast(grid, (7.0, 1.0, 0.0), range_max=4.0)])
    assert hyps.ambiguous and not hyps.trusted
    assert set(_codes(hyps.ambiguity_reasons)) & {"runner_up", "no_covariance", "poorly_constrained", "flat"}


def test_a_scan_from_another_room_is_not_trusted():
    """A scan of a room with a pillar placed where this room has none."""
    elsewhere = room_map(width_m=7.0, height_m=9.0, pillar=True)
    scan = raycast(elsewhere, (2.0, 6.5, 1.2), noise=0.01)
    hyps = localize(room_map(width_m=12.0, height_m=4.0, pillar=False), [scan])
    assert not hyps.trusted
    assert not hyps.consistent or hyps.ambiguous


def test_a_stack_from_a_moving_robot_is_flagged_moved():
    grid = room_map()
    scans = [raycast(grid, (3.0 + 0.5 * k, 2.4, 0.4 + 0.1 * k), noise=0.005, seed=k) for k in range(3)]
    hyps = localize(grid, scans)
    assert hyps.moved and not hyps.trusted and hyps.stack is not None
    assert hyps.stack.moved_scans == (1, 2) and hyps.stack.spread_m > 0.3
    # the candidates come from the scans that agree with the first: its pose
    assert math.hypot(hyps.best.pose[0] - 3.0, hyps.best.pose[1] - 2.4) < 0.1


def test_a_stack_of_a_robot_standing_still_is_not_moved():
    grid = room_map()
    scans = [raycast(grid, (3.0, 2.4, 0.4), noise=0.01, seed=k) for k in range(3)]
    hyps = localize(grid, scans)
    assert not hyps.moved and hyps.stack is not None and hyps.stack.spread_m < 0.1


# --- the calibrated covariance --------------------------------------------------------------


def _setup():
    grid = room_map()
    truth = (3.1, 2.4, 0.4)
    field = build_field(grid)
    model = ModelConfig()
    points = scan_points([raycast(grid, truth, n_beams=720)], model)
    return field, points, model, truth


def test_cells_calibration_is_points_per_distinct_block():
    field, points, model, truth = _setup()
    kappa = calibration_scale(field, points, model, truth, CovarianceConfig())
    # 720 beams on about 30 m of wall: a 0.5 m block holds about 10-20 of them
    assert 5.0 < kappa < 40.0
    coarse = calibration_scale(field, points, model, truth, CovarianceConfig(cell_m=2.0))
    assert coarse > kappa  # bigger blocks share more points
    assert calibration_scale(field, points, model, truth, CovarianceConfig(calibration="none")) == 1.0
    assert calibration_scale(field, points, model, truth, CovarianceConfig(calibration="neff",
                                                                          neff_points=30)) == len(points) / 30


def test_the_calibrated_covariance_is_kappa_times_the_inverse_hessian():
    field, points, model, truth = _setup()
    raw = pose_covariance(field, points, model, truth, CovarianceConfig(calibration="none"))
    cal = pose_covariance(field, points, model, truth, CovarianceConfig())
    assert raw.ok and cal.ok and raw.scale == 1.0 and cal.scale > 1.0
    np.testing.assert_allclose(cal.covariance, cal.scale * raw.covariance, rtol=1e-12)
    np.testing.assert_array_equal(cal.hessian, raw.hessian)


def test_calibration_is_a_setting():
    s = Settings.from_options(calibration="none", cell_m=1.0)
    assert s.covariance.calibration == "none" and s.covariance.cell_m == 1.0
    assert dataclasses.replace(s.covariance, calibration="cells").calibration == "cells"


def test_kappa_does_not_depend_on_where_the_map_origin_is():
    """The same room and scan with the map's origin moved or turned: the same blocks, the same κ."""
    from localizer.geometry import compose

    truth = (3.1, 2.4, 0.4)
    values = []
    for origin in [(0.0, 0.0, 0.0), (0.25, -0.1, 0.0), (5.0, 3.0, math.radians(30))]:
        grid = room_map(origin=origin)
        field = build_field(grid)
        points = scan_points([raycast(room_map(), truth, n_beams=720)], ModelConfig())
        values.append(calibration_scale(field, points, ModelConfig(), compose(origin, truth), CovarianceConfig()))
    assert values[0] == pytest.approx(values[1]) == pytest.approx(values[2])
