"""``globloc calibrate``: learn a map's profile from the log that built it (`localizer.calibrate`).

Loaded when the parser is built; numpy and the search load only when the command runs.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from .errors import ConfigError

if TYPE_CHECKING:
    from .scans import LaserScan, ScanRead, ScanSource
    from .scans.odom import MapPoses


def log_map_poses(source: ScanSource, read: ScanRead, scans: Sequence[LaserScan], track: bool) -> MapPoses | None:
    """A bag log's map poses at its scans (``/tf`` map -> base, else ``/amcl_pose``), or ``None``.

    The CLI and the GUI's "Calibrate from a log" read a log's poses with it, then check it
    with `localizer.calibrate_poses.check_posable` before any work. ``track``: the log's own poses are not wanted.
    """
    from .scans import Format
    from .scans.bag import read_map_poses

    bag = read.format in (Format.BAG1, Format.DB3, Format.MCAP, Format.BAG_DIR)
    return read_map_poses(source, [s.stamp for s in scans]) if bag and not track else None


def add_calibrate_parser(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """The ``calibrate`` subcommand's flags."""
    from .cli import _add_model_args, add_limit_args

    cal = sub.add_parser("calibrate", help="learn a map's own yardstick for the verdicts from the log that built it "
                                           "(scans with the poses SLAM gave them)")
    cal.add_argument("--map", type=Path, required=True, help="map_server YAML")
    cal.add_argument("--log", type=Path, required=True,
                     help="the mapping log: a CARMEN log (its corrected poses), a bag with /tf map -> base_link "
                          "or /amcl_pose, or one with odometry only (the poses are then tracked on the map)")
    cal.add_argument("--track", action="store_true",
                     help="ignore the poses the log has and track them on the map from its odometry")
    cal.add_argument("--topic", default=None, help="LaserScan topic, for a bag")
    cal.add_argument("--out", type=Path, default=None, metavar="PROFILE.yaml",
                     help="also write the profile as YAML here, to commit with the map")
    cal.add_argument("--force", action="store_true",
                     help="let --out / --beside replace an existing file that globloc did not write (never an input)")
    cal.add_argument("--beside", action="store_true",
                     help="write the profile beside the map as MAP.globloc-profile.yaml (found by itself)")
    cal.add_argument("--scans", type=int, default=None, metavar="N",
                     help="scans measured at their logged poses, spread over the log (200)")
    cal.add_argument("--global-scans", type=int, default=None, metavar="N",
                     help="of those, scans localized globally for the probability temper (30)")
    cal.add_argument("--json", action="store_true", help="print the profile as one JSON object")
    cal.add_argument("--no-cache", action="store_true", help="do not keep the profile in the prepared-map cache")
    _add_model_args(cal)
    add_limit_args(cal)


def cmd_calibrate(args: argparse.Namespace) -> int:
    """``globloc calibrate``."""
    from .api import calibrate_posed
    from .cache import MapCache
    from .calibrate import DEFAULT_GLOBAL, DEFAULT_SCANS
    from .calibrate_io import beside, save_to_cache, write_profile
    from .calibrate_poses import CARMEN, LOGGED
    from .cli import _OUT, _settings, apply_limit_args, input_files
    from .cli_output import _warn
    from .fileio import Guard, check_target, is_profile_yaml
    from .hypotheses import json_safe
    from .maps import load_map
    from .prepared import prepare
    from .scans import Format, read_scans

    apply_limit_args(args)
    n_scans = DEFAULT_SCANS if args.scans is None else args.scans
    n_global = DEFAULT_GLOBAL if args.global_scans is None else args.global_scans
    if not 10 <= n_scans <= 5000 or not 0 <= n_global <= n_scans:
        raise ConfigError(f"--scans must be 10..5000 and --global-scans 0..--scans, got {n_scans} and {n_global}")
    settings = _settings(args)
    targets = [t for t in (args.out, beside(args.map) if args.beside else None) if t is not None]
    guard = Guard(is_profile_yaml, "profile", [*input_files(args.map, None), ("--log", args.log)], args.force)
    for target in targets:
        check_target(target, guard=guard)  # fail before the work, not after
    grid = load_map(args.map)
    read = read_scans(args.log, topic=args.topic)
    for warning in read.warnings:
        _warn(warning)
    scans = list(read)
    map_poses = log_map_poses(args.log, read, scans, args.track)
    cache = None if args.no_cache else MapCache.default(quiet=True)
    prepared = prepare(grid, cache=cache)
    profile, posed = calibrate_posed(prepared, scans, settings, source=args.log.name, map_poses=map_poses,
                                     track=args.track, n_scans=n_scans, n_global=n_global,
                                     logged=CARMEN if read.format is Format.CARMEN else LOGGED)
    kept = []
    if cache is not None and save_to_cache(cache, prepared, profile):
        kept.append(f"the cache ({cache.folder(prepared.key)})")
    for target in targets:
        write_profile(target, profile, guard)
        kept.append(str(target))
    if args.json:
        _OUT.print(json.dumps(json_safe({**profile.to_dict(), "kept": kept, "poses": posed.to_dict()}),
                              allow_nan=False))
    else:
        _OUT.print(posed.note())
        _OUT.print(profile.summary())
        _OUT.print(f"kept in: {', '.join(kept) or 'nowhere (--no-cache and no --out)'}")
        if not args.beside:
            _OUT.print(f"to commit it with the map: globloc calibrate ... --beside (writes {beside(args.map)})")
    _OUT.flush()
    if cache is not None and cache.problem():  # after the work, as localize says it
        _warn(f"prepared-map cache: {cache.problem()}")
    if not kept:
        _warn("the profile was kept nowhere; localize will not find it")
    return 0
