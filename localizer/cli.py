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
from ._validate import check_lidar_pose
from .choices import CALIBRATIONS, LOSSES, METHODS
from .errors import ConfigError, LocalizerError, OutputError, format_error, one_line

if TYPE_CHECKING:  # the rest loads when a command runs, so that a bad flag answers at once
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


def _count(text: str) -> int:
    """A limit's value: a positive integer (``_`` allowed, as in ``20_000_000``)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def add_limit_args(p: argparse.ArgumentParser) -> None:
    """The ``--max-*`` flags, one per limit of `localizer.limits` (``serve`` adds them too)."""
    g = p.add_argument_group("limits (see localizer/limits.py)")
    for name in limits.NAMES:
        g.add_argument(limits.flag(name), dest=f"limit_{name}", type=_count, default=None, metavar="N",
                       help=f"({getattr(limits.DEFAULTS, name)})")


def apply_limit_args(args: argparse.Namespace) -> None:
    """Put the ``--max-*`` flags of ``args`` in force (`localizer.limits.configure`)."""
    changes = {name: getattr(args, f"limit_{name}", None) for name in limits.NAMES}
    limits.configure(**{k: v for k, v in changes.items() if v is not None})


def _add_model_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("observation model")
    g.add_argument("--sigma-r", type=float, default=None, help="range noise [m] (0.03)")
    g.add_argument("--sigma-theta", type=float, default=None, help="beam angle noise [rad] (0.005)")
    g.add_argument("--sigma-map", type=float, default=None, help="map uncertainty [m] (0.05)")
    g.add_argument("--loss", choices=tuple(LOSSES), default=None)
    s = p.add_argument_group("search")
    s.add_argument("--method", choices=METHODS, default=None,
                   help="search method: bnb (exact branch and bound, default) or grid (coarse grid + refinement)")
    s.add_argument("--region", type=float, nargs=4, metavar=("XMIN", "YMIN", "XMAX", "YMAX"))
    s.add_argument("--top-k", type=int, default=None, help="hypotheses to return (5)")
    s.add_argument("--levels", type=int, default=None, help="refinement levels (5)")
    s.add_argument("--xy-step", type=float, default=None, help="coarse grid step [m] (0.25)")
    s.add_argument("--yaw-step", type=float, default=None, help="coarse heading step [deg] (4)")
    v = p.add_argument_group("ranking and verdicts")
    v.add_argument("--rank-pool", type=int, default=None,
                   help="distinct poses the ray model re-ranks (16); 0: J alone ranks")
    v.add_argument("--calibration", choices=CALIBRATIONS, default=None,
                   help="covariance: cells (kappa H^-1, default), neff, or none (H^-1)")
    v.add_argument("--no-stack-check", action="store_true",
                   help="stack several scans without checking that the robot stood still")
    v.add_argument("--stationary", action="store_true",
                   help="stack the scans as taken standing still even when their odometry shows a drive")


def _settings(args: argparse.Namespace) -> Settings:
    """The `Settings` of the model and search flags (unset flags keep the defaults)."""
    from .settings import Settings

    options = {
        "sigma_r": args.sigma_r,
        "sigma_theta": args.sigma_theta,
        "sigma_map": args.sigma_map,
        "loss": args.loss,
        "method": args.method,
        "region": tuple(args.region) if args.region else None,
        "top_k": args.top_k,
        "levels": args.levels,
        "xy_step": args.xy_step,
        "yaw_step": math.radians(args.yaw_step) if args.yaw_step is not None else None,
        "rank_pool": args.rank_pool,
        "calibration": args.calibration,
        "stack_enabled": False if args.no_stack_check else None,
        "drive_stationary": True if args.stationary else None,
    }
    return Settings.from_options(**{k: v for k, v in options.items() if v is not None})


def build_parser(extra_commands: Mapping[str, ExtraCommand] | None = None) -> argparse.ArgumentParser:
    """The argument parser of every subcommand, plus ``extra_commands`` (the GUI's ``serve``)."""
    extra_commands = extra_commands or {}
    parser = _Parser(prog="globloc", description="Global localization of a 2D-lidar robot in a ROS map.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    loc = sub.add_parser("localize", help="find the robot's pose in a map from laser scans")
    loc.add_argument("--map", type=Path, default=None, help="map_server YAML (required unless --ros)")
    loc.add_argument("--scan", type=Path, action="append", help="scan file (repeat; required unless --ros)")
    loc.add_argument("--topic", default=None, help="LaserScan topic in a bag")
    loc.add_argument("--lidar-pose", type=float, nargs=3, metavar=("X", "Y", "YAW"),
                     help="base→lidar static transform [m, m, rad]")
    loc.add_argument("--span", type=int, nargs=2, metavar=("FIRST", "LAST"),
                     help="use scans FIRST..LAST (1-based, inclusive, over all --scan files): a drive when "
                          "their odometry shows motion")
    loc.add_argument("--last-seconds", type=float, default=None, metavar="S",
                     help="use the scans of the last S seconds (of the span)")
    loc.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    loc.add_argument("--out", type=Path,
                     help="write the best pose as PoseWithCovarianceStamped YAML (a regular file only: a "
                          "symlink is written through, a missing folder is created)")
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

    for add_parser, _ in extra_commands.values():
        add_parser(sub)
    return parser


class _Stdout:
    """Lines for stdout, dropped quietly once its reader has gone (a closed pipe)."""

    gone = False

    def print(self, text: str) -> None:
        if self.gone:
            return
        try:
            print(text)
        except BrokenPipeError:
            self.close()

    def flush(self) -> None:
        if not self.gone:
            try:
                sys.stdout.flush()
            except BrokenPipeError:
                self.close()

    def close(self) -> None:
        """Point fd 1 at /dev/null, so that no later flush (the interpreter's at exit) fails."""
        self.gone = True
        with contextlib.suppress(OSError, ValueError, AttributeError):
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
            os.close(devnull)


_OUT = _Stdout()


def _warn(text: str) -> None:
    print(f"globloc: warning: {one_line(text)}", file=sys.stderr)


def _print_human(hyps: Hypotheses) -> None:
    out = _OUT.print
    out(f"{'#':>2} {'x':>9} {'y':>9} {'yaw°':>7} {'σx':>7} {'σy':>7} {'σyaw°':>6} {'prob':>6} {'inl':>5}")
    for k, c in enumerate(hyps.candidates, 1):
        sig = c.sigmas
        sx, sy, st = (f"{sig[0]:.3f}", f"{sig[1]:.3f}", f"{math.degrees(sig[2]):.2f}") if sig else ("-",) * 3
        out(
            f"{k:>2} {c.pose[0]:9.3f} {c.pose[1]:9.3f} {math.degrees(c.pose[2]):7.2f} "
            f"{sx:>7} {sy:>7} {st:>6} {c.probability:6.3f} {c.inlier_fraction:5.2f}"
        )
    for reason in hyps.ambiguity_reasons:
        out(f"AMBIGUOUS ({reason.code}): {reason.text}")
    for reason in hyps.consistency_reasons:
        out(f"NOT CONSISTENT WITH THIS MAP ({reason.code}): {reason.text}")
    if hyps.moved and hyps.stack is not None:
        out(f"MOVED: {hyps.stack.note}")
    if hyps.motion is not None:
        out(f"drive: {hyps.motion.note}; the poses are the last scan's")
    if hyps.trusted:
        out("verdict: trusted (one clear pose that explains the scan)")
    if hyps.calibration is not None:
        out(hyps.calibration.line())
    t = hyps.timing
    out(f"time: total {t['total_s']:.3f} s (EDT {t['edt_s']:.3f}, search {t['search_s']:.3f}, "
        f"covariance {t['covariance_s']:.3f})")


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


def _cmd_localize(args: argparse.Namespace) -> int:
    from .api import localize
    from .export import candidate_pose_yaml, write_pose_yaml
    from .fileio import check_target
    from .maps import load_map
    from .scans import read_scans

    apply_limit_args(args)
    settings = _settings(args)
    lidar = check_lidar_pose("--lidar-pose", args.lidar_pose) if args.lidar_pose else None
    target = check_target(args.out) if args.out else None  # fail before the search, not after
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
    if args.span or args.last_seconds is not None:
        from .drive import select_span

        first, last = args.span or (None, None)
        scans = select_span(scans, first, last, args.last_seconds)
    from .cache import MapCache

    hyps = localize(_prepared_for(grid, settings), scans, settings, T_base_lidar=lidar,
                    cache=None if args.no_cache else MapCache.default())
    if args.json:
        _OUT.print(json.dumps(hyps.to_dict(), allow_nan=False))
    else:
        _print_human(hyps)
    if args.out:
        text = candidate_pose_yaml(hyps.best, f"not writing {args.out}: candidate #1", grid.frame_id)
        write_pose_yaml(args.out, text)
        if target is not None and target.missing_folder is not None:
            print(f"globloc: note: created folder {one_line(str(target.missing_folder))}", file=sys.stderr)
        if not args.json:
            _OUT.print(f"wrote {args.out}; publish it with:")
            msg_type = "geometry_msgs/msg/PoseWithCovarianceStamped"
            _OUT.print(f'  ros2 topic pub --once /initialpose {msg_type} "$(cat {args.out})"')
    if link is not None:
        finish_ros(link, hyps, grid, args.publish)
    _OUT.flush()
    return 0


def _cmd_prepare(args: argparse.Namespace) -> int:
    import time

    from .cache import MapCache
    from .maps import load_map
    from .prepared import prepare
    from .search.bnb import tree_depth
    from .search.config import BnbConfig

    apply_limit_args(args)
    cache = MapCache.default()
    if cache is None:
        raise ConfigError("the cache is turned off (GLOBLOC_NO_CACHE is set): nothing to prepare")
    start = time.perf_counter()
    prepared = prepare(load_map(args.map), cache=cache)
    depth = tree_depth(prepared, BnbConfig())
    prepared.pyramid(depth)
    prepared.free_pyramid(None, depth)
    stored = ("field", f"pyramid-{depth}", f"free-all-{depth}")
    missing = [item for item in stored if cache.load(prepared.key, item) is None]
    if missing:
        raise OutputError(f"{cache.folder(prepared.key)}: could not keep {', '.join(missing)} in the cache "
                          "(is the folder writable? GLOBLOC_CACHE_DIR sets another)")
    _OUT.print(f"prepared {args.map} in {time.perf_counter() - start:.2f} s: {cache.folder(prepared.key)}")
    _OUT.flush()
    return 0


def _cmd_bench(args: argparse.Namespace) -> int:
    from .bench_cli import cmd_bench

    return cmd_bench(args)


def _cmd_calibrate(args: argparse.Namespace) -> int:
    from .calibrate_cli import cmd_calibrate

    return cmd_calibrate(args)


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
        **{name: handler for name, (_, handler) in extra_commands.items()},
    }
    previous = limits.active()
    _OUT.gone = False
    with _one_line_warnings():
        try:
            return handlers[args.command](args)
        except LocalizerError as err:
            print(f"globloc: error: {format_error(err)}", file=sys.stderr)
            return 2
        except BrokenPipeError:
            _OUT.close()
            return 0
        except KeyboardInterrupt:
            return 130
        except MemoryError:
            print("globloc: error: out of memory (lower a --max-* limit, or free memory)", file=sys.stderr)
            return 2
        except Exception as err:
            if os.environ.get("GLOBLOC_DEBUG"):
                raise
            print(f"globloc: error: {format_error(err)}; please report it (GLOBLOC_DEBUG=1 shows the traceback)",
                  file=sys.stderr)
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
