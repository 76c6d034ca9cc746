"""The scan set: one object per mode (standing still, a drive) behind the one pipeline of `localize`."""

from __future__ import annotations

import ast
import dataclasses
import types
from pathlib import Path

import numpy as np
import pytest

from localizer import Settings, localize, prepare
from localizer.drive import DriveError
from localizer.model import scan_points
from localizer.scanset import DriveSet, StationarySet, scan_set
from tests.test_drive import door_corridor, drive_scans

LOCALIZER = Path(__file__).resolve().parent.parent / "localizer"


@pytest.fixture(scope="module")
def corridor() -> tuple[object, object]:
    grid = door_corridor(length_m=30.0)
    return grid, prepare(grid)


def test_scan_set_picks_the_mode(corridor) -> None:
    grid, _ = corridor
    settings = Settings()
    drive = drive_scans(grid, 2.0, 4.0)
    one = scan_set(drive[-1:], settings)
    assert isinstance(one, StationarySet) and one.stack is None and not one.moved and one.motion is None
    still = scan_set([drive[-1]] * 3, settings)
    assert isinstance(still, StationarySet) and still.stack is not None and not still.moved
    moving = scan_set(drive, settings)
    assert isinstance(moving, DriveSet) and moving.motion is moving.drive and moving.stack is None
    assert not moving.moved and moving.motion.span_scans == len(drive)
    stacked = scan_set(drive, Settings.from_options(drive_stationary=True))
    assert isinstance(stacked, StationarySet) and stacked.moved  # a drive stacked as if still: a smear


def test_a_stationary_set_searches_only_the_scans_that_agree_with_the_first(corridor) -> None:
    grid, _ = corridor
    settings = Settings.from_options(drive_stationary=True)
    scans = drive_scans(grid, 5.0, 3.0, step=1.5)
    chosen = StationarySet.of(scans, settings)
    assert chosen.stack is not None and chosen.stack.moved_scans
    kept = [s for k, s in enumerate(scans) if k not in set(chosen.stack.moved_scans)]
    assert list(chosen.scans) == kept and scans[0] in chosen.scans
    assert np.array_equal(chosen.points(settings).xy, scan_points(kept, settings.model).xy)
    off = StationarySet.of(scans, Settings.from_options(drive_stationary=True, stack_enabled=False))
    assert off.stack is None and list(off.scans) == scans


def test_a_drive_set_searches_its_scans_where_the_drive_puts_them(corridor) -> None:
    grid, prepared = corridor
    settings = Settings()
    chosen = scan_set(drive_scans(grid, 2.0, 4.0), settings)
    assert isinstance(chosen, DriveSet)
    want = scan_points(chosen.drive.scans, settings.model, None, chosen.drive.poses)
    assert np.array_equal(chosen.points(settings).xy, want.xy)
    nothing = types.SimpleNamespace(poses=np.empty((0, 3)))  # a search that found no pose: nothing to check
    assert chosen.check(prepared, nothing, settings) == (chosen, False)  # type: ignore[arg-type]


def test_a_drive_the_map_moves_is_searched_again_then_reported_as_searched(corridor, monkeypatch) -> None:
    grid, prepared = corridor
    scans = drive_scans(grid, 2.0, 4.0)
    calls: list[int] = []

    def first_only(a, b) -> bool:  # the map moves the drive at the first answer only
        calls.append(1)
        return len(calls) == 1

    monkeypatch.setattr("localizer.scanset.moved_much", first_only)
    hyps = localize(prepared, scans, profile=None)
    assert len(calls) == 2
    assert {"first_search_s", "edt_s", "stack_s", "search_s", "covariance_s", "total_s"} <= set(hyps.timing)
    assert hyps.timing["search_s"] >= hyps.timing["first_search_s"]
    assert hyps.motion is not None and not hyps.moved and hyps.stack is None


def test_a_drive_that_does_not_settle_is_refused(corridor, monkeypatch) -> None:
    grid, prepared = corridor
    scans = drive_scans(grid, 2.0, 4.0)
    monkeypatch.setattr("localizer.scanset.moved_much", lambda a, b: True)
    with pytest.raises(DriveError, match="do not settle"):
        localize(prepared, scans, profile=None)
    settings = Settings()
    chosen = scan_set(scans, settings)
    assert isinstance(chosen, DriveSet)
    answer = types.SimpleNamespace(poses=np.array([scans[-1].reference_pose]))
    again, search = chosen.check(prepared, answer, settings)  # type: ignore[arg-type]
    assert search and isinstance(again, DriveSet) and again.searched_again
    with pytest.raises(DriveError, match="do not settle"):
        again.check(prepared, answer, settings)  # type: ignore[arg-type]
    assert dataclasses.replace(again, searched_again=False).check(prepared, answer, settings)[1]  # type: ignore[arg-type]


def _imports(module: str) -> set[str]:
    """The localizer modules ``module`` imports, at any level (TYPE_CHECKING and in functions too)."""
    tree = ast.parse((LOCALIZER / f"{module}.py").read_text())
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.level == 1:
            found |= {node.module} if node.module else {a.name for a in node.names}
    return found


def test_what_hypotheses_holds_sits_below_it() -> None:
    """No import circle through the result: what it holds imports nothing that computes it."""
    assert _imports("scan_checks") <= {"geometry", "scans.laserscan"}
    assert _imports("candidate") <= {"geometry"}
    assert not _imports("hypotheses") & {"drive", "stack", "scanset", "api", "search", "model", "profile"}
    assert "hypotheses" not in _imports("profile") | _imports("export")
