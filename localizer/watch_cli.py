"""``globloc watch``: replay a log through the lost-robot watchdog (`localizer.watch`).

The stack's pose is the log's own: a CARMEN log's corrected pose fields, or a bag's
``/tf`` map → base (else ``/amcl_pose``), read as ``globloc calibrate`` reads them
(`localizer.calibrate_cli.log_map_poses`). ``globloc watch --ros`` watches a live robot
instead (`localizer.ros.watch.WatchLink`: ``/scan``, ``/odom`` and ``/amcl_pose``) and
prints the same timeline; it publishes on ``/initialpose`` only with ``--auto-recover``.
Loaded when the parser is built; numpy, rclpy and the search load only when the command runs.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from .errors import ConfigError, LocalizerError

if TYPE_CHECKING:
    from .geometry import Pose
    from .prepared import PreparedMap
    from .profile import MapProfile
    from .scans import LaserScan, ScanRead
    from .settings import Settings
    from .watch import Watchdog, WatchStep


def add_watch_parser(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """The ``watch`` subcommand's flags."""
    from .cli import _add_model_args, add_limit_args
    from .ros.cli import add_ros_args

    w = sub.add_parser("watch", help="replay a log (or watch a live robot, --ros) through the lost-robot watchdog: "
                                     "does the navigation stack's pose fit the map, and where is the robot when it "
                                     "does not")
    w.add_argument("--map", type=Path, required=True, help="map_server YAML (calibrated: globloc calibrate)")
    w.add_argument("--log", type=Path, default=None,
                   help="a CARMEN log (the stack's pose: its corrected poses) or a bag (/tf map -> base or "
                        "/amcl_pose); required unless --ros")
    w.add_argument("--topic", default=None, help="LaserScan topic, for a bag")
    w.add_argument("--calibrate-from", type=Path, default=None, metavar="LOG",
                   help="calibrate an uncalibrated map from this mapping log first (kept in the cache)")
    w.add_argument("--rate", type=float, default=None, metavar="HZ", help="most scans scored per second (3)")
    w.add_argument("--json", type=Path, default=None, metavar="FILE", help="write every step to FILE as JSON")
    w.add_argument("--force", action="store_true", help="let --json replace a file that globloc did not write")
    w.add_argument("--no-cache", action="store_true", help="neither read nor write the prepared-map cache")
    _add_model_args(w)
    add_limit_args(w)
    add_ros_args(w, headless=False)
    g = w.add_argument_group("watching a live robot (with --ros)")
    g.add_argument("--amcl-topic", default="/amcl_pose",
                   help="the stack's pose, geometry_msgs/PoseWithCovarianceStamped (/amcl_pose)")
    g.add_argument("--auto-recover", action="store_true",
                   help="publish a trusted proposal on /initialpose, at most once per hold-off (never without "
                        "this flag)")
    g.add_argument("--duration", type=float, default=None, metavar="S",
                   help="stop after S seconds and print the summary (default: until Ctrl-C)")


def _stack_poses(args: argparse.Namespace, read: ScanRead, scans: Sequence[LaserScan]) -> tuple[list[Pose | None], str]:
    """The stack's pose at each scan, and where it comes from."""
    from .calibrate_cli import log_map_poses
    from .scans import Format

    if read.format is Format.CARMEN:
        return [s.reference_pose for s in scans], "the CARMEN log's corrected poses"
    found = log_map_poses(args.log, read, scans, False)
    if found is None:
        raise LocalizerError(f"{args.log}: no stack pose to watch: a bag needs /tf map -> base or /amcl_pose "
                             "(a CARMEN log its corrected pose fields)")
    return list(found.poses), found.source


def _watched(args: argparse.Namespace, settings: Settings) -> tuple[PreparedMap, MapProfile]:
    """The map and its profile (calibrated first with ``--calibrate-from``); `ConfigError` when uncalibrated."""
    from .api import calibrate
    from .cache import MapCache
    from .calibrate_io import find_profile
    from .cli import _OUT
    from .maps import load_map
    from .prepared import prepare
    from .scans import read_scans

    grid = load_map(args.map)
    cache = None if args.no_cache else MapCache.default(quiet=True)
    prepared = prepare(grid, cache=cache)
    profile = find_profile(prepared, cache).profile
    if profile is None and args.calibrate_from is not None:
        from .calibrate_cli import log_map_poses

        mapping_read = read_scans(args.calibrate_from)
        mapping = list(mapping_read)
        profile = calibrate(prepared, mapping, settings, source=args.calibrate_from.name, cache=cache,
                            map_poses=log_map_poses(args.calibrate_from, mapping_read, mapping, False))
        _OUT.print(f"calibrated {args.map} from {args.calibrate_from}")
    if profile is None:
        raise ConfigError(f"{args.map}: the map is not calibrated, so the watchdog has no yardstick for its fit: run "
                          f"globloc calibrate --map {args.map} --log MAPPING_LOG --beside (or add --calibrate-from "
                          "MAPPING_LOG)")
    return prepared, profile


