"""A map's own profile (issue 17): learned from scans with known poses, kept beside the map
and in the cache, found by `localize` by itself, read by the verdicts; a malformed profile
file is refused in one line."""

from __future__ import annotations

import dataclasses
import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from localizer.api import localize
from localizer.cache import MapCache
from localizer.calibrate import calibrate_map, kappa_scale, rescore, spread_picks, temper
from localizer.calibrate_io import (
    ProfileError,
    beside,
    find_profile,
    load_from_cache,
    parse_profile,
    profile_text,
    read_profile,
    save_to_cache,
    write_profile,
)
from localizer.cli import main
from localizer.hypotheses import Candidate, HypothesisConfig
from localizer.maps import load_map, save_map
from localizer.prepared import prepare
from localizer.profile import MapProfile, Quantiles
from localizer.scans import to_echo_yaml
from localizer.verdicts import ambiguity_reasons, consistency_reasons

from .synth import raycast, room_map, write_carmen

POSES = [(1.0 + 0.37 * k % 8.0, 1.0 + (0.53 * k) % 4.0, (0.7 * k) % 6.0 - 3.0) for k in range(24)]


@pytest.fixture(scope="module")
def mapped(tmp_path_factory):
    """A room saved as a map, its scans at known poses, and their profile."""
    tmp = tmp_path_factory.mktemp("calibrate")
    grid = room_map()
    map_path = save_map(grid, tmp / "room.yaml")
    grid = load_map(map_path)
    scans = [dataclasses.replace(raycast(grid, p, n_beams=180, noise=0.01, seed=k), reference_pose=p)
             for k, p in enumerate(POSES)]
    prepared = prepare(grid)
    profile = calibrate_map(prepared, scans, source="room log", n_scans=20, n_global=3)
    return tmp, map_path, scans, prepared, profile


def test_the_profile_says_what_it_measured(mapped):
    _, _, scans, prepared, profile = mapped
    assert profile.map_hash == prepared.content_hash
    assert profile.n_log == len(scans)
    assert profile.n_used + sum(profile.left_out.values()) == len(scans)
    assert profile.left_out["not sampled"] == len(scans) - 20
    assert 0.0 < profile.misfit.at(0.5) < 1.0 and profile.inliers.at(0.5) > 0.9
    assert profile.kappa_scale >= 1.0
    assert 0 < profile.effective_points <= HypothesisConfig().effective_points
    text = profile.summary()
    assert "room log" in text and "misfit" in text and "κ" in text


def test_the_profile_round_trips_through_yaml_and_the_cache(mapped, tmp_path):
    _, _, _, prepared, profile = mapped
    path = write_profile(tmp_path / "p.yaml", profile)
    assert read_profile(path) == profile
    cache = MapCache(tmp_path / "cache")
    assert save_to_cache(cache, prepared, profile)
    assert load_from_cache(cache, prepared) == profile


def test_localize_finds_the_profile_beside_the_map_and_says_so(mapped, tmp_path):
    _, map_path, scans, _, profile = mapped
    grid = load_map(map_path)
    plain = localize(grid, [scans[3]])
    assert plain.calibration is not None and not plain.calibration.calibrated
    assert "globloc calibrate --map" in plain.to_dict()["calibration"]["command"]
    write_profile(beside(map_path), profile)
    try:
        found = localize(load_map(map_path), [scans[3]])
        doc = found.to_dict()["calibration"]
        assert doc["calibrated"] and doc["source"] == "room log" and "beside the map" in doc["where"]
        assert found.calibration is not None and found.calibration.line().startswith("map: calibrated")
        # the same search re-judged with the profile gives what localize gave with it
        again = rescore(localize(load_map(map_path), [scans[3]], profile=None), profile)
        assert again.consistent == found.consistent and again.ambiguous == found.ambiguous
        assert again.best.probability == pytest.approx(found.best.probability)
        assert np.allclose(again.best.covariance, found.best.covariance)
    finally:
        beside(map_path).unlink()


def test_a_profile_of_another_map_is_not_used(mapped, tmp_path):
    _, _, scans, prepared, profile = mapped
    other = save_map(room_map(width_m=9.0), tmp_path / "other.yaml")
    write_profile(beside(other), profile)
    calibration = find_profile(prepare(load_map(other)))
    assert not calibration.calibrated and "another version" in calibration.note
    given = localize(load_map(other), [scans[0]], profile=profile)
    assert given.calibration is not None and not given.calibration.calibrated


def _candidate(**kw) -> Candidate:
    base = dict(pose=(0.0, 0.0, 0.0), cost=1.0, probability=1.0, inlier_fraction=0.97,
                covariance=np.diag([1e-4, 1e-4, 1e-5]), covariance_ok=True, beams=(97, 1, 2, 0), inlier_rms=0.3)
    return Candidate(**(base | kw))


