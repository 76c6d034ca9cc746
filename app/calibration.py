"""The map's calibration on the page: which profile the verdicts use, and a result re-judged by it.

Pure functions, no viser. `map_calibration` finds a map's profile as `localize` will
(beside its YAML, else in the cache); `rejudge` turns a result shown on the page into
the one a search with the new profile would have given (`localizer.calibrate.rescore`),
so the verdict's words change without a new search; `status_line` says in the Map folder
whether the map is calibrated, and how to calibrate it if not.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from localizer import Hypotheses, LocalizerError, PreparedMap, Settings
from localizer.calibrate import rescore
from localizer.calibrate_io import Calibration, find_profile
from localizer.errors import format_error

from . import guard

#: Where a profile learned on the page is kept (`localizer.api.calibrate` keeps it in the cache).
LEARNED = "learned here from the uploaded log"


def map_calibration(prepared: PreparedMap) -> Calibration:
    """The map's profile as `localize` will find it (beside its YAML, else in the cache).

    A malformed profile file beside the map is not used; the note says why, in one line.
    """
    try:
        return find_profile(prepared)
    except (LocalizerError, OSError) as err:  # never a page that cannot open over its map's profile
        note = format_error(err) if isinstance(err, LocalizerError) else guard.one_line(
            f"the profile beside the map cannot be read ({err.strerror or err})")
        return Calibration(None, note=note, map_path=prepared.grid.yaml_path)


def learned(prepared: PreparedMap, calibration: Calibration) -> Calibration:
    """A profile just learned on the page, saying where later searches will find it."""
    found = map_calibration(prepared)
    if found.profile == calibration.profile:
        return dataclasses.replace(found, where=f"{LEARNED}; kept in the {found.where}")
    if found.profile is not None:  # a profile beside the map wins for later searches
        return dataclasses.replace(calibration, where=f"{LEARNED}; later searches use the one {found.where} "
                                                      "until this one is saved beside the map")
    return dataclasses.replace(calibration, where=f"{LEARNED}; the cache did not keep it: it holds for this page")


def rejudge(hyps: Hypotheses, calibration: Calibration, settings: Settings | None = None) -> Hypotheses:
    """``hyps`` as a search with ``calibration``'s profile would have given them (`rescore`),
    said as the page says it.
    """
    return dataclasses.replace(rescore(hyps, calibration.profile, settings), calibration=calibration)


def status_line(calibration: Calibration) -> str:
    """The Map folder's line (markdown): calibrated from what and where, or how to calibrate."""
    p = calibration.profile
    if p is None:
        note = f" ({guard.md(calibration.note)})" if calibration.note else ""
        return (f"**Uncalibrated**{note}: verdicts use the global defaults. Calibrate it from the log that built "
                f"the map (below), or: `{guard.md(calibration.command)}`")
    where = calibration.where
    if where.startswith("beside the map: "):
        where = f"found beside the map ({Path(where.removeprefix('beside the map: ')).name})"
    elif where == "cache":
        where = "found in the cache"
    return (f"**Calibrated** from {guard.md(p.source)} ({p.n_used} of {p.n_log} scans fit at their logged poses), "
            f"{guard.md(where)}: verdicts compare a scan with this map's own scans.")
