"""The ``globloc`` command: ``localize`` and ``bench`` (``serve`` comes from ``app.cli``).

Every failure a user can cause (`LocalizerError`, a bad argument) prints one line on
stderr, ``globloc: error: <file>: <problem>``, with control characters escaped and the
length capped (`localizer.errors.format_error`), and exits with 2; nothing else is
printed before it. A reader that goes away (``globloc ... --json | head -c 1``) ends the
output quietly; the rest of the run (``--out``) still happens. The ``--max-*`` flags set
the limits of `localizer.limits`.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import sys
import warnings
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, TextIO

from . import limits
from .cli_args import _add_model_args as _add_model_args  # (re-exported: bench_cli and app.cli use them)
from .cli_args import _lidar_pose
from .cli_args import _settings as _settings
from .cli_args import add_limit_args as add_limit_args
from .cli_args import apply_limit_args as apply_limit_args
from .cli_output import _OUT as _OUT
from .cli_output import _err, _print_human, _warn
from .errors import ConfigError, LocalizerError, OutputError, format_error, one_line

if TYPE_CHECKING:  # the rest loads when a command runs, so that a bad flag answers at once
    from .cache import MapCache
    from .fileio import Guard
    from .hypotheses import Hypotheses
    from .maps import OccupancyMap
    from .prepared import PreparedMap
    from .settings import Settings

#: ``(add_parser(subparsers), handler(args) -> exit code)`` of a command added from outside.
ExtraCommand = tuple[Callable[[argparse._SubParsersAction], None], Callable[[argparse.Namespace], int]]  # type: ignore[type-arg]


class _Parser(argparse.ArgumentParser):
    """argparse that exits with 2 and one line, as every other user error does."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"globloc: error: {one_line(message)}\n")


