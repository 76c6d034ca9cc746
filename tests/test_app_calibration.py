"""The page's calibration logic without a browser (issue 17, item 5): which profile the page
uses, a result re-judged by a new one (manual poses and selection kept, never scaled twice),
stale profiles dropped, and the Map folder's and the verdict's words."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from app.calibration import LEARNED, learned, map_calibration, rejudge, status_line
from app.state import AppState
from app.verdicts import Verdict
from localizer import Candidate, Hypotheses, LocalizerError
from localizer.cache import MapCache
from localizer.calibrate_io import Calibration, beside, save_to_cache, write_profile
from localizer.calibrate_poses import check_posable
from localizer.maps import load_map, save_map
from localizer.prepared import prepare
from localizer.profile import MapProfile, Quantiles

from .synth import raycast, room_map


def profile_of(map_hash: str, **kw) -> MapProfile:
    """A hand-made profile of a tight map: misfit median 0.3, inliers 98%, see-through 1%."""
    base = dict(map_hash=map_hash, source="room.log", n_log=40, n_used=38, left_out={},
                misfit=Quantiles((0.005, 0.5, 0.995), (0.2, 0.3, 0.5)),
                inliers=Quantiles((0.005, 0.5, 0.995), (0.9, 0.98, 1.0)),
                see_through=Quantiles((0.005, 0.5, 0.995), (0.0, 0.01, 0.03)), sigma_xy=Quantiles((0.5,), (0.01,)),
                sigma_yaw=Quantiles((0.5,), (0.001,)), kappa_scale=2.0, nees=Quantiles((0.5,), (1.0,)), in95=1.0,
                effective_points=30.0, n_global=0, global_right=0, margin=2.4)
    return MapProfile(**(base | kw))


def cand(x: float, rms: float = 0.3, ranked: float = 1.0) -> Candidate:
    return Candidate(pose=(x, 1.0, 0.0), cost=ranked, probability=0.5, inlier_fraction=0.99,
                     covariance=np.diag([1e-4, 1e-4, 1e-5]), covariance_ok=True, beams=(99, 0, 1, 0),
                     inlier_rms=rms, ranked_cost=ranked)


@pytest.fixture
def state() -> AppState:
    return AppState(room_map())


def result(rms: float = 0.3) -> Hypotheses:
    return Hypotheses([cand(1.0, rms, 1.0), cand(5.0, 1.5, 40.0)], False, n_points=180,
                      calibration=Calibration(None))


def test_a_fresh_map_is_uncalibrated_and_the_line_gives_the_command(state: AppState) -> None:
    assert state.calibration.profile is None
    line = status_line(state.calibration)
    assert line.startswith("**Uncalibrated**") and "verdicts use the global defaults" in line
    assert "globloc calibrate --map MAP.yaml --log LOG" in line  # an uploaded map has no path


def test_a_malformed_profile_beside_the_map_is_not_used_and_the_line_says_why(tmp_path) -> None:
    map_path = save_map(room_map(), tmp_path / "room.yaml")
    beside(map_path).write_text("version: [\n")
    cal = map_calibration(prepare(load_map(map_path)))
    assert cal.profile is None and "not a globloc profile" in cal.note and "\n" not in cal.note
    assert f"--map {map_path}" in status_line(cal) and "not a globloc profile" in status_line(cal)


def test_a_profile_rejudges_the_result_and_keeps_manual_poses_and_the_selection(state: AppState) -> None:
    state.set_result(result(rms=1.1), first_scan=2)  # loose: fine by the global defaults (1.15)
    assert state.verdict is not None and state.verdict.trusted
    manual = cand(3.0)
    state.add_candidate(manual)
    state.select(1)
    profile = profile_of(state.prepared.content_hash)
    assert state.set_calibration(Calibration(profile, "cache"), state.generation)
    assert state.calibration.profile is profile
    assert len(state.candidates) == 3 and state.candidates[2] is manual and state.selected == 1
    assert state.candidates[0].pose == (1.0, 1.0, 0.0)
    assert np.allclose(state.candidates[0].covariance, 2.0 * np.diag([1e-4, 1e-4, 1e-5]))  # κ × 2
    verdict = state.verdict
    assert verdict is not None and verdict.profile is profile and verdict.first_scan == 2
    line = verdict.lines()[0]
    assert "Does this scan belong to this map?" in line
    assert "it fits worse than 100% of this map's own scans (misfit 1.10)" in line
    assert verdict.calibration == "map: calibrated from room.log (cache)"


def test_a_profile_again_scales_the_covariances_once(state: AppState) -> None:
    state.set_result(result())
    profile = profile_of(state.prepared.content_hash)
    state.set_calibration(Calibration(profile, "cache"), state.generation)
    once = state.candidates[0].covariance
    state.set_calibration(Calibration(profile, "beside the map: room.globloc-profile.yaml"), state.generation)
    assert np.allclose(state.candidates[0].covariance, once)
    again = rejudge(state.result, Calibration(profile_of(state.prepared.content_hash, kappa_scale=3.0)))
    assert np.allclose(again.candidates[0].covariance, 3.0 * np.diag([1e-4, 1e-4, 1e-5]))


def test_a_profile_for_a_map_replaced_meanwhile_or_of_another_map_is_dropped(state: AppState) -> None:
    generation = state.generation
    state.set_map(room_map(width_m=9.0))
    state.set_result(result())
    before = list(state.candidates)
    assert not state.set_calibration(Calibration(profile_of(state.prepared.content_hash)), generation)
    assert not state.set_calibration(Calibration(profile_of("another map")), state.generation)
    assert state.calibration.profile is None and state.candidates == before
    assert state.verdict is not None and state.verdict.profile is None


def test_a_map_without_a_result_only_takes_the_profile(state: AppState) -> None:
    profile = profile_of(state.prepared.content_hash)
    assert state.set_calibration(Calibration(profile, "cache"), state.generation)
    assert state.result is None and state.candidates == [] and state.verdict is None
    assert status_line(state.calibration).startswith("**Calibrated** from room.log (38 of 40 scans fit")


def test_a_good_fit_says_it_fits_as_the_map_s_own_scans_do(state: AppState) -> None:
    state.set_result(result(rms=0.3))
    state.set_calibration(Calibration(profile_of(state.prepared.content_hash), "cache"), state.generation)
    assert state.verdict is not None and state.verdict.trusted
    assert "the scan fits as this map's own scans do" in state.verdict.lines()[0]
    plain = Verdict.of(result(rms=0.3))
    assert "own scans" not in plain.lines()[0]


def test_learned_says_where_later_searches_find_the_profile(tmp_path) -> None:
    map_path = save_map(room_map(), tmp_path / "room.yaml")
    cache = MapCache(tmp_path / "cache")
    prepared = prepare(load_map(map_path), cache=cache)
    profile = profile_of(prepared.content_hash)
    assert "the cache did not keep it" in learned(prepared, Calibration(profile)).where
    assert save_to_cache(cache, prepared, profile)
    kept = learned(prepared, Calibration(profile))
    assert kept.where == f"{LEARNED}; kept in the cache" and kept.profile == profile
    assert "found" not in status_line(kept) and "kept in the cache" in status_line(kept)
    write_profile(beside(map_path), dataclasses.replace(profile, source="older.log"))
    shadowed = learned(prepared, Calibration(profile))
    assert shadowed.profile == profile and "until this one is saved beside the map" in shadowed.where
    found = map_calibration(prepared)
    assert "found beside the map (room.globloc-profile.yaml)" in status_line(found)


def test_a_log_without_map_poses_is_refused_in_one_line() -> None:
    scans = [raycast(room_map(), (2.0, 2.0, 0.0), n_beams=90)]
    with pytest.raises(LocalizerError, match="carry no map pose") as err:
        check_posable(scans, "plain.yaml")
    assert "\n" not in str(err.value)
    check_posable([dataclasses.replace(scans[0], reference_pose=(2.0, 2.0, 0.0))], "room.log")
