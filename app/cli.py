"""``globloc``'s entry point: the library's commands plus ``serve`` (the browser tool).

``localizer`` never imports ``app``; this module adds ``serve`` to its CLI instead, and
imports viser only when ``serve`` runs.
"""

from __future__ import annotations

import argparse
import ipaddress
import re
import socket
import sys
from collections.abc import Sequence
from pathlib import Path

from localizer import ConfigError, cli
from localizer.errors import one_line, summarize
from localizer.ros.cli import add_cloud_args, add_ros_args, start_link

STATIC_MAPS = Path(__file__).resolve().parent.parent / "static_maps"
DEMO_MAP = STATIC_MAPS / "intel.yaml"
DEMO_SCAN = STATIC_MAPS / "intel_scan.yaml"
#: What ``--host`` may look like: an IPv4/IPv6 address or a DNS name.
_HOST = re.compile(r"[A-Za-z0-9._:%-]+")
_DOTTED = re.compile(r"[0-9.]+")


def check_address(host: str, port: int) -> bool:
    """Check ``--host`` and ``--port`` before the server starts; returns whether ``host`` is loopback.

    Raises `ConfigError` (one line, exit 2) for a port outside 0..65535, a host that is
    neither an address nor a name that resolves, or an address not of this machine
    (binding it fails). A port in use is fine: the server takes the next free one.
    """
    if not 0 <= port <= 65535:
        raise ConfigError(f"--port must lie in [0, 65535], got {port}")
    if not host or len(host) > 253 or not _HOST.fullmatch(host):
        raise ConfigError(f"--host {one_line(host, 80)!s}: not an IP address or a host name")
    try:
        address = ipaddress.ip_address(host)
    except ValueError:
        if _DOTTED.fullmatch(host):  # 256.1.1.1: it looks like an address, so it is a bad one
            raise ConfigError(f"--host {host}: not a valid IP address") from None
        try:
            infos = socket.getaddrinfo(host, None, type=socket.SOCK_STREAM)
        except (OSError, UnicodeError) as err:
            raise ConfigError(f"--host {host}: cannot resolve it ({summarize(err)})") from None
        address = ipaddress.ip_address(str(infos[0][4][0]).split("%")[0])
    family = socket.AF_INET6 if address.version == 6 else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as probe:
        try:
            probe.bind((str(address), 0))
        except OSError as err:
            raise ConfigError(f"--host {host}: cannot listen there ({summarize(err)}); "
                              "give an address of this machine, 127.0.0.1 or 0.0.0.0") from None
    return address.is_loopback


def add_serve_parser(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """``globloc serve [--map MAP.yaml] [--scan FILE ...] [--host] [--port] [--out] [--max-* N]``."""
    serve = sub.add_parser("serve", help="open the browser tool (viser)")
    serve.add_argument("--map", type=Path, default=None, help="map_server YAML (default: bundled demo)")
    serve.add_argument("--scan", type=Path, action="append", default=None, help="scan file (repeat)")
    serve.add_argument("--topic", default=None, help="LaserScan topic in a bag")
    serve.add_argument("--host", default="127.0.0.1", help="address to bind (default: localhost only)")
    serve.add_argument("--port", type=int, default=8080, help="port (the next free one if taken)")
    serve.add_argument("--out", type=Path, default=None,
                       help="also save each export to this file (a pose file of globloc's, an empty or a new file)")
    serve.add_argument("--force", action="store_true",
                       help="let --out replace an existing file that globloc did not write (never an input)")
    add_ros_args(serve, headless=False)
    add_cloud_args(serve)
    cli.add_limit_args(serve)


def run_serve(args: argparse.Namespace) -> int:
    """Start the browser tool; with no ``--map``, on the bundled demo map and scan."""
    cli.apply_limit_args(args)
    out_guard = None
    if args.out is not None:  # before the server starts, and again at each export (`app.panels.export`)
        from localizer.fileio import check_target

        out_guard = cli.pose_guard(args.map or DEMO_MAP, [*(args.scan or []), DEMO_SCAN], args.force)
        check_target(args.out, guard=out_guard)
    if not check_address(args.host, args.port):
        print(f"globloc: warning: --host {args.host} is not loopback: anyone who can reach this machine on "
              f"port {args.port} can use the page (load files, run searches, export poses)",
              file=sys.stderr, flush=True)
    from .warmup import start_warm_up

    start_warm_up()  # load or compile the kernels now, while viser imports and before the URL is printed
    from .server import serve

    ros = start_link(args) if args.ros else None  # a missing extra: one line naming the install
    map_path = args.map or (None if ros is not None else DEMO_MAP)
    scans = args.scan if args.scan is not None else ([DEMO_SCAN] if args.map is None and ros is None else [])
    serve(map_path, scans, topic=args.topic, host=args.host, port=args.port, out=args.out, ros=ros,
          out_guard=out_guard)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``globloc`` console script.

    Run as the script (``argv`` None), a ``localize`` goes to this user's resident worker
    when one runs (`localizer.worker`); the command runs here when none answers.
    """
    if argv is None:
        from localizer import worker

        answer = worker.forward(sys.argv[1:])
        if answer is not None:
            return worker.print_answer(answer)
    return cli.main(argv, {"serve": (add_serve_parser, run_serve)})


if __name__ == "__main__":
    sys.exit(main())