def _profile(**kw) -> MapProfile:
    q = Quantiles((0.005, 0.5, 0.995), (0.2, 0.3, 0.5))
    base = dict(map_hash="x", source="log", n_log=10, n_used=10, left_out={}, misfit=q,
                inliers=Quantiles((0.005, 0.5, 0.995), (0.9, 0.98, 1.0)),
                see_through=Quantiles((0.005, 0.5, 0.995), (0.0, 0.01, 0.03)), sigma_xy=Quantiles((0.5,), (0.01,)),
                sigma_yaw=Quantiles((0.5,), (0.001,)), kappa_scale=1.0, nees=Quantiles((0.5,), (1.0,)), in95=1.0,
                effective_points=30.0, n_global=0, global_right=0, margin=2.4)
    return MapProfile(**(base | kw))


def test_the_verdicts_read_the_map_s_own_distribution():
    profile = _profile()
    config = HypothesisConfig()
    from localizer.profile import SPREAD_SCALE, SPREAD_TAIL

    spread = (profile.misfit.at(SPREAD_TAIL) - 0.3) * SPREAD_SCALE
    assert profile.upper("misfit") == pytest.approx(0.3 + profile.margin * spread)
    assert profile.score(0.3 + 2 * spread, 0.01, 0.98)["misfit"] == pytest.approx(2.0)
    assert consistency_reasons(_candidate(), config, profile) == []
    # a misfit the global constant (1.15) passes, but this tight map's own scans never reach
    loose = _candidate(inlier_rms=0.9)
    assert consistency_reasons(loose, config) == []
    reasons = consistency_reasons(loose, config, profile)
    assert [r.code for r in reasons] == ["loose_fit"] and "this map's own scans" in reasons[0].text
    assert [r.code for r in consistency_reasons(_candidate(beams=(90, 8, 2, 0)), config, profile)] == [
        "sees_through_walls"]
    assert [r.code for r in consistency_reasons(_candidate(inlier_fraction=0.7), config, profile)] == [
        "few_inliers"]
    # a noisy map's own yardstick passes what the global constant flags
    noisy = _profile(misfit=Quantiles((0.005, 0.5, 0.995), (0.6, 0.9, 1.3)))
    assert [r.code for r in consistency_reasons(_candidate(inlier_rms=1.2), config)] == ["loose_fit"]
    assert consistency_reasons(_candidate(inlier_rms=1.2), config, noisy) == []


def test_a_low_calibrated_p1_is_ambiguous():
    probs = np.array([0.7, 0.15, 0.15])
    cands = [_candidate(), _candidate(pose=(5.0, 0.0, 0.0)), _candidate(pose=(0.0, 5.0, 0.0))]
    config = HypothesisConfig()
    assert [r.code for r in ambiguity_reasons(cands, probs, False, config)] == []
    assert [r.code for r in ambiguity_reasons(cands, probs, False, config, _profile())] == ["low_probability"]


def test_kappa_and_temper_move_only_the_safe_way():
    rng = np.random.default_rng(0)
    cov = np.diag([1e-4, 1e-4, 1e-5])
    wide = [(rng.normal(0, 1, 3) * np.sqrt([1e-2, 1e-2, 1e-3]), cov) for _ in range(200)]
    assert kappa_scale(wide) > 2.0  # errors ten times Σ's σ widen it
    tight = [(np.zeros(3), cov) for _ in range(50)]
    assert kappa_scale(tight) == 1.0  # never narrowed below today's
    right = [(np.array([0.0, 5.0]), 0, 100)] * 5
    assert temper(right, 30.0) == pytest.approx(30.0)
    wrong = [(np.array([0.0, 0.1]), 1, 100)] * 5
    assert temper(wrong, 30.0) < 30.0
    assert spread_picks(10, 3) == [0, 4, 9] and spread_picks(2, 5) == [0, 1]


@pytest.mark.parametrize("text, words", [
    ("", "mapping"),
    ("version: 1\n", "has no"),
    ("[1, 2", "not a globloc profile"),
    ("a: &x 1\nb: *x\n", "not a globloc profile"),
    ("- 1\n- 2\n", "mapping"),
    ("version: 7\n", "version 7"),
])
def test_a_malformed_profile_is_refused_in_one_line(text, words):
    with pytest.raises(ProfileError) as err:
        parse_profile(text, "p.yaml")
    assert "\n" not in str(err.value) and words in str(err.value)