def cmd_watch(args: argparse.Namespace) -> int:
    """``globloc watch --map MAP --log FILE`` (a replay) or ``--ros`` (a live robot)."""
    import json
    import sys

    from .cli import _OUT, _settings, apply_limit_args, input_files
    from .cli_output import _warn
    from .fileio import Guard, atomic_write, check_target, is_bench_json
    from .hypotheses import json_safe
    from .scans import read_scans
    from .watch import WatchConfig, Watchdog, replay_clock, times_lost

    apply_limit_args(args)
    if args.rate is not None and not (math.isfinite(args.rate) and 0.0 < args.rate <= 100.0):
        raise ConfigError(f"--rate must be in (0, 100] Hz, got {args.rate}")
    if (args.log is None) == (not args.ros):
        raise ConfigError("watch needs --log FILE (a replay) or --ros (a live robot): give one")
    if not args.ros:
        for flag, given in (("--auto-recover", args.auto_recover), ("--duration", args.duration is not None)):
            if given:
                raise ConfigError(f"{flag} is for a live robot: add --ros (a replay never publishes)")
    elif args.json is not None:
        raise ConfigError("--json is for a replay (--log); a live watch publishes its state on /globloc/watch and "
                          "/diagnostics")
    if args.duration is not None and not (math.isfinite(args.duration) and 0.0 < args.duration <= 1e7):
        raise ConfigError(f"--duration must be in (0, 1e7] s, got {args.duration}")
    config = WatchConfig() if args.rate is None else WatchConfig(rate_hz=args.rate)
    settings = _settings(args)
    if args.ros:
        from .ros.node import require_rclpy
        from .ros.watch_cli import watch_live

        require_rclpy()  # the one line naming the install, before any calibrating
        prepared, profile = _watched(args, settings)
        return watch_live(args, Watchdog(prepared, profile, config, settings))
    guard = Guard(is_bench_json, "watch JSON", [*input_files(args.map, None), ("--log", args.log)], args.force)
    if args.json is not None:
        check_target(args.json, guard=guard)  # fail before the work, not after
    read = read_scans(args.log, topic=args.topic)
    for warning in read.warnings:
        _warn(warning)
    scans = list(read)
    if not scans:
        raise LocalizerError(f"{args.log}: no scans to watch")
    poses, where = _stack_poses(args, read, scans)
    prepared, profile = _watched(args, settings)
    dog = Watchdog(prepared, profile, config, settings)
    lim = dog.limits
    _OUT.print(f"watching {len(scans)} scans of {args.log.name}; the stack's pose: {where}")
    _OUT.print(thresholds_line(dog))
    stamps, clock = replay_clock(scans)
    steps = []
    state = "tracking"
    for scan, pose, t in zip(scans, poses, stamps, strict=True):
        if pose is None:
            continue
        step = dog.step(scan, pose, scan.odom_pose, float(t))
        steps.append(step)
        if step.state != state or step.proposal is not None:
            line = timeline_line(float(t), step)
            if step.proposal is not None:
                line += "\n" + proposal_line(step.proposal.pose, step.proposal.reason)
            _OUT.print(line)
            state = step.state
    if not steps:
        raise LocalizerError(f"{args.log}: no scan has a stack pose to watch ({where})")
    lost = times_lost(steps)
    _OUT.print(f"{len(steps)} scans ({sum(s.scored for s in steps)} scored, clock: {clock}): turned lost {lost} "
               f"times, {sum(s.proposal is not None for s in steps)} proposals; last state {steps[-1].state}")
    if args.json is not None:
        doc = {"command": sys.argv, "map": str(args.map), "log": str(args.log), "stack_pose": where, "clock": clock,
               "thresholds": lim.to_dict(), "steps": [s.to_dict() for s in steps]}
        atomic_write(args.json, json.dumps(json_safe(doc), allow_nan=False).encode(), guard=guard)
    _OUT.flush()
    return 0


def thresholds_line(dog: Watchdog) -> str:
    """The CUSUM's limits and the false-alarm rate they promise, as the timeline's header says them."""
    lim = dog.limits
    return f"CUSUM k {lim.drift:.2f}, h {lim.threshold:.2f} spreads: {lim.promise()}, by the map's own scans"


def timeline_line(t: float, step: WatchStep) -> str:
    """One line of the timeline: the time, the state and its reason."""
    return f"{t:9.2f} s  {step.state:9s} {step.reason}"


def proposal_line(pose: Pose, reason: str) -> str:
    """The timeline's line under a proposal."""
    return f"{'':13s}proposal: x {pose[0]:.3f} y {pose[1]:.3f} yaw {math.degrees(pose[2]):.1f}° ({reason})"
