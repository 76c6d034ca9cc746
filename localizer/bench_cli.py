"""``globloc bench``: its flags and its command (the rest of the CLI is `localizer.cli`).

Loaded when the parser is built; the bench itself (numpy, the search) loads only when
the command runs, so that ``globloc --help`` stays quick.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from .cli import _OUT, _add_model_args, _settings, add_limit_args, apply_limit_args
from .errors import ConfigError, LocalizerError

if TYPE_CHECKING:
    from .fileio import Target

SHARED_LOGS = Path("../shared/data/logs")
DEFAULT_BENCH_LOGS = [
    SHARED_LOGS / "radish_gmapping_corrected" / f"{name}-corrected.log.gz"
    for name in ("intel", "aces", "csail", "freiburg-079")
]
CSAIL_ROBOTLASER = SHARED_LOGS / "csail_robotlaser1_robotmapping_course" / "csail.log"
SHARED_MAPS = Path("../shared/data/maps")
DEFAULT_SIM_MAPS = [
    SHARED_MAPS / "mit_building_31" / "building_31.yaml",
    SHARED_MAPS / "nav2_depot" / "depot.yaml",
]



def add_bench_parser(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """The ``bench`` subcommand's flags."""
    bench = sub.add_parser("bench", help="success rate and timing on logs with corrected poses")
    bench.add_argument("--log", type=Path, action="append", help="CARMEN log (repeat); default: the four shared logs")
    bench.add_argument("--cases", type=int, default=20, help="random odd scans per log (20)")
    bench.add_argument("--seed", type=int, default=0, help="random seed that picks the cases (0)")
    bench.add_argument("--out-dir", type=Path, default=Path("bench_out"),
                       help="where the logs' maps are saved, as LOGNAME.yaml/.pgm (bench_out)")
    bench.add_argument("--force", action="store_true",
                       help="let --out-dir and --json replace files that globloc did not write (never an input)")
    bench.add_argument("--sim-map", type=Path, action="append", default=None,
                       help="map_server YAML to localize ray-cast scans in (repeat); "
                            "default with --compare: MIT Building 31 and the Nav2 depot")
    bench.add_argument("--no-logs", action="store_true", help="skip the logs (only --sim-map maps)")
    bench.add_argument("--compare", action="store_true",
                       help="run every case with both methods (bnb and grid): times, EDT lookups, agreement")
    bench.add_argument("--against", type=Path, default=None, metavar="OLD_CHECKOUT",
                       help="time this code against an old checkout on the same cases, interleaved, each in "
                            "its own process (localizer.bench.compare); --split picks the maps")
    bench.add_argument("--split", default="even", help="with --against: even, odd, thirds or a comma list")
    bench.add_argument("--threads", type=int, default=2, help="with --against: Numba threads per side (2)")
    bench.add_argument("--exhaustive", type=int, default=0, metavar="N",
                       help="with --compare, also score every leaf for the first N cases per map (slow)")
    bench.add_argument("--variants", metavar="NAMES", default=None,
                       help="corrupt the scans as real robots see them and score the verdicts: 'all' or a "
                            "comma list of clean, clutter, fov90, mount_x, mount_yaw, stationary, moving, cross")
    bench.add_argument("--before", action="store_true",
                       help="with --variants, also run each case as before the ray model and verdicts (issue 8)")
    bench.add_argument("--drives", action="store_true",
                       help="localize short drives (spans of 2-5 m with the log's odometry) against their "
                            "first and last scans alone, with clean and perturbed odometry; --cases spans per log")
    bench.add_argument("--calibrated", action="store_true",
                       help="calibrate each map from its even scans and score the verdicts on the odd ones, "
                            "before and after (default logs: the four shared ones and CSAIL ROBOTLASER1); "
                            "with --drives also --cases/2 held-out drives per log")
    bench.add_argument("--kidnap", action="store_true",
                       help="the lost-robot watchdog on the four shared logs: false alarms over each whole log, "
                            "then --kidnaps seeded kidnaps per log (localizer.bench.kidnap)")
    bench.add_argument("--kidnaps", type=int, default=10, metavar="N", help="with --kidnap: kidnaps per log (10)")
    bench.add_argument("--json", type=Path, default=None, metavar="FILE",
                       help="write every case and the summary rows to FILE as JSON, for scripts")
    _add_model_args(bench)
    add_limit_args(bench)


