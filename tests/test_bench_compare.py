"""`globloc bench --against`: two checkouts, each in its own worker, on the same cases."""

from pathlib import Path

import pytest

from localizer.bench.compare import NEW_ROOT, SPLITS, run_compare
from localizer.errors import LocalizerError

from .test_bench import _write_flaser_log


def test_compare_against_itself_interleaves_and_tabulates(tmp_path, capsys):
    log = tmp_path / "room-corrected.log.gz"
    _write_flaser_log(log, n_scans=18)
    text, doc = run_compare(NEW_ROOT, [log], tmp_path / "out", n_cases=3, splits=("odd", "thirds"), threads=1)
    assert "| room (odd) | 3 |" in text and "| room (thirds) | 3 |" in text
    rows = {r["building"]: r for r in doc["rows"]}
    for row in rows.values():
        assert row["new_top1"] == row["old_top1"] >= 2  # the same code on the same cases
        assert row["median_ratio"] > 0 and row["new_p90_s"] >= row["new_median_s"]
    cases = doc["cases"]["room (odd)"]
    assert [c["pose"] for c in cases["new"]] == [c["pose"] for c in cases["old"]]
    assert all(c["stats"]["lookups"] > 0 for c in cases["new"])
    assert (tmp_path / "out" / "room-thirds.yaml").is_file()
    assert capsys.readouterr().out.count("case") == 6  # one line per case and split


def test_compare_refuses_what_is_not_a_checkout_or_a_split(tmp_path):
    with pytest.raises(LocalizerError, match="not a globloc checkout"):
        run_compare(tmp_path, [], tmp_path)
    with pytest.raises(LocalizerError, match="pick from"):
        run_compare(NEW_ROOT, [], tmp_path, splits=("halves",))
    assert set(SPLITS) == {"even", "odd", "thirds"}
    assert Path(NEW_ROOT, "localizer", "__init__.py").is_file()
