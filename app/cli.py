"""``globloc``'s entry point: the library's commands plus ``serve`` (the browser tool).

``localizer`` never imports ``app``; this module adds ``serve`` to its CLI instead, and
imports viser only when ``serve`` runs.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from localizer import cli
from localizer.ros.cli import add_cloud_args, add_ros_args, start_link

STATIC_MAPS = Path(__file__).resolve().parent.parent / "static_maps"
DEMO_MAP = STATIC_MAPS / "intel.yaml"
DEMO_SCAN = STATIC_MAPS / "intel_scan.yaml"


def add_serve_parser(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """``globloc serve [--map MAP.yaml] [--scan FILE ...] [--host] [--port] [--out]``."""
    serve = sub.add_parser("serve", help="open the browser tool (viser)")
    serve.add_argument("--map", type=Path, default=None, help="map_server YAML (default: bundled demo)")
    serve.add_argument("--scan", type=Path, action="append", default=None, help="scan file (repeat)")
    serve.add_argument("--topic", default=None, help="LaserScan topic in a bag")
    serve.add_argument("--host", default="127.0.0.1", help="address to bind (default: localhost only)")
    serve.add_argument("--port", type=int, default=8080, help="port (the next free one if taken)")
    serve.add_argument("--out", type=Path, default=None, help="also save each export to this file")
    add_ros_args(serve, headless=False)
    add_cloud_args(serve)


def run_serve(args: argparse.Namespace) -> int:
    """Start the browser tool; with no ``--map``, on the bundled demo map and scan."""
    from .server import serve

    ros = start_link(args) if args.ros else None  # a missing extra: one line naming the install
    map_path = args.map or (None if ros is not None else DEMO_MAP)
    scans = args.scan if args.scan is not None else ([DEMO_SCAN] if args.map is None and ros is None else [])
    serve(map_path, scans, topic=args.topic, host=args.host, port=args.port, out=args.out, ros=ros)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``globloc`` console script."""
    return cli.main(argv, {"serve": (add_serve_parser, run_serve)})


if __name__ == "__main__":
    sys.exit(main())
