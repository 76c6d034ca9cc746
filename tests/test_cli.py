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