def cmd_bench(args: argparse.Namespace) -> int:
    """``globloc bench`` (the variants and drives benches are flags of it)."""
    from .bench import run_bench

    apply_limit_args(args)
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
    if args.against is not None:
        return _bench_against(args, logs)
    if args.variants is not None:
        return _bench_variants(args, logs)
    if args.kidnap:
        return _bench_kidnap(args, logs)
    if args.calibrated:  # before --drives: with it, the calibrated bench adds held-out drives
        return _bench_calibrated(args, logs if args.log or args.no_logs else [*logs, CSAIL_ROBOTLASER])
    if args.drives:
        return _bench_drives(args, logs)
    if args.before:
        raise ConfigError("--before goes with --variants")
    check_out_dir(args.out_dir, logs, sim_maps, args.force)
    target = _json_target(args, logs, sim_maps)  # fail before the bench, not after
    text, doc = run_bench(logs, args.out_dir, args.cases, args.seed, _settings(args),
                          sim_maps=sim_maps, compare=args.compare, exhaustive=args.exhaustive)
    _OUT.print(text)
    if target is not None:
        _write_json(args.json, {"command": sys.argv, **doc})
    _OUT.flush()
    return 0


def _inputs(logs: Sequence[Path], sim_maps: Sequence[Path]) -> list[tuple[str, Path]]:
    from .cli import input_files

    return [("--log", Path(log)) for log in logs] + [i for m in sim_maps for i in input_files(Path(m), [])]


def _json_target(args: argparse.Namespace, logs: Sequence[Path], sim_maps: Sequence[Path]) -> Target | None:
    """``--json FILE`` checked: a bench JSON of globloc's, an empty or a new file (`localizer.fileio.Guard`)."""
    from .fileio import Guard, check_target, is_bench_json

    if not args.json:
        return None
    return check_target(args.json, guard=Guard(is_bench_json, "bench JSON", _inputs(logs, sim_maps), args.force))


def check_out_dir(out_dir: Path, logs: Sequence[Path], sim_maps: Sequence[Path], force: bool,
                  suffixes: Sequence[str] = ("",)) -> None:
    """Raise `OutputError` when saving a log's map under ``out_dir`` would replace a user's file.

    The YAML may be replaced when `localizer.maps.save_map` wrote it, the PGM when that
    YAML names it (a PGM alone says nothing of who wrote it); see `localizer.fileio.Guard`.
    ``suffixes``: the maps are named ``NAME{suffix}.yaml`` (``bench --against``: one per split).
    """
    from .bench import building_name
    from .fileio import Guard, check_target, is_saved_map_yaml, open_regular

    inputs = _inputs(logs, sim_maps)
    for log, suffix in ((log, suffix) for log in logs for suffix in suffixes):
        name = building_name(Path(log)) + suffix
        yaml_path, pgm_path = out_dir / f"{name}.yaml", out_dir / f"{name}.pgm"
        check_target(yaml_path, guard=Guard(is_saved_map_yaml, "map YAML", inputs, force))
        try:
            with open_regular(yaml_path) as raw:
                head = raw.read(4096)
        except (OSError, ValueError):
            head = b""
        names_pgm = is_saved_map_yaml(head) and head.startswith(f"image: {pgm_path.name}\n".encode())
        check_target(pgm_path, guard=Guard(_known if names_pgm else _unknown, "map image", inputs, force))


def _known(head: bytes) -> bool:
    return True


def _unknown(head: bytes) -> bool:
    return False


