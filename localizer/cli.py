"""The ``globloc`` command: ``localize`` and ``bench`` (``serve`` comes from ``app.cli``).

User errors (`LocalizerError`, bad arguments) print one line on stderr and exit with 2.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

from .errors import ConfigError, LocalizerError
from .hypotheses import Hypotheses
from .model import LOSSES
from .search.config import METHODS
from .settings import Settings

SHARED_LOGS = Path("../shared/data/logs")
DEFAULT_BENCH_LOGS = [
    SHARED_LOGS / "radish_gmapping_corrected" / f"{name}-corrected.log.gz"
    for name in ("intel", "aces", "csail", "freiburg-079")
]
SHARED_MAPS = Path("../shared/data/maps")
DEFAULT_SIM_MAPS = [
    SHARED_MAPS / "mit_building_31" / "building_31.yaml",
    SHARED_MAPS / "nav2_depot" / "depot.yaml",
]


#: ``(add_parser(subparsers), handler(args) -> exit code)`` of a command added from outside.
ExtraCommand = tuple[Callable[[argparse._SubParsersAction], None], Callable[[argparse.Namespace], int]]  # type: ignore[type-arg]


class _Parser(argparse.ArgumentParser):
    """argparse that exits with 2 and one line, as every other user error does."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"globloc: error: {message}\n")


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


def _settings(args: argparse.Namespace) -> Settings:
    """The `Settings` of the model and search flags (unset flags keep the defaults)."""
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
    }
    return Settings.from_options(**{k: v for k, v in options.items() if v is not None})


