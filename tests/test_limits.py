"""Tests for `localizer.limits`, the one-line messages of `localizer.errors`, the range rules of
`localizer._validate`, and the CLI's ``--max-*`` flags."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from localizer import limits
from localizer._validate import (
    check_coordinate,
    check_lidar_pose,
    check_pose,
    check_region,
    check_resolution,
    check_sigma,
    check_stamp,
    check_yaw,
)
from localizer._yaml import Refused, TooManyNodes, load_document
from localizer.cli import build_parser, main
from localizer.errors import ConfigError, LocalizerError, MapError, format_error, one_line, shown, summarize
from localizer.model import ModelConfig
from localizer.search.config import GridConfig, SearchConfig, check_grid_poses
from tests.test_hostile_files import valid_map, valid_scan

# --- limits ------------------------------------------------------------------------------


def test_defaults_and_flags() -> None:
    assert limits.active() == limits.DEFAULTS
    assert limits.DEFAULTS.beams == 100_000 and limits.DEFAULTS.top_k == 100
    assert [limits.flag(n) for n in ("top_k", "file_bytes")] == ["--max-top-k", "--max-file-bytes"]
    assert limits.over("beams") == "over the limit of 100000 (--max-beams)"
    assert limits.over("file_bytes", "bytes") == f"over the limit of {2 * limits.GIB} bytes (--max-file-bytes)"


def test_every_limit_is_documented_and_has_a_flag() -> None:
    doc = limits.__doc__ or ""
    options = {a for action in build_parser()._subparsers._group_actions[0].choices["localize"]._actions  # type: ignore[union-attr]
               for a in action.option_strings}
    for name in limits.NAMES:
        assert f"``{name}``" in doc and limits.flag(name) in doc
        assert limits.flag(name) in options


def test_override_and_configure_restore() -> None:
    with limits.override(beams=4, scans=2) as active:
        assert (active.beams, active.scans, limits.active().cells) == (4, 2, limits.DEFAULTS.cells)
    assert limits.active() == limits.DEFAULTS
    previous = limits.configure(top_k=3)
    try:
        assert previous == limits.DEFAULTS and limits.active().top_k == 3
    finally:
        limits.configure()
    assert limits.active() == limits.DEFAULTS


@pytest.mark.parametrize(("changes", "match"), [({"beams": 0}, "limit beams"), ({"beams": 2.5}, "integer"),
                                                 ({"beams": True}, "integer"), ({"nope": 3}, "unknown limit nope")])
def test_bad_limits(changes: dict[str, object], match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        limits.configure(**changes)
    assert limits.active() == limits.DEFAULTS


def test_echo_documents_may_always_hold_two_scans_worth() -> None:
    assert limits.DEFAULTS.echo_nodes() == 201_000
    with limits.override(beams=1_000_000):
        assert limits.active().echo_nodes() == 2_001_000


# --- one line ------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("text", "line"),
    [
        ("plain", "plain"),
        ("a\nb\rc\td", "a\\nb\\rc\\td"),
        ("\x1b[31mred\x1b[0m", "\\x1b[31mred\\x1b[0m"),
        ("nul\x00 del\x7f c1\x85", "nul\\x00 del\\x7f c1\\x85"),
        ("ls\u2028ps\u2029bidi\u202e", "ls\\u2028ps\\u2029bidi\\u202e"),
        ("surrogate \udcff", "surrogate \\udcff"),
        ("grüße, 日本, ø and a nbsp\xa0here", "grüße, 日本, ø and a nbsp\xa0here"),
    ],
)
def test_one_line_escapes(text: str, line: str) -> None:
    assert one_line(text) == line


def test_one_line_caps_the_length_quickly() -> None:
    huge = "x\n" * 10_000_000
    line = one_line(huge)
    assert len(line) == 400 and line.endswith("...") and "\n" not in line
    assert one_line("y" * 400) == "y" * 400 and one_line("y" * 401).endswith("...")


def test_shown_is_short_whatever_the_value() -> None:
    nested: list[object] = [1] * 9
    for _ in range(12):  # what an alias bomb expands to: 9**12 leaves, shared
        nested = [nested] * 9
    assert len(shown(nested)) <= 60
    assert shown("a\nb") == "'a\\nb'"
    assert "..." in shown("z" * 10_000) and len(shown("z" * 10_000)) <= 60

    class Broken:
        def __repr__(self) -> str:
            raise RuntimeError("no")

    assert shown(Broken()).startswith("<Broken")


def test_summarize_third_party_messages() -> None:
    multi = ValueError("Could not parse:\n'MSG: tf\x12_msgs\n" + "=" * 500 + "\n'")
    text = summarize(multi)
    assert "\n" not in text and "\\x12" in text and len(text) <= 160
    assert summarize(KeyError()) == "KeyError"
    assert summarize("") == "error"


def test_format_error() -> None:
    assert format_error(MapError("m.yaml: bad\nthing")) == "m.yaml: bad\\nthing"
    assert format_error(ZeroDivisionError("boom")) == "internal error (ZeroDivisionError: boom)"


# --- range rules ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda: check_resolution("res", 1e300), r"res must lie in \[0.0001, 100\] m per cell, got 1e\+300"),
        (lambda: check_resolution("res", 1e-5), "res must lie in"),
        (lambda: check_resolution("res", 0.0), "res must be > 0"),
        (lambda: check_resolution("res", math.nan), "res must be finite"),
        (lambda: check_coordinate("x", 1e308), r"x must lie in \[-1e\+07, 1e\+07\] m"),
        (lambda: check_coordinate("x", -math.inf), "x must be finite"),
        (lambda: check_yaw("yaw", 90.0), r"yaw must lie in \[-2π, 2π\] rad, got 90.0 \(radians, not degrees\?\)"),
        (lambda: check_yaw("yaw", 1e300), "yaw must lie in"),
        (lambda: check_pose("p", (1.0, 2.0)), "p must be three numbers"),
        (lambda: check_pose("p", ("a", 2, 3)), "p must be three numbers"),
        (lambda: check_pose("p", (math.nan, 0, 0)), "p must be three finite numbers"),
        (lambda: check_lidar_pose("--lidar-pose", (1e308, 0, 0)), "--lidar-pose x and y must lie in"),
        (lambda: check_lidar_pose("--lidar-pose", (101, 0, 0)), r"\[-100, 100\] m"),
        (lambda: check_region("region", (0, 0, 1e308, 1)), "region bound must lie in"),
        (lambda: check_region("region", (1, 0, 0, 1)), "XMIN < XMAX"),
        (lambda: check_sigma("sigma_r", 1e300, 10.0, "m"), r"sigma_r must lie in \[0, 10\] m"),
        (lambda: check_sigma("sigma_r", -1.0, 10.0, "m"), "finite value >= 0"),
        (lambda: check_stamp("stamp", 1e300), "stamp must be a finite time"),
    ],
)
def test_range_rules(call: object, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        call()  # type: ignore[operator]


def test_range_rules_accept_the_physical_range_and_take_the_loader_error() -> None:
    check_resolution("r", 1e-4)
    check_resolution("r", 100.0)
    check_yaw("yaw", -2 * math.pi)
    assert check_pose("p", [1, 2, 3]) == (1.0, 2.0, 3.0)
    check_region("region", (-1e7, -1e7, 1e7, 1e7))
    with pytest.raises(MapError, match="^m.yaml: 'resolution' must lie"):
        check_resolution("'resolution'", 1e300, where="m.yaml: ", error=MapError)


@pytest.mark.parametrize(
    ("options", "match"),
    [
        ({"sigma_r": 1e300}, "sigma_r must lie in"),
        ({"sigma_theta": 2.0}, "sigma_theta must lie in"),
        ({"sigma_map": 11.0}, "sigma_map must lie in"),
        ({"truncation": 1e300}, "truncation must lie in"),
        ({"inlier_sigmas": 1e9}, "inlier_sigmas must lie in"),
    ],
)
def test_model_config_bounds(options: dict[str, float], match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        ModelConfig(**options)  # type: ignore[arg-type]


def test_search_limits() -> None:
    with pytest.raises(ConfigError, match=r"top_k 101 is over the limit of 100 \(--max-top-k\)"):
        SearchConfig(top_k=101)
    with limits.override(top_k=1000):
        assert SearchConfig(top_k=1000).top_k == 1000
    with pytest.raises(ConfigError, match=r"36000 coarse headings, over the limit of 3600 \(--max-headings\)"):
        GridConfig(yaw_step=math.radians(0.01))
    assert GridConfig(yaw_step=math.radians(0.1)).n_headings == 3600
    assert GridConfig().n_headings == 90
    with pytest.raises(ConfigError, match="xy_step must lie in"):
        GridConfig(xy_step=1e300)
    with pytest.raises(ConfigError, match=r"refine_count must lie in"):
        GridConfig(refine_count=10**9)
    with limits.override(search_poses=100), pytest.raises(ConfigError, match=r"101 positions x 1 headings"):
        check_grid_poses(101, 1, GridConfig())


# --- the YAML loader -------------------------------------------------------------------------


def test_yaml_loader_refuses_aliases_merges_and_tags() -> None:
    with pytest.raises(Refused, match=r"line 2: YAML aliases \(\*x\)"):
        load_document("a: &x 1\nb: *x\n", 10)
    with pytest.raises(Refused, match="merge keys"):
        load_document("<<: {a: 1}\n", 10)
    with pytest.raises(Refused, match="tag tag:yaml.org,2002:set"):
        load_document("!!set {a, b}\n", 10)


def test_yaml_loader_counts_values() -> None:
    assert load_document("[1, 2, 3]", 4) == [1, 2, 3]
    with pytest.raises(TooManyNodes, match="more than 3 values"):
        load_document("[1, 2, 3]", 3)
    big = "ranges: [" + "0," * 100_000 + "]"
    with pytest.raises(TooManyNodes) as info:
        load_document(big, 1000)
    assert info.value.path == ("ranges",)


def test_yaml_loader_is_iterative() -> None:
    deep = "[" * 20_000 + "]" * 20_000
    with pytest.raises(Exception) as info:  # libyaml's own depth limit, or ours: never a RecursionError
        load_document(deep, 10**6)
    assert not isinstance(info.value, RecursionError)


# --- the CLI flags ---------------------------------------------------------------------------


def test_max_flags_set_the_limits_for_one_run(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["localize", "--map", str(valid_map(tmp_path)), "--scan", str(valid_scan(tmp_path))]
    assert main([*argv, "--max-beams", "50"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "90 beams in one scan, over the limit of 50 (--max-beams)" in err
    assert limits.active() == limits.DEFAULTS  # back to the defaults after the run
    with pytest.raises(SystemExit) as info:
        main([*argv, "--max-beams", "0"])
    assert info.value.code == 2
    assert "--max-beams: must be >= 1, got 0" in capsys.readouterr().err


def test_cli_internal_errors_are_one_line(monkeypatch: pytest.MonkeyPatch, tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    import localizer.maps

    def broken(path: object) -> None:
        raise ZeroDivisionError("a bug\nwith two lines")

    monkeypatch.setattr(localizer.maps, "load_map", broken)
    monkeypatch.delenv("GLOBLOC_DEBUG", raising=False)
    assert main(["localize", "--map", "m.yaml", "--scan", "s.yaml"]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "internal error (ZeroDivisionError: a bug with two lines)" in err


def test_long_and_odd_paths_are_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    for path in ("x" * 5000 + ".yaml", "bad\x1b[2J\nname.yaml", "/dev/null/x.yaml"):
        assert main(["localize", "--map", path, "--scan", "s.yaml"]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and err.startswith("globloc: error: ") and "\x1b" not in err
        assert len(err) < 450


def test_every_error_is_a_localizer_error() -> None:
    for cls in (MapError, ConfigError):
        assert issubclass(cls, LocalizerError)