@pytest.mark.parametrize("field, value", [("kappa_scale", ".nan"), ("kappa_scale", "1e300"),
                                          ("effective_points", "-1"), ("n_used", "-3"), ("source", "[1]")])
def test_a_profile_with_a_bad_number_is_refused(mapped, field, value):
    text = profile_text(mapped[4])
    lines = [f"{field}: {value}" if line.startswith(f"{field}:") else line for line in text.splitlines()]
    with pytest.raises(ProfileError) as err:
        parse_profile("\n".join(lines), "p.yaml")
    assert "\n" not in str(err.value)


def test_a_huge_or_truncated_profile_file_is_refused(mapped, tmp_path):
    text = profile_text(mapped[4])
    cut = tmp_path / "cut.yaml"
    cut.write_text(text[: len(text) // 2])
    with pytest.raises(ProfileError):
        read_profile(cut)
    huge = tmp_path / "huge.yaml"
    huge.write_text("x: [" + ", ".join(["1"] * 5000) + "]\n")
    with pytest.raises(ProfileError):
        read_profile(huge)
    quantiles_nan = re.sub(r"values: \[[^,]+,", "values: [.nan,", text, count=1)
    assert quantiles_nan != text
    with pytest.raises(ProfileError):
        parse_profile(quantiles_nan, "p.yaml")




def test_the_calibrate_command_learns_keeps_and_localize_reports_it(mapped, tmp_path, capsys):
    _, _, _, _, _ = mapped
    grid = room_map()
    map_path = save_map(grid, tmp_path / "room.yaml")
    grid = load_map(map_path)
    scans = [dataclasses.replace(raycast(grid, p, n_beams=180, fov=math.pi, noise=0.01, seed=k), reference_pose=p)
             for k, p in enumerate(POSES)]
    log = write_carmen(scans, tmp_path / "room.log")
    scan_path = tmp_path / "scan.yaml"
    scan_path.write_text(to_echo_yaml(scans[5]))
    assert main(["localize", "--map", str(map_path), "--scan", str(scan_path)]) == 0
    assert "map: uncalibrated" in capsys.readouterr().out
    assert main(["calibrate", "--map", str(map_path), "--log", str(log), "--scans", "20", "--global-scans", "2",
                 "--beside"]) == 0
    out = capsys.readouterr().out
    assert "calibrated from room.log" in out and "kept in:" in out and beside(map_path).is_file()
    assert main(["localize", "--map", str(map_path), "--scan", str(scan_path), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["calibration"]["calibrated"] and doc["calibration"]["source"] == "room.log (CARMEN corrected poses)"
    beside(map_path).unlink()
    # still found: the cache keeps it by the map's content
    assert main(["localize", "--map", str(map_path), "--scan", str(scan_path), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["calibration"]["where"] == "cache"


def test_calibrate_refuses_a_log_without_poses_in_one_line(mapped, tmp_path, capsys):
    _, map_path, scans, _, _ = mapped
    plain = tmp_path / "scan.yaml"
    plain.write_text(to_echo_yaml(dataclasses.replace(scans[0], reference_pose=None)))
    assert main(["calibrate", "--map", str(map_path), "--log", str(plain)]) == 2
    err = capsys.readouterr().err.strip()
    assert "no map pose" in err and "\n" not in err
    assert main(["calibrate", "--map", str(map_path), "--log", str(plain), "--scans", "3"]) == 2


SHARED = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "logs" / "radish_gmapping_corrected"


@pytest.mark.skipif(not (SHARED / "aces-corrected.log.gz").is_file(), reason="needs ../shared/data")
def test_bench_calibrated_on_two_shared_logs_scores_before_and_after():
    from localizer.bench.calibrated import run_calibrated

    logs = [SHARED / "aces-corrected.log.gz", SHARED / "csail-corrected.log.gz"]
    text, doc = run_calibrated(logs, n_cases=2, n_cross=1, n_calibrate=20, echo=None)
    assert "right flagged" in text and "leave-one-building-out" in text
    rows = {(r["building"], r["when"]): r for r in doc["rows"]}
    assert rows[("all", "before")]["top1"] == rows[("all", "after")]["top1"]  # the search does not read the profile
    assert rows[("all", "after")]["cross"] == 2
    assert {q["kind"] for q in doc["queries"]} == {"own", "cross"}
    for profile in doc["profiles"].values():
        assert profile["n_used"] >= 10



def test_calibrate_out_never_replaces_an_input_or_a_foreign_file(mapped, tmp_path, capsys):
    """``--out`` follows the rule of every writer (issue 19): inputs never, foreign files only with --force."""
    _, map_path, _, _, _ = mapped
    notes = tmp_path / "notes.txt"
    notes.write_text("mine\n")
    before = Path(map_path).read_bytes()
    for target in (map_path, notes):
        assert main(["calibrate", "--map", str(map_path), "--log", str(notes), "--out", str(target)]) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith("globloc: error:") and "\n" not in err
    assert Path(map_path).read_bytes() == before and notes.read_text() == "mine\n"


def test_a_profile_without_its_margin_takes_the_global_one(mapped, tmp_path):
    """A profile file (or cache item) written before the margin was kept reads, it does not crash;
    a version-1 file (its margin was for the 99th-percentile spread) takes today's margin and p1 floor."""
    from localizer.profile import MARGIN, MIN_P1

    _, _, _, prepared, profile = mapped
    doc = profile.to_dict()
    del doc["margin"]
    path = tmp_path / "old.globloc-profile.yaml"
    path.write_text("# globloc map profile: old\n" + json.dumps(doc))
    assert read_profile(path).margin == MARGIN
    old = {k: v for k, v in profile.to_dict().items() if k != "min_p1"} | {"version": 1, "margin": 2.4}
    path.write_text("# globloc map profile: old\n" + json.dumps(old))
    back = read_profile(path)
    assert (back.margin, back.min_p1, back.version) == (MARGIN, MIN_P1, 2) and back.misfit == profile.misfit
    bad = profile.to_dict() | {"min_p1": 1.5}
    path.write_text(json.dumps(bad))
    with pytest.raises(ProfileError, match="min_p1"):
        read_profile(path)
    cache = MapCache(tmp_path / "cache")
    blob = json.dumps({"version": doc["version"]}).encode()  # a cached item missing most fields: no profile
    assert cache.save(prepared.key, "profile", {"json": np.frombuffer(blob, np.uint8)})
    assert load_from_cache(cache, prepared) is None


def test_an_uploaded_map_is_never_looked_up_beside_a_file_of_its_name(mapped, tmp_path, monkeypatch):
    """An upload's name is the user's text, not a path here: its profile comes from the cache only."""
    from localizer.maps import map_from_bytes

    _, map_path, _, _, _ = mapped
    monkeypatch.chdir(tmp_path)
    (tmp_path / "room.globloc-profile.yaml").write_text("not: a profile\n")  # would be refused if read
    text = Path(map_path).read_text()
    image = Path(map_path).with_suffix(".pgm").read_bytes()
    uploaded = map_from_bytes(text, image, source="room.yaml")
    assert uploaded.yaml_path == "" and load_map(map_path).yaml_path == str(map_path)
    calibration = find_profile(prepare(uploaded), cache=None)
    assert not calibration.calibrated


def test_the_inlier_share_the_watchdog_reads_is_kept_and_an_older_profile_reads_without_it(mapped, tmp_path):
    """The profile keeps the inlier share over the beams that reached something (people left
    out: `hit_inliers`), which the watchdog sums; a profile written before it reads, and the
    watchdog then falls back to the plain inlier share. A malformed one is refused in one line."""
    _, _, _, _, profile = mapped
    assert profile.inliers_seen is not None and profile.watched[-1] == ("inliers_seen", False)
    assert profile.inliers_seen.at(0.5) >= profile.inliers.at(0.5)
    doc = {k: v for k, v in profile.to_dict().items() if k != "inliers_seen"}
    path = tmp_path / "old.globloc-profile.yaml"
    path.write_text("# globloc map profile: old\n" + json.dumps(doc))
    old = read_profile(path)
    assert old.inliers_seen is None and old.watched[-1] == ("inliers", False)
    path.write_text(json.dumps(profile.to_dict() | {"inliers_seen": None}))
    assert read_profile(path).inliers_seen is None
    for bad in ({"levels": [0.5], "values": [float("nan")]}, "many", {"levels": [0.5]}, [1e300]):
        path.write_text(json.dumps(profile.to_dict() | {"inliers_seen": bad}))
        with pytest.raises(ProfileError, match="inliers_seen") as err:
            read_profile(path)
        assert "\n" not in str(err.value)


def test_hit_inliers_leaves_out_the_beams_that_end_in_free_space():
    from localizer.profile import hit_inliers

    cand = Candidate(pose=(0.0, 0.0, 0.0), cost=0.0, probability=1.0, inlier_fraction=0.6, inlier_rms=0.02,
                     covariance=None, covariance_ok=False, beams=(60, 0, 40, 0))
    assert hit_inliers(cand, 0.6) == pytest.approx(1.0)
    assert hit_inliers(dataclasses.replace(cand, beams=(0, 0, 10, 0)), 0.0) == 0.0  # nothing reached a wall
    assert hit_inliers(dataclasses.replace(cand, beams=None), 0.6) == 0.6
