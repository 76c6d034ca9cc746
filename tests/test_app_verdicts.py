"""Tests of `app.verdicts` and the scan legend: the library's verdicts in the page's words.

No browser: the words, the colours and the counts, and `localizer.api.beam_fit` (added for
the page) on a small room where the answer is known.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from app import legend, verdicts
from localizer import Candidate, Hypotheses, HypothesisConfig
from localizer.api import beam_fit
from localizer.calibrate_io import Calibration
from localizer.cli_output import fit_word as cli_fit_word
from localizer.hypotheses import Reason
from localizer.profile import MapProfile, Quantiles
from localizer.rank import BEAM_FREE, BEAM_INLIER, BEAM_THROUGH, BEAM_UNKNOWN
from localizer.stack import StackCheck
from tests.synth import raycast, room_map

RULE = HypothesisConfig()


def cand(inliers: float = 0.95, rms: float = 0.3, beams: tuple[int, int, int, int] | None = (95, 2, 3, 0)) -> Candidate:
    return Candidate((1.0, 2.0, 0.3), 1.0, 0.9, inliers, np.eye(3) * 1e-4, True, beams=beams, inlier_rms=rms)


def test_a_trusted_result_says_so_in_one_green_line() -> None:
    v = verdicts.Verdict.of(Hypotheses([cand()], False))
    assert v.trusted and not v.moved and not v.ambiguous and v.title() == ""
    assert v.lines() == ["**✓ One clear answer:** no other place fits nearly as well."]


def test_a_moving_stack_names_its_scans_by_their_number_in_the_file() -> None:
    stack = StackCheck(True, 0.61, math.radians(3.0), ((0.0, 0.0, 0.0),) * 4, (1.0, 1.0, 0.3, 0.2), (2, 3))
    hyps = Hypotheses([cand()], False, moved=True, stack=stack)
    v = verdicts.Verdict.of(hyps, first_scan=10)
    assert v.moved and v.moved_scans == (12, 13) and v.first_scan == 10 and not v.trusted
    assert v.title() == "The robot moved"
    (line,) = v.lines()
    assert "scans 13, 14 sit up to 0.61 m and 3.0° from scan 11." in line  # 1-based, as --span


def test_not_this_map_and_ambiguous_come_worst_first() -> None:
    hyps = Hypotheses([cand(inliers=0.2)], True, "x",
                      ambiguity_reasons=(Reason("runner_up", "candidate #2 is 90% as likely"),),
                      consistent=False, consistency_reasons=(Reason("few_inliers", "only 20% fits"),))
    v = verdicts.Verdict.of(hyps)
    assert v.title() == "Not this map?"
    assert v.lines() == ["**⚠ Does this scan belong to this map?** At the best pose only 20% of its "
                         "points lie on a wall: check the map and the lidar mount.",
                         "**⚠ Ambiguous:** Another place fits about as well as #1: compare the candidates "
                         "before you choose."]
    assert v.reasons() == ["Only 20% fits.", "Candidate #2 is 90% as likely."]  # the library's words, for the fold


def test_the_longest_verdict_says_each_thing_once_in_plain_words() -> None:
    stack = StackCheck(True, 0.61, math.radians(3.0), ((0.0, 0.0, 0.0),) * 4, (1.0, 1.0, 0.3, 0.2), (2, 3))
    reasons = tuple(Reason(c, f"{c}: misfit 1.40, above 1.15: is this the right map, and the lidar mounted as set?")
                    for c in ("few_inliers", "loose_fit", "sees_through_walls"))
    hyps = Hypotheses([cand(inliers=0.3, beams=(30, 60, 10, 0))], True, "x", moved=True, stack=stack,
                      ambiguity_reasons=(Reason("runner_up", "r"), Reason("flat", "f")),
                      consistent=False, consistency_reasons=reasons)
    text = " ".join(verdicts.Verdict.of(hyps).lines())
    assert "misfit" not in text and "above 1.15" not in text
    assert text.count("check the map") == 1 and text.count("lidar") == 1
    assert "30% of its points lie on a wall" in text and "60% of its beams" in text


@pytest.mark.parametrize(("candidate", "word"), [
    (cand(), "✓ good"),
    (cand(beams=(60, 40, 0, 0)), "✗ walls"),  # 40 % of the beams through walls
    (cand(inliers=0.3), "✗ poor"),
    (cand(rms=1.4, beams=(95, 0, 5, 0)), "~ loose"),
    (cand(inliers=0.3, beams=(30, 60, 10, 0)), "✗ walls"),  # the worst word wins
    (cand(beams=None), "✓ good"),  # a manual pose before its beams are counted: inliers and RMS
])
def test_each_candidate_gets_the_library_rule_as_one_word(candidate: Candidate, word: str) -> None:
    assert verdicts.fit_word(candidate, RULE) == word


def test_the_fit_legend_explains_only_the_words_shown() -> None:
    text = verdicts.fit_legend(["✓ good", "✗ walls", "✗ walls"])
    assert text.count("✗ walls") == 1 and "✓ good" in text and "poor" not in text
    assert verdicts.fit_legend([]) == ""


def test_points_are_coloured_and_counted_by_class() -> None:
    classes = np.array([BEAM_INLIER, BEAM_THROUGH, BEAM_FREE, BEAM_UNKNOWN, BEAM_INLIER])
    rgb = verdicts.fit_colours(classes)
    assert rgb.dtype == np.uint8 and rgb.shape == (5, 3)
    assert [tuple(int(v) for v in c) for c in rgb] == [verdicts.INLIER_RGB, verdicts.THROUGH_RGB,
                                                       verdicts.UNEXPLAINED_RGB, verdicts.UNEXPLAINED_RGB,
                                                       verdicts.INLIER_RGB]
    assert verdicts.beam_counts(classes) == (2, 1, 1, 1)


def test_the_scan_legend_counts_the_points_of_the_selected_candidate() -> None:
    html = legend.candidates_legend(1, (143, 7, 1, 2))
    assert "Scan at #2, 153 points:" in html and "143 on a wall" in html and "7 through a wall" in html
    assert "3 far from any wall" in html
    assert "Scan at the selected candidate:" in legend.candidates_legend()


def test_beam_fit_at_the_true_pose_and_beside_it() -> None:
    grid = room_map(res=0.05, pillar=False)
    pose = (4.0, 3.0, 0.2)
    scan = raycast(grid, pose, n_beams=180)
    xy, classes = beam_fit(grid, [scan], pose)
    assert xy.shape == (len(classes), 2) and len(classes) == int(scan.valid.sum())
    assert np.mean(classes == BEAM_INLIER) > 0.95
    moved = (pose[0] + 1.5, pose[1], pose[2])  # the points behind the robot now end beyond a wall
    _, off = beam_fit(grid, [scan], moved)
    assert np.mean(off == BEAM_THROUGH) > 0.1 and np.mean(off == BEAM_INLIER) < 0.8


def _tight_profile() -> MapProfile:
    """A map whose own scans fit tightly (misfit about 0.3): a misfit of 0.9 is loose there."""
    q = Quantiles((0.005, 0.5, 0.995), (0.2, 0.3, 0.5))
    return MapProfile(map_hash="x", source="log.yaml", n_log=10, n_used=10, left_out={}, misfit=q,
                      inliers=Quantiles((0.005, 0.5, 0.995), (0.9, 0.98, 1.0)),
                      see_through=Quantiles((0.005, 0.5, 0.995), (0.0, 0.01, 0.03)),
                      sigma_xy=Quantiles((0.5,), (0.01,)), sigma_yaw=Quantiles((0.5,), (0.001,)), kappa_scale=1.0,
                      nees=Quantiles((0.5,), (1.0,)), in95=1.0, effective_points=30.0, n_global=0, global_right=0,
                      margin=2.4)


def test_the_fit_word_uses_the_map_s_calibration_as_the_cli_does() -> None:
    profile = _tight_profile()
    loose = cand(inliers=0.97, rms=0.9, beams=(97, 1, 2, 0))
    assert verdicts.fit_word(loose, RULE) == "✓ good"  # the global rule passes it
    assert verdicts.fit_word(loose, RULE, profile) == "~ loose" == f"~ {cli_fit_word(loose, RULE, profile)}"
    hyps = Hypotheses([loose], False, calibration=Calibration(profile, where="given"))
    v = verdicts.Verdict.of(hyps)
    assert v.profile is profile and v.calibration == "map: calibrated from log.yaml (given)"
    plain = verdicts.Verdict.of(Hypotheses([loose], False, calibration=Calibration(None, map_path="m.yaml")))
    assert plain.profile is None and "calibrate it with: globloc calibrate --map m.yaml" in plain.calibration
    assert verdicts.Verdict.of(Hypotheses([loose], False)).calibration == ""


def test_a_low_calibrated_probability_has_plain_words() -> None:
    hyps = Hypotheses([cand()], True, "x", ambiguity_reasons=(
        Reason("low_probability", "candidate #1 has p 0.40 by this map's calibrated probabilities, below 0.5"),))
    (line,) = verdicts.Verdict.of(hyps).lines()
    assert line == ("**⚠ Ambiguous:** The calibrated probability of the best pose is low: compare the "
                    "candidates before you choose.")