def build_parser(extra_commands: Mapping[str, ExtraCommand] | None = None) -> argparse.ArgumentParser:
    """The argument parser of every subcommand, plus ``extra_commands`` (the GUI's ``serve``)."""
    extra_commands = extra_commands or {}
    parser = _Parser(prog="globloc", description="Global localization of a 2D-lidar robot in a ROS map.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    loc = sub.add_parser("localize", help="find the robot's pose in a map from laser scans")
    loc.add_argument("--map", required=True, type=Path, help="map_server YAML")
    loc.add_argument("--scan", required=True, type=Path, action="append", help="scan file (repeat)")
    loc.add_argument("--topic", default=None, help="LaserScan topic in a bag")
    loc.add_argument("--lidar-pose", type=float, nargs=3, metavar=("X", "Y", "YAW"),
                     help="base→lidar static transform [m, m, rad]")
    loc.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    loc.add_argument("--out", type=Path, help="write the best pose as PoseWithCovarianceStamped YAML")
    _add_model_args(loc)

    bench = sub.add_parser("bench", help="success rate and timing on logs with corrected poses")
    bench.add_argument("--log", type=Path, action="append", help="CARMEN log (repeat); default: the four shared logs")
    bench.add_argument("--cases", type=int, default=20, help="random odd scans per log (20)")
    bench.add_argument("--seed", type=int, default=0)
    bench.add_argument("--out-dir", type=Path, default=Path("bench_out"), help="where maps are saved")
    bench.add_argument("--sim-map", type=Path, action="append", default=None,
                       help="map_server YAML to localize ray-cast scans in (repeat); "
                            "default with --compare: MIT Building 31 and the Nav2 depot")
    bench.add_argument("--no-logs", action="store_true", help="skip the logs (only --sim-map maps)")
    bench.add_argument("--compare", action="store_true",
                       help="run every case with both methods (bnb and grid): times, EDT lookups, agreement")
    bench.add_argument("--exhaustive", type=int, default=0, metavar="N",
                       help="with --compare, also score every leaf for the first N cases per map (slow)")
    _add_model_args(bench)

    for add_parser, _ in extra_commands.values():
        add_parser(sub)
    return parser


def _print_human(hyps: Hypotheses) -> None:
    print(f"{'#':>2} {'x':>9} {'y':>9} {'yaw°':>7} {'σx':>7} {'σy':>7} {'σyaw°':>6} {'prob':>6} {'inl':>5}")
    for k, c in enumerate(hyps.candidates, 1):
        sig = c.sigmas
        sx, sy, st = (f"{sig[0]:.3f}", f"{sig[1]:.3f}", f"{math.degrees(sig[2]):.2f}") if sig else ("-",) * 3
        print(
            f"{k:>2} {c.pose[0]:9.3f} {c.pose[1]:9.3f} {math.degrees(c.pose[2]):7.2f} "
            f"{sx:>7} {sy:>7} {st:>6} {c.probability:6.3f} {c.inlier_fraction:5.2f}"
        )
    if hyps.ambiguous:
        print(f"AMBIGUOUS: {hyps.ambiguity_note}")
    t = hyps.timing
    print(f"time: total {t['total_s']:.3f} s (EDT {t['edt_s']:.3f}, search {t['search_s']:.3f}, "
          f"covariance {t['covariance_s']:.3f})")


def _cmd_localize(args: argparse.Namespace) -> int:
    from .api import localize
    from .export import candidate_pose_yaml, write_pose_yaml
    from .maps import load_map
    from .scans import read_scans

    settings = _settings(args)
    grid = load_map(args.map)
    scans = []
    for path in args.scan:
        read = read_scans(path, topic=args.topic)
        for warning in read.warnings:
            print(f"globloc: warning: {warning}", file=sys.stderr)
        scans += list(read)
    lidar = tuple(args.lidar_pose) if args.lidar_pose else None
    hyps = localize(grid, scans, settings, T_base_lidar=lidar)
    if args.json:
        print(json.dumps(hyps.to_dict()))
    else:
        _print_human(hyps)
    if args.out:
        text = candidate_pose_yaml(hyps.best, f"not writing {args.out}: candidate #1", grid.frame_id)
        write_pose_yaml(args.out, text)
        if not args.json:
            print(f"wrote {args.out}; publish it with:")
            msg_type = "geometry_msgs/msg/PoseWithCovarianceStamped"
            print(f'  ros2 topic pub --once /initialpose {msg_type} "$(cat {args.out})"')
    return 0


def _cmd_bench(args: argparse.Namespace) -> int:
    from .bench import run_bench

    logs = [] if args.no_logs else (args.log or DEFAULT_BENCH_LOGS)
    sim_maps = args.sim_map if args.sim_map is not None else (DEFAULT_SIM_MAPS if args.compare else [])
    for log in logs:
        if not Path(log).is_file():
            raise LocalizerError(f"{log}: log not found")
    for map_path in sim_maps:
        if not Path(map_path).is_file():
            raise LocalizerError(f"{map_path}: map YAML not found")
    if args.cases < 1:
        raise ConfigError(f"--cases must be >= 1, got {args.cases}")
    if args.exhaustive < 0 or (args.exhaustive and not args.compare):
        raise ConfigError(f"--exhaustive N needs --compare and N >= 0, got {args.exhaustive}")
    print(run_bench(logs, args.out_dir, args.cases, args.seed, _settings(args),
                    sim_maps=sim_maps, compare=args.compare, exhaustive=args.exhaustive))
    return 0


def main(argv: Sequence[str] | None = None, extra_commands: Mapping[str, ExtraCommand] | None = None) -> int:
    """Run ``globloc``; ``extra_commands`` maps a name to ``(add_parser, handler)``.

    The library knows nothing of the GUI: ``app.cli`` adds ``serve`` this way.
    """
    extra_commands = extra_commands or {}
    args = build_parser(extra_commands).parse_args(argv)
    handlers: dict[str, Callable[[argparse.Namespace], int]] = {
        "localize": _cmd_localize,
        "bench": _cmd_bench,
        **{name: handler for name, (_, handler) in extra_commands.items()},
    }
    try:
        return handlers[args.command](args)
    except LocalizerError as err:
        print(f"globloc: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