def _write_json(path: Path, doc: dict[str, Any]) -> None:
    """``doc`` as JSON (NaN and inf as null), written atomically."""
    from .fileio import atomic_write
    from .hypotheses import json_safe

    atomic_write(path, json.dumps(json_safe(doc), allow_nan=False).encode())


def _bench_variants(args: argparse.Namespace, logs: Sequence[Path]) -> int:
    """``globloc bench --variants``: the variant table after (and before) issue 8's verdicts."""
    from .bench.variants import VARIANTS, echo_case, format_variants, run_variants, variant_rows

    names = list(VARIANTS) if args.variants == "all" else [v.strip() for v in args.variants.split(",") if v.strip()]
    unknown = [v for v in names if v not in VARIANTS]
    if unknown or not names:
        raise ConfigError(f"--variants: unknown {', '.join(unknown) or 'empty list'}; pick from {', '.join(VARIANTS)}")
    target = _json_target(args, logs, [])
    after, before = run_variants(logs, args.cases, args.seed, _settings(args), names, args.before, echo_case)
    tables = {"after": variant_rows(after)} | ({"before": variant_rows(before)} if before else {})
    for name, rows in tables.items():
        _OUT.print(f"\n{name}:\n{format_variants(rows)}")
    if target is not None:
        doc = {"command": sys.argv, "tables": tables, "cases": {
            "after": [c.to_dict() for c in after.cases],
            **({"before": [c.to_dict() for c in before.cases]} if before else {})}}
        _write_json(args.json, doc)
    _OUT.flush()
    return 0




def _bench_against(args: argparse.Namespace, logs: Sequence[Path]) -> int:
    """``globloc bench --against OLD``: both checkouts on the same cases (`localizer.bench.compare`)."""
    from .bench.compare import run_compare

    splits = tuple(v.strip() for v in args.split.split(",") if v.strip())
    check_out_dir(args.out_dir, logs, [], args.force, suffixes=[f"-{split}" for split in splits])
    target = _json_target(args, logs, [])
    text, doc = run_compare(args.against, list(logs), args.out_dir, args.cases, args.seed, splits, args.threads)
    _OUT.print(text)
    if target is not None:
        _write_json(args.json, {"command": sys.argv, **doc})
    _OUT.flush()
    return 0


def _bench_drives(args: argparse.Namespace, logs: Sequence[Path]) -> int:
    """``globloc bench --drives``: one scan against a short drive (`localizer.bench.drives`)."""
    from .bench.drives import run_drive_bench

    check_out_dir(args.out_dir, logs, [], args.force)
    target = _json_target(args, logs, [])
    text, doc = run_drive_bench(logs, args.out_dir, args.cases, args.seed, _settings(args))
    _OUT.print(text)
    if target is not None:
        _write_json(args.json, {"command": sys.argv, **doc})
    _OUT.flush()
    return 0


def _bench_calibrated(args: argparse.Namespace, logs: Sequence[Path]) -> int:
    """``globloc bench --calibrated``: the verdicts before and after each map's calibration."""
    from .bench.calibrated import run_calibrated

    target = _json_target(args, logs, [])
    text, doc = run_calibrated(logs, args.cases, max(2, args.cases // 2), args.seed, _settings(args),
                               n_drives=max(2, args.cases // 2) if args.drives else 0)
    _OUT.print(text)
    if target is not None:
        _write_json(args.json, {"command": sys.argv, **doc})
    _OUT.flush()
    return 0


def _bench_kidnap(args: argparse.Namespace, logs: Sequence[Path]) -> int:
    """``globloc bench --kidnap``: the watchdog's false alarms and kidnaps (`localizer.bench.kidnap`)."""
    from .bench.kidnap import run_kidnap

    if not 1 <= args.kidnaps <= 1000:
        raise ConfigError(f"--kidnaps must be 1..1000, got {args.kidnaps}")
    target = _json_target(args, logs, [])
    text, doc = run_kidnap(logs, args.kidnaps, args.seed, _settings(args))
    _OUT.print(text)
    if target is not None:
        _write_json(args.json, {"command": sys.argv, **doc})
    _OUT.flush()
    return 0