def build_parser(extra_commands: Mapping[str, ExtraCommand] | None = None) -> argparse.ArgumentParser:
    """The argument parser of every subcommand, plus ``extra_commands`` (the GUI's ``serve``)."""
    extra_commands = extra_commands or {}
    parser = _Parser(prog="globloc", description="Global localization of a 2D-lidar robot in a ROS map.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    loc = sub.add_parser("localize", help="find the robot's pose in a map from laser scans")
    loc.add_argument("--map", type=Path, default=None, help="map_server YAML (required unless --ros)")
    loc.add_argument("--scan", type=Path, action="append", help="scan file (repeat; required unless --ros)")
    loc.add_argument("--topic", default=None, help="LaserScan topic in a bag (default: the only one)")
    loc.add_argument("--lidar-pose", nargs=3, metavar=("X", "Y", "YAW"),
                     help="base→lidar static transform [m, m, rad; or say the yaw in deg: 90deg] "
                          "(default: the scan file's, else 0 0 0)")
    loc.add_argument("--span", type=int, nargs=2, metavar=("FIRST", "LAST"),
                     help="use scans FIRST..LAST (1-based, inclusive, over all --scan files): a drive when "
                          "their odometry shows motion")
    loc.add_argument("--last-seconds", type=float, default=None, metavar="S",
                     help="use the scans of the last S seconds [s] (of the span)")
    loc.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    loc.add_argument("--out", type=Path, metavar="FILE",
                     help="write the best pose as PoseWithCovarianceStamped YAML (a regular file only: a "
                          "symlink is written through, a missing folder is created; never an input, and an "
                          "existing file only when globloc wrote it or it is empty, unless --force)")
    loc.add_argument("--force", action="store_true",
                     help="let --out replace an existing file that globloc did not write (never an input)")
    loc.add_argument("--no-cache", action="store_true",
                     help="neither read nor write the prepared-map cache (see globloc prepare)")
    _add_model_args(loc)
    add_limit_args(loc)
    from .ros.cli import add_cloud_args, add_ros_args

    add_cloud_args(loc)
    add_ros_args(loc, headless=True)

    prep = sub.add_parser("prepare", help="build a map's distance field and search pyramids into the cache, "
                                          "so that later calls on it start fast (a robot's start-up script)")
    prep.add_argument("map", type=Path, help="map_server YAML")
    add_limit_args(prep)

    from .bench_cli import add_bench_parser

    add_bench_parser(sub)
    from .calibrate_cli import add_calibrate_parser

    add_calibrate_parser(sub)
    from .watch_cli import add_watch_parser

    add_watch_parser(sub)
    from .worker import add_worker_parser

    add_worker_parser(sub)

    for add_parser, _ in extra_commands.values():
        add_parser(sub)
    return parser


def _prepared_for(grid: OccupancyMap, settings: Settings) -> OccupancyMap | PreparedMap:
    """The map to search, checked against the ``search_poses`` limit for ``--method grid``.

    A cheap upper bound on the coarse poses (free cells, or blocks of the grid, times the
    headings) usually suffices; only above the limit are the positions counted exactly,
    on the prepared map (which the search then reuses).
    """
    if settings.search.method != "grid":
        return grid
    import numpy as np

    from .prepared import prepare
    from .search.config import check_grid_poses
    from .search.grid import candidate_positions

    g = settings.grid
    rows, cols = grid.shape
    blocks = (math.ceil(cols * grid.resolution / g.xy_step) + 1) * (math.ceil(rows * grid.resolution / g.xy_step) + 1)
    if min(int(np.count_nonzero(grid.free)), blocks) * g.n_headings <= limits.active().search_poses:
        return grid
    prepared = prepare(grid)
    positions = candidate_positions(prepared.frame, g.xy_step, prepared.allowed(settings.search.region))
    check_grid_poses(len(positions), g.n_headings, g)
    return prepared


def input_files(map_path: Path | None, scans: Sequence[Path] | None) -> list[tuple[str, Path]]:
    """``(flag, path)`` of a command's input files: the map YAML, its image, and the scans.

    For `localizer.fileio.Guard`: an output never replaces one of them. The image is named
    as the map YAML names it; a YAML that does not parse adds nothing (loading it fails).
    """
    from .fileio import read_limited
    from .maps import parse_map_yaml

    found = [("--scan", Path(p)) for p in scans or ()]
    if map_path is None:
        return found
    found.append(("--map", Path(map_path)))
    with contextlib.suppress(LocalizerError, UnicodeDecodeError):
        fields = parse_map_yaml(read_limited(Path(map_path), "map YAML", "record_bytes", ConfigError).decode(),
                                str(map_path))
        image = Path(fields["image"])
        found.append(("--map's image", image if image.is_absolute() else Path(map_path).parent / image))
    return found


def pose_guard(map_path: Path | None, scans: Sequence[Path] | None, force: bool) -> Guard:
    """What ``--out`` may replace: a pose file of globloc's, not an input (`localizer.fileio.Guard`)."""
    from .fileio import Guard, is_pose_yaml

    return Guard(is_pose_yaml, "pose file", input_files(map_path, scans), force)


def _doubt(hyps: Hypotheses) -> str:
    """Why the tool doubts its best pose, in a few words, or ``""`` when it does not."""
    doubts = [*(["not consistent with this map"] if hyps.consistency_reasons else []),
              *(["ambiguous"] if hyps.ambiguity_reasons else [])]
    return " and ".join(doubts)


def _cmd_localize(args: argparse.Namespace) -> int:
    from .api import localize
    from .export import candidate_pose_yaml, write_pose_yaml
    from .fileio import check_target
    from .maps import load_map
    from .scans import read_scans

    apply_limit_args(args)
    settings = _settings(args)
    lidar = _lidar_pose(args.lidar_pose) if args.lidar_pose else None
    guard = pose_guard(args.map, args.scan, args.force) if args.out else None
    target = check_target(args.out, guard=guard) if args.out else None  # fail before the search, not after
    from .ros.cli import cloud_config, finish_ros, ros_inputs

    link = None
    if args.ros:
        link, grid, scans = ros_inputs(args, load_map)
    elif args.map is None or not args.scan:
        raise ConfigError("localize needs --map and --scan (or --ros, for a live robot)")
    else:
        grid, scans = load_map(args.map), []
    for path in args.scan if not args.ros else []:
        read = read_scans(path, topic=args.topic, cloud=cloud_config(args))
        for warning in read.warnings:
            _warn(warning)
        scans += list(read)
    first_number = 1  # the file's number of the first scan used, as the GUI and --span number them
    if args.span or args.last_seconds is not None:
        from .drive import select_span

        first, last = args.span or (None, None)
        n_read = len(scans)
        scans = select_span(scans, first, last, args.last_seconds)
        first_number = (n_read if last is None else last) - len(scans) + 1
    cache = None if args.no_cache else _quiet_cache()
    hyps = localize(_prepared_for(grid, settings), scans, settings, T_base_lidar=lidar, cache=cache)
    if args.json:
        _OUT.print(json.dumps(hyps.to_dict(), allow_nan=False))
    else:
        _print_human(hyps, settings.hypotheses, first_number)
    if args.out:
        text = candidate_pose_yaml(hyps.best, f"not writing {args.out}: candidate #1", grid.frame_id)
        check_target(args.out, guard=guard)  # again: a file may have appeared there during the search
        write_pose_yaml(args.out, text)
        if target is not None and target.missing_folder is not None:
            _err(f"globloc: note: created folder {one_line(str(target.missing_folder))}")
        if not args.json:
            doubt = _doubt(hyps)
            warning = f"WARNING: the tool doubts this pose ({doubt}), check it before you " if doubt else ""
            _OUT.print(f"wrote {args.out}; {warning}publish it with:")
            msg_type = "geometry_msgs/msg/PoseWithCovarianceStamped"
            _OUT.print(f'  ros2 topic pub --once /initialpose {msg_type} "$(cat {args.out})"')
    if link is not None:
        finish_ros(link, hyps, grid, args.publish)
    _OUT.flush()
    if cache is not None and cache.problem():  # after the work, so that it never comes before an error
        _warn(f"prepared-map cache: {cache.problem()}")
    return 0


def _quiet_cache() -> MapCache | None:
    """The user's cache (`MapCache.default`), logging nothing: the command says what went wrong, once."""
    from .cache import MapCache

    return MapCache.default(quiet=True)


def _cmd_prepare(args: argparse.Namespace) -> int:
    import time

    from .maps import load_map
    from .prepared import prepare
    from .search.bnb import tree_depth
    from .search.config import BnbConfig

    apply_limit_args(args)
    cache = _quiet_cache()
    if cache is None:
        why = "GLOBLOC_NO_CACHE is set" if os.environ.get("GLOBLOC_NO_CACHE") else "no home nor GLOBLOC_CACHE_DIR"
        raise ConfigError(f"the cache is turned off ({why}): nothing to prepare")
    start = time.perf_counter()
    prepared = prepare(load_map(args.map), cache=cache)
    depth = tree_depth(prepared, BnbConfig())
    prepared.pyramid(depth)
    prepared.free_pyramid(None, depth)
    stored = ("field", f"pyramid-{depth}", f"free-all-{depth}")
    missing = [item for item in stored if cache.load(prepared.key, item) is None]
    if missing:
        raise OutputError(f"{cache.folder(prepared.key)}: could not keep {', '.join(missing)} in the cache "
                          f"({cache.problem() or 'is the folder writable?'}; GLOBLOC_CACHE_DIR sets another)")
    _OUT.print(f"prepared {args.map} in {time.perf_counter() - start:.2f} s: {cache.folder(prepared.key)}")
    _OUT.flush()
    return 0


def _cmd_bench(args: argparse.Namespace) -> int:
    from .bench_cli import cmd_bench

    return cmd_bench(args)


def _cmd_calibrate(args: argparse.Namespace) -> int:
    from .calibrate_cli import cmd_calibrate

    return cmd_calibrate(args)


def _cmd_watch(args: argparse.Namespace) -> int:
    from .watch_cli import cmd_watch

    return cmd_watch(args)


def _cmd_worker(args: argparse.Namespace) -> int:
    from .worker import cmd_worker

    return cmd_worker(args, main)


def main(argv: Sequence[str] | None = None, extra_commands: Mapping[str, ExtraCommand] | None = None) -> int:
    """Run ``globloc``; ``extra_commands`` maps a name to ``(add_parser, handler)``.

    The library knows nothing of the GUI: ``app.cli`` adds ``serve`` this way.
    """
    extra_commands = extra_commands or {}
    args = build_parser(extra_commands).parse_args(argv)
    handlers: dict[str, Callable[[argparse.Namespace], int]] = {
        "localize": _cmd_localize,
        "bench": _cmd_bench,
        "prepare": _cmd_prepare,
        "calibrate": _cmd_calibrate,
        "watch": _cmd_watch,
        "worker": _cmd_worker,
        **{name: handler for name, (_, handler) in extra_commands.items()},
    }
    previous = limits.active()
    _OUT.gone = False
    with _one_line_warnings():
        try:
            return handlers[args.command](args)
        except LocalizerError as err:
            _OUT.settle()
            _err(f"globloc: error: {format_error(err)}")
            return 2
        except BrokenPipeError:
            _OUT.close()
            return 0
        except KeyboardInterrupt:
            return 130
        except MemoryError:
            _err("globloc: error: out of memory (lower a --max-* limit, or free memory)")
            return 2
        except Exception as err:
            if os.environ.get("GLOBLOC_DEBUG"):
                raise
            _OUT.settle()
            _err(f"globloc: error: {format_error(err)}; please report it (GLOBLOC_DEBUG=1 shows the traceback)")
            return 1
        finally:
            limits.configure(previous)


@contextlib.contextmanager
def _one_line_warnings() -> Iterator[None]:
    """Show Python warnings (from numpy, rosbags, ...) as one escaped line each."""

    def show(message: Warning | str, category: type[Warning], filename: str, lineno: int,
             file: TextIO | None = None, line: str | None = None) -> None:
        _warn(f"{category.__name__}: {message}")

    saved: Any = warnings.showwarning
    warnings.showwarning = show
    try:
        yield
    finally:
        warnings.showwarning = saved


if __name__ == "__main__":
    sys.exit(main())
