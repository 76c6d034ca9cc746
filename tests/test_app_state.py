"""Tests of `app.state.AppState`: the page's state transitions, without viser or a browser."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from app.state import MAX_DEFAULT_SCANS, AppState, SearchInputs
from localizer import (
    Candidate,
    ConfigError,
    ExportError,
    Hypotheses,
    LaserScan,
    LocalizerError,
    MapError,
    OccupancyMap,
    Settings,
)

ROOT = Path(__file__).resolve().parent.parent


def box_map(yaw: float = 0.0) -> OccupancyMap:
    """A 4 x 3 m room of 10 cm cells with walls all round."""
    data = np.zeros((30, 40), np.int8)
    data[[0, -1], :] = 100
    data[:, [0, -1]] = 100
    return OccupancyMap(data, 0.1, (0.0, 0.0, yaw), source="box")


def scan(stamp: float = 0.0, mount: tuple[float, float, float] | None = None) -> LaserScan:
    return LaserScan(np.full(8, 1.0), -math.pi, math.pi / 4, 0.1, 10.0, stamp=stamp, T_base_lidar=mount)


def cand(x: float, y: float, covariance: np.ndarray | None = None, source: str = "search") -> Candidate:
    cov = np.eye(3) * 1e-4 if covariance is None else covariance
    return Candidate((x, y, 0.3), 1.0, 0.5, 0.9, cov, True, source=source)


@pytest.fixture
def state() -> AppState:
    return AppState(box_map(), [scan()], "one.yaml")


def test_the_state_module_needs_no_viser() -> None:
    code = "import sys, app.state; print('viser' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_a_new_state_is_empty_but_the_map_and_scans() -> None:
    s = AppState(box_map(), [scan(0.0), scan(1.0)], "two.yaml", ["a warning"])
    assert s.grid.source == "box" and s.prepared.grid is s.grid and s.generation == 0
    assert (s.first, s.last) == (0, 1) and len(s.used_scans) == 2
    assert s.scan_name == "two.yaml" and s.scan_warnings == ("a warning",)
    assert s.candidates == [] and s.selected is None and s.region is None
    assert s.mode == "select" and s.first_click is None and not s.ambiguous
    assert s.inputs == SearchInputs.defaults()


def test_an_unsearchable_map_is_refused() -> None:
    with pytest.raises(MapError, match="no occupied cells"):
        AppState(OccupancyMap(np.zeros((5, 5), np.int8), 0.1, (0.0, 0.0, 0.0)))


def test_many_scans_start_with_the_first_and_the_mount_comes_from_the_scans() -> None:
    scans = [scan(float(i), mount=(0.2, 0.0, 0.1) if i == 3 else None) for i in range(MAX_DEFAULT_SCANS + 1)]
    s = AppState(box_map(), scans, "many")
    assert (s.first, s.last) == (0, 0) and s.mount == (0.2, 0.0, 0.1)
    s.set_scans(scans[:MAX_DEFAULT_SCANS], "few")
    assert (s.first, s.last) == (0, MAX_DEFAULT_SCANS - 1)
    s.set_scans([scan()], "plain")
    assert s.mount == (0.0, 0.0, 0.0)
    s.set_mount((0.1, -0.1, math.pi))
    assert s.mount == (0.1, -0.1, math.pi)


@pytest.mark.parametrize(("asked", "used"), [((3, 7), (3, 7)), ((20, 99), (11, 11)), ((-2, -5), (0, 0)),
                                             ((8, 2), (8, 8))])
def test_scan_range_is_clamped(asked: tuple[int, int], used: tuple[int, int]) -> None:
    s = AppState(box_map(), [scan(float(i)) for i in range(12)], "log")
    assert s.set_scan_range(*asked) == used
    assert [x.stamp for x in s.used_scans] == [float(i) for i in range(used[0], used[1] + 1)]


def test_no_scans_give_an_empty_range() -> None:
    s = AppState(box_map())
    assert s.set_scan_range(2, 5) == (0, 0) and s.used_scans == []


def test_settings_come_from_the_inputs_and_the_region(state: AppState) -> None:
    assert state.settings() == Settings()
    state.set_inputs(SearchInputs(0.02, 0.001, 0.1, "gaussian", 2.0, 0.5, "grid", 3))
    state.set_region((0.5, 0.5, 2.0, 2.0))
    s = state.settings()
    assert (s.model.sigma_r, s.model.sigma_theta, s.model.sigma_map, s.model.loss) == (0.02, 0.001, 0.1, "gaussian")
    assert s.grid.yaw_step == pytest.approx(math.radians(2.0)) and s.grid.xy_step == 0.5
    assert (s.search.method, s.search.top_k, s.search.region) == ("grid", 3, (0.5, 0.5, 2.0, 2.0))


def test_bad_inputs_are_kept_and_rejected_when_used(state: AppState) -> None:
    state.set_inputs(SearchInputs(0.0, 0.005, 0.0, "truncated", 4.0, 0.25, "bnb", 5))
    with pytest.raises(ConfigError, match="cannot both be 0"):
        state.search_job()
    state.set_inputs(SearchInputs.defaults())
    state.set_inputs(SearchInputs(0.03, 0.005, 0.05, "truncated", 4.0, 0.25, "annealing", 5))
    with pytest.raises(ConfigError, match="method"):
        state.settings()


def test_a_search_job_is_one_snapshot_and_goes_stale_with_the_map(state: AppState) -> None:
    job = state.search_job()
    assert job.prepared is state.prepared and job.scans == tuple(state.used_scans)
    assert job.T_base_lidar == state.mount and job.settings == state.settings()
    assert state.is_current(job)
    state.set_result(Hypotheses([cand(1.0, 1.0)], True, "close call"))
    state.set_region((0.5, 0.5, 2.0, 2.0))
    state.set_map(box_map(0.3))
    assert not state.is_current(job) and state.generation == 1
    assert state.grid.origin[2] == 0.3 and state.prepared.grid is state.grid
    assert state.region is None and state.candidates == [] and state.selected is None
    assert not state.ambiguous and state.ambiguity_note == ""
    assert state.is_current(state.search_job())


def test_an_unsearchable_new_map_leaves_the_state(state: AppState) -> None:
    state.set_result(Hypotheses([cand(1.0, 1.0)], False))
    before = state.prepared
    with pytest.raises(MapError):
        state.set_map(OccupancyMap(np.zeros((5, 5), np.int8), 0.1, (0.0, 0.0, 0.0)))
    assert state.prepared is before and state.generation == 0 and len(state.candidates) == 1


@pytest.mark.parametrize("yaml_first", [True, False])
def test_the_map_pair_is_taken_once_whichever_comes_first(state: AppState, yaml_first: bool) -> None:
    first, second = (
        (lambda: state.offer_map_yaml("m.yaml", "text"), lambda: state.offer_map_image("m.pgm", b"P5"))
        if yaml_first else
        (lambda: state.offer_map_image("m.pgm", b"P5"), lambda: state.offer_map_yaml("m.yaml", "text"))
    )
    assert first() is None
    assert second() == (("m.yaml", "text"), ("m.pgm", b"P5"))
    assert state.pending_yaml is None and state.pending_image is None
    assert state.offer_map_yaml("n.yaml", "again") is None  # a new pair starts


def test_a_result_selects_the_best_and_keeps_its_verdict(state: AppState) -> None:
    result = Hypotheses([cand(1.0, 1.0), cand(2.0, 2.0)], True, "two alike")
    state.set_result(result)
    assert state.selected == 0 and state.candidates == result.candidates
    assert state.candidates is not result.candidates  # one list, the state's own
    assert state.ambiguous and state.ambiguity_note == "two alike"
    assert state.add_candidate(cand(3.0, 1.0, source="manual")) == 2
    assert state.selected == 2 and len(state.candidates) == 3 and state.ambiguous
    state.set_result(Hypotheses([], False))
    assert state.selected is None and not state.ambiguous


def test_select_keeps_the_selection_when_out_of_range(state: AppState) -> None:
    state.set_result(Hypotheses([cand(1.0, 1.0), cand(2.0, 2.0)], False))
    assert state.select(1) and state.selected == 1
    assert not state.select(2) and not state.select(-1) and state.selected == 1
    assert state.select(None) and state.selected is None


def test_nearest_candidate_within_a_radius(state: AppState) -> None:
    assert state.nearest_candidate(1.0, 1.0, 1.0) is None
    state.set_result(Hypotheses([cand(1.0, 1.0), cand(2.0, 2.0)], False))
    assert state.nearest_candidate(1.9, 2.1, 0.2) == 1
    assert state.nearest_candidate(1.4, 1.4, 0.2) is None


def test_export_yaml_of_the_selection(state: AppState) -> None:
    with pytest.raises(LocalizerError, match="no candidate selected"):
        state.export_yaml()
    flat = Candidate((1.0, 1.0, 0.0), 1.0, 0.5, 0.9, None, False, "flat along x")
    state.set_result(Hypotheses([cand(1.5, 2.0), flat], False))
    k, chosen, text = state.export_yaml()
    doc = yaml.safe_load(text)
    assert k == 0 and chosen is state.candidates[0]
    assert doc["header"]["frame_id"] == "map" and doc["pose"]["pose"]["position"]["x"] == 1.5
    state.select(1)
    with pytest.raises(ExportError, match=r"candidate #2 has no covariance \(flat along x\)"):
        state.export_yaml()


def test_click_in_select_mode_picks_the_nearest_candidate(state: AppState) -> None:
    state.set_result(Hypotheses([cand(1.0, 1.0), cand(2.0, 2.0)], False))
    click = state.click(2.05, 1.95, pick_radius=0.3)
    assert (click.kind, click.index, state.selected) == ("select", 1, 1)
    assert state.last_click == (2.05, 1.95)
    click = state.click(3.5, 0.5, pick_radius=0.3)
    assert (click.kind, click.index, state.selected) == ("select", None, 1)


def test_a_box_takes_two_clicks(state: AppState) -> None:
    assert state.set_mode("box")
    first = state.click(3.0, 2.5, 0.3)
    assert first.kind == "first" and state.first_click == (3.0, 2.5) and state.mode == "box"
    second = state.click(1.0, 0.5, 0.3)
    assert second.kind == "box" and second.region == (1.0, 0.5, 3.0, 2.5)
    assert state.region == (1.0, 0.5, 3.0, 2.5) and state.mode == "select" and state.first_click is None
    assert state.settings().search.region == state.region


def test_a_flat_box_is_ignored(state: AppState) -> None:
    state.set_region((0.5, 0.5, 1.0, 1.0))
    state.set_mode("box")
    state.click(1.0, 0.5, 0.3)
    click = state.click(1.0, 2.5, 0.3)
    assert click.kind == "box" and click.region is None
    assert state.region == (0.5, 0.5, 1.0, 1.0) and state.mode == "select"


def test_a_pose_takes_two_clicks_and_faces_the_second(state: AppState) -> None:
    assert state.set_mode("pose")
    state.click(1.0, 1.0, 0.3)
    click = state.click(1.0 + math.cos(0.45), 1.0 + math.sin(0.45), 0.3)
    assert click.kind == "pose" and click.guess == pytest.approx((1.0, 1.0, 0.45))
    assert state.mode == "select" and state.candidates == []  # refining is the panel's job


def test_a_new_gesture_forgets_a_half_done_one(state: AppState) -> None:
    state.set_mode("box")
    state.click(1.0, 1.0, 0.3)
    state.set_mode("pose")
    assert state.first_click is None and state.click(2.0, 2.0, 0.3).kind == "first"


def test_pose_mode_needs_scans() -> None:
    s = AppState(box_map())
    assert not s.set_mode("pose") and s.mode == "select"
    with pytest.raises(ValueError, match="mode must be one of"):
        s.set_mode("lasso")


# The distinctness rule for manual poses (the library's, from `Settings().hypotheses`).


def test_a_pose_within_the_distinctness_radius_is_the_same_hypothesis(state: AppState) -> None:
    rule = Settings().hypotheses
    state.set_result(Hypotheses([cand(1.0, 1.0), cand(3.0, 1.0)], False))
    inside = rule.nms_radius * 0.9
    assert state.same_hypothesis((1.0 + inside, 1.0, 0.3), rule) == 0
    assert state.same_hypothesis((1.0 + rule.nms_radius * 1.1, 1.0, 0.3), rule) is None
    assert state.same_hypothesis((1.0, 1.0, 0.3 + rule.nms_yaw * 1.1), rule) is None  # turned: distinct
    assert state.same_hypothesis((2.9, 1.0, 0.3), rule) == 1


def test_the_yaw_difference_wraps_round(state: AppState) -> None:
    rule = Settings().hypotheses
    near_pi = Candidate((1.0, 1.0, math.pi - 0.05), 1.0, 0.5, 0.9, np.eye(3) * 1e-4, True)
    state.set_result(Hypotheses([near_pi], False))
    assert state.same_hypothesis((1.0, 1.0, -math.pi + 0.05), rule) == 0


def test_a_manual_pose_merges_into_the_candidate_it_equals(state: AppState) -> None:
    rule = Settings().hypotheses
    state.set_result(Hypotheses([cand(1.0, 1.0), cand(3.0, 1.0)], False))
    assert state.add_manual(cand(3.1, 1.0, source="manual"), rule) == (1, True)
    assert len(state.candidates) == 2 and state.selected == 1
    assert state.add_manual(cand(2.0, 2.5, source="manual"), rule) == (2, False)
    assert len(state.candidates) == 3 and state.candidates[2].source == "manual"


def test_the_mount_says_where_it_came_from() -> None:
    s = AppState(box_map(), [scan(mount=(-0.04, 0.0, 0.0))], "run.log")
    assert s.mount == (-0.04, 0.0, 0.0) and s.mount_source == "read from run.log"
    s.set_mount((0.1, 0.0, 0.0))
    assert s.mount_source == "set by hand"
    s.set_scans([scan()], "plain.yaml")
    assert "none in the file" in s.mount_source


def test_prompts_follow_the_gesture(state: AppState) -> None:
    assert state.prompt() == ""
    state.set_mode("pose")
    assert "robot's position" in state.prompt()
    state.click(1.0, 1.0, 0.1)
    assert "faces" in state.prompt()
    state.click(2.0, 1.0, 0.1)
    assert state.prompt() == "" and state.mode == "select"
