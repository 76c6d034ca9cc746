import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from localizer.cli import main
from localizer.maps import save_map
from localizer.scans import to_echo_yaml

from .synth import raycast, room_map


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("cli")
    grid = room_map()
    map_path = save_map(grid, tmp / "room.yaml")
    scan = raycast(grid, (2.3, 2.1, 0.4), n_beams=180, noise=0.01)
    scan_path = tmp / "scan.yaml"
    scan_path.write_text(to_echo_yaml(scan))
    return tmp, map_path, scan_path


def test_localize_json_contract(files, capsys):
    tmp, map_path, scan_path = files
    out = tmp / "pose.yaml"
    rc = main(["localize", "--map", str(map_path), "--scan", str(scan_path), "--json",
               "--top-k", "3", "--out", str(out)])
    assert rc == 0
    doc = json.loads(capsys.readouterr().out)
    assert set(doc) >= {"candidates", "ambiguous", "timing"}
    assert {"total_s", "search_s"} <= set(doc["timing"])
    assert 1 <= len(doc["candidates"]) <= 3
    best = doc["candidates"][0]
    assert {"x", "y", "yaw", "cost", "probability", "inlier_fraction", "covariance"} <= set(best)
    assert np.array(best["covariance"]).shape == (3, 3)
    assert math.hypot(best["x"] - 2.3, best["y"] - 2.1) < 0.08
    costs = [c["ranked_cost"] for c in doc["candidates"]]
    assert costs == sorted(costs)  # best first, by the cost they are ranked by
    msg = yaml.safe_load(out.read_text())
    assert msg["header"]["frame_id"] == "map"
    assert msg["pose"]["pose"]["position"]["x"] == pytest.approx(best["x"])
    assert len(msg["pose"]["covariance"]) == 36


