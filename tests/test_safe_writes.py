"""Nothing a user owns is replaced: ``--out`` and ``bench --out-dir`` (issue 19, items 1-3).

The rule lives in `localizer.fileio.Guard`; these tests drive it through the CLI, with
every hostile file built here, in ``tmp_path``.
"""

import os
from pathlib import Path

import pytest

from localizer.cli import main
from localizer.maps import save_map
from localizer.scans import to_echo_yaml

from .synth import raycast, room_map


def is_pose_yaml(head: bytes) -> bool:
    from localizer.fileio import is_pose_yaml

    return is_pose_yaml(head)


@pytest.fixture
def files(tmp_path):
    grid = room_map()
    map_path = save_map(grid, tmp_path / "room.yaml")
    scan_path = tmp_path / "scan.yaml"
    scan_path.write_text(to_echo_yaml(raycast(grid, (2.3, 2.1, 0.4), n_beams=180, noise=0.01)))
    return tmp_path, map_path, scan_path


def _localize(map_path, scan_path, out, *extra):
    return main(["localize", "--map", str(map_path), "--scan", str(scan_path), "--top-k", "2",
                 "--out", str(out), *extra])


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in folder.iterdir() if p.is_file()}


@pytest.mark.parametrize("which", ["map", "image", "scan"])
@pytest.mark.parametrize("force", [False, True])
def test_out_never_replaces_an_input(files, capsys, which, force):
    tmp, map_path, scan_path = files
    out = {"map": map_path, "image": tmp / "room.pgm", "scan": scan_path}[which]
    before = _snapshot(tmp)
    rc = _localize(map_path, scan_path, out, *(["--force"] if force else []))
    err = capsys.readouterr().err
    assert rc == 2
    assert err.count("\n") == 1 and "is an input of this command" in err, err
    assert _snapshot(tmp) == before


def test_out_never_replaces_an_input_through_a_symlink_or_hard_link(files, capsys):
    tmp, map_path, scan_path = files
    (tmp / "links").mkdir()
    (tmp / "links" / "alias.yaml").symlink_to(map_path)
    os.link(scan_path, tmp / "hard.yaml")
    (tmp / "dir_link").symlink_to(tmp, target_is_directory=True)
    before = _snapshot(tmp)
    for out in (tmp / "links" / "alias.yaml", tmp / "hard.yaml", tmp / "dir_link" / "room.pgm"):
        assert _localize(map_path, scan_path, out, "--force") == 2
        assert "is an input of this command" in capsys.readouterr().err
    assert _snapshot(tmp) == before


def test_out_refuses_a_foreign_file_unless_forced(files, capsys):
    tmp, map_path, scan_path = files
    foreign = tmp / "notes.yaml"
    foreign.write_text("important: robot calibration\n")
    assert _localize(map_path, scan_path, foreign) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "not a pose file that globloc wrote" in err and "--force" in err
    assert foreign.read_text() == "important: robot calibration\n"
    assert _localize(map_path, scan_path, foreign, "--force") == 0
    assert is_pose_yaml(foreign.read_bytes())


def test_out_refuses_a_read_only_file_through_a_symlinked_folder(files, capsys):
    """What root would replace: a read-only file of someone else's (chmod 0444 stands in)."""
    tmp, map_path, scan_path = files
    (tmp / "etc").mkdir()
    victim = tmp / "etc" / "passwd"
    victim.write_text("root:x:0:0\n")
    victim.chmod(0o444)
    (tmp / "via").symlink_to(tmp / "etc", target_is_directory=True)
    assert _localize(map_path, scan_path, tmp / "via" / "passwd") == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "not replacing it" in err
    assert victim.read_text() == "root:x:0:0\n"


def test_out_replaces_its_own_pose_file_and_an_empty_file(files, capsys):
    tmp, map_path, scan_path = files
    out = tmp / "pose.yaml"
    assert _localize(map_path, scan_path, out) == 0
    first = out.read_bytes()
    assert is_pose_yaml(first)
    assert _localize(map_path, scan_path, out) == 0  # globloc's own: replaced without --force
    empty = tmp / "empty.yaml"
    empty.touch()
    assert _localize(map_path, scan_path, empty) == 0
    assert is_pose_yaml(empty.read_bytes())
    capsys.readouterr()


def test_pose_recogniser_wants_the_whole_file():
    assert not is_pose_yaml(b"")
    assert not is_pose_yaml(b"header:\n  stamp:\n")
    assert not is_pose_yaml(b"\x00" * 100)


def test_guard_refuses_a_file_of_another_owner(tmp_path, monkeypatch):
    from localizer.fileio import Guard, check_target

    path = tmp_path / "pose.yaml"
    path.write_text("x\n")
    monkeypatch.setattr(os, "geteuid", lambda: os.stat(path).st_uid + 1)
    with pytest.raises(Exception, match="owned by another user"):
        check_target(path, guard=Guard(lambda head: True, "pose file"))


def _bench_log(tmp_path: Path) -> Path:
    """A tiny CARMEN log; the bench fails on it later, what matters is what it wrote before."""
    log = tmp_path / "house.log"
    log.write_text("# nothing\n")
    return log


@pytest.mark.parametrize("name", ["house.yaml", "house.pgm"])
def test_bench_out_dir_keeps_a_users_map(tmp_path, capsys, name):
    log = _bench_log(tmp_path)
    out_dir = tmp_path / "maps"
    out_dir.mkdir()
    (out_dir / name).write_text("image: house.pgm\nresolution: 0.05\n")
    rc = main(["bench", "--log", str(log), "--out-dir", str(out_dir), "--cases", "1"])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1, err
    assert "not replacing it" in err and name in err
    assert (out_dir / name).read_text() == "image: house.pgm\nresolution: 0.05\n"


def test_bench_out_dir_replaces_its_own_map(tmp_path):
    log = _bench_log(tmp_path)
    out_dir = tmp_path / "maps"
    save_map(room_map(), out_dir / "house.yaml")
    from localizer.fileio import is_saved_map_yaml

    assert is_saved_map_yaml((out_dir / "house.yaml").read_bytes())
    from localizer.bench_cli import check_out_dir

    check_out_dir(out_dir, [log], [], force=False)  # no error: both files are globloc's
    (out_dir / "house.yaml").write_text("image: house.pgm\n")  # the YAML is the user's now
    with pytest.raises(Exception, match="house"):
        check_out_dir(out_dir, [log], [], force=False)
    check_out_dir(out_dir, [log], [], force=True)


def test_serve_out_is_checked_before_the_server_starts(files):
    """``serve --out`` follows the same rule, at once (the page would write there on Export)."""
    import subprocess
    import sys

    tmp, map_path, scan_path = files
    foreign = tmp / "notes.txt"
    foreign.write_text("mine\n")
    root = Path(__file__).resolve().parent.parent
    for out, expect in ((map_path, "is an input of this command"), (foreign, "not a pose file that globloc wrote")):
        done = subprocess.run(
            [sys.executable, "-c", "import sys; from app.cli import main; sys.exit(main())", "serve",
             "--map", str(map_path), "--scan", str(scan_path), "--port", "0", "--out", str(out)],
            capture_output=True, text=True, timeout=60, cwd=root, env={**os.environ, "PYTHONPATH": str(root)})
        assert done.returncode == 2 and expect in done.stderr and done.stderr.count("\n") == 1, done.stderr
    assert foreign.read_text() == "mine\n"