def test_localize_human_output_and_lidar_pose(files, capsys):
    _, map_path, scan_path = files
    rc = main(["localize", "--map", str(map_path), "--scan", str(scan_path), "--lidar-pose", "0", "0", "0"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "yaw°" in text and "time: total" in text


@pytest.mark.parametrize(
    "argv, match",
    [
        (["localize", "--map", "missing.yaml", "--scan", "x.yaml"], "missing.yaml: map YAML not found"),
        (["localize", "--map", "{map}", "--scan", "nope.yaml"], "nope.yaml"),
        (["localize", "--map", "{map}", "--scan", "{scan}", "--region", "5", "5", "1", "1"], "region"),
        (["localize", "--map", "{map}", "--scan", "{scan}", "--top-k", "0"], "top_k"),
        (["localize", "--map", "{map}", "--scan", "{scan}", "--sigma-r", "nan", "--sigma-map", "nan"], "sigma"),
        (["localize", "--map", "{map}"], "--scan"),
        (["bench", "--log", "nope.log"], "nope.log: log not found"),
        (["frobnicate"], "invalid choice"),
    ],
)
def test_user_errors_exit_2_with_one_line(files, capsys, argv, match):
    _, map_path, scan_path = files
    argv = [a.format(map=map_path, scan=scan_path) for a in argv]
    try:
        rc = main(argv)
    except SystemExit as exc:  # argparse errors leave through SystemExit
        rc = exc.code
    assert rc == 2
    err = capsys.readouterr().err
    assert match in err
    assert len(err.strip().splitlines()) == 1
    assert "Traceback" not in err


def test_console_script_exit_code(files, tmp_path):
    _, map_path, _ = files
    bad = tmp_path / "garbage.yaml"
    bad.write_bytes(b"\x00\xff\x00garbage")
    proc = subprocess.run(
        [sys.executable, "-m", "localizer.cli", "localize", "--map", str(map_path), "--scan", str(bad)],
        capture_output=True, text=True, timeout=120,
    )
    assert proc.returncode == 2
    assert proc.stderr.startswith("globloc: error:") and "garbage.yaml" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    assert Path(map_path).exists()


def test_library_never_imports_the_gui():
    code = (
        "import sys, localizer, localizer.cli, localizer.bench, localizer.readers, localizer.export; "
        "bad = [m for m in sys.modules if m == 'viser' or m == 'app' or m.startswith('app.')]; "
        "print(bad); sys.exit(1 if bad else 0)"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_globloc_entry_point_has_serve():
    from app.cli import main as app_main

    with pytest.raises(SystemExit) as exc:
        app_main(["serve", "--help"])
    assert exc.value.code == 0


def test_the_cli_starts_without_numpy_numba_or_viser():
    """`globloc --help` and a bad flag answer before the heavy libraries load (issue 12)."""
    import subprocess
    import sys

    code = ("import sys, localizer.cli; "
            "print(sorted(m for m in ('numpy', 'numba', 'scipy', 'cv2', 'viser', 'rosbags', 'yaml') "
            "if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_the_choices_the_parser_offers_are_the_library_s():
    import localizer
    from localizer import choices
    from localizer.covariance import CovarianceConfig
    from localizer.model import LOSSES
    from localizer.search.config import SearchConfig

    assert set(choices.LOSSES) == set(LOSSES)
    for method in choices.METHODS:
        SearchConfig(method=method)
    for calibration in choices.CALIBRATIONS:
        CovarianceConfig(calibration=calibration)
    assert localizer.frames.__name__ == "localizer.frames"  # submodules after a bare import
    assert "localize" in dir(localizer)


# --- issue 20, items 4 and 12: a doubted pose is said so; the table and every flag explained ----


def test_a_doubted_pose_is_written_with_a_warning_on_the_hint_line(tmp_path, capsys):
    from .synth import corridor_map

    map_path = save_map(room_map(), tmp_path / "room.yaml")
    scan = tmp_path / "elsewhere.yaml"  # a scan of another building
    scan.write_text(to_echo_yaml(raycast(corridor_map(12.0, 3.0), (5.0, 1.5, 0.3), n_beams=180, noise=0.01)))
    out = tmp_path / "pose.yaml"
    rc = main(["localize", "--map", str(map_path), "--scan", str(scan), "--out", str(out)])
    assert rc == 0 and out.is_file()  # the exit code is unchanged
    lines = capsys.readouterr().out.splitlines()
    hint = next(line for line in lines if line.startswith(f"wrote {out}"))
    assert "WARNING: the tool doubts this pose" in hint and "not consistent with this map" in hint
    assert hint.endswith("publish it with:")


def test_a_trusted_pose_is_written_without_a_warning(files, capsys):
    tmp, map_path, scan_path = files
    assert main(["localize", "--map", str(map_path), "--scan", str(scan_path), "--out", str(tmp / "ok.yaml")]) == 0
    hint = next(line for line in capsys.readouterr().out.splitlines() if line.startswith("wrote "))
    assert "WARNING" not in hint


def test_the_table_has_a_fit_column_and_a_legend(files, capsys):
    _, map_path, scan_path = files
    assert main(["localize", "--map", str(map_path), "--scan", str(scan_path), "--top-k", "2"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].split()[-2:] == ["inl", "fit"]
    assert lines[1].split()[-1] == "good"
    legend = next(line for line in lines if line.startswith("inl: "))
    assert "'-'" in legend and "fit: good" in legend


def _help_lines(command):
    from localizer.cli import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command").choices[command]
    return {a.option_strings[0]: a.help for a in sub._actions if a.option_strings and a.option_strings[0] != "-h"}


@pytest.mark.parametrize("command", ["localize", "prepare", "bench"])
def test_every_flag_has_a_line_of_help(command):
    helps = _help_lines(command)
    missing = [flag for flag, text in helps.items() if not text]
    assert not missing, missing


def test_flag_help_names_units_and_the_grid_only_flags():
    helps = _help_lines("localize")
    for flag in ("--levels", "--xy-step", "--yaw-step"):
        assert "--method grid only" in helps[flag]
    assert "[deg" in helps["--yaw-step"] and "rad" in helps["--yaw-step"]
    assert "rad" in helps["--lidar-pose"] and "deg" in helps["--lidar-pose"]
    assert "[m]" in helps["--region"] and helps["--loss"].startswith("how a point")
    assert "--force" in helps


@pytest.mark.parametrize(("text", "unit", "value"), [
    ("4", "deg", 4.0), ("4deg", "deg", 4.0), ("4°", "deg", 4.0), (f"{math.pi}rad", "deg", 180.0),
    ("1.5", "rad", 1.5), ("90deg", "rad", math.pi / 2), ("90 DEG", "rad", math.pi / 2), ("0.1rad", "rad", 0.1),
])
def test_angles_take_an_explicit_unit_and_keep_their_default(text, unit, value):
    from localizer.cli_args import angle_in

    assert angle_in(unit)(text) == pytest.approx(value)


def test_a_lidar_yaw_in_degrees_is_the_same_mount(files, capsys):
    _, map_path, scan_path = files
    base = ["localize", "--map", str(map_path), "--scan", str(scan_path), "--json", "--top-k", "1"]
    assert main([*base, "--lidar-pose", "0.1", "0", "0.5235987755982988"]) == 0
    rad = json.loads(capsys.readouterr().out)["candidates"][0]
    assert main([*base, "--lidar-pose", "0.1", "0", "30deg"]) == 0
    deg = json.loads(capsys.readouterr().out)["candidates"][0]
    assert (deg["x"], deg["y"], deg["yaw"]) == pytest.approx((rad["x"], rad["y"], rad["yaw"]))


@pytest.mark.parametrize("argv", [["--yaw-step", "4furlongs"], ["--lidar-pose", "0", "0", "abc"],
                                  ["--lidar-pose", "0deg", "0", "0"]])
def test_a_bad_angle_is_one_line(files, capsys, argv):
    _, map_path, scan_path = files
    try:
        rc = main(["localize", "--map", str(map_path), "--scan", str(scan_path), *argv])
    except SystemExit as done:
        rc = done.code
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and err.startswith("globloc: error: "), err
