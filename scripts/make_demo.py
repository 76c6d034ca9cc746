"""Rebuild the bundled demo in ``static_maps/`` from the shared Intel Research Lab log.

The map is built from the log's even-index scans at their corrected poses, exactly as
``globloc bench`` builds it; the demo scan is odd-index scan 15, saved as the
``ros2 topic echo /scan`` YAML a user would record.

Run: ``.venv/bin/python scripts/make_demo.py [path/to/intel-corrected.log.gz]``
"""

from __future__ import annotations

import sys
from pathlib import Path

from localizer.mapping import build_map
from localizer.maps import save_map
from localizer.readers import read_scans

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_LOG = ROOT.parent / "shared/data/logs/radish_gmapping_corrected/intel-corrected.log.gz"
DEMO_SCAN_INDEX = 15


def main() -> None:
    """Write static_maps/intel.{yaml,pgm} and static_maps/intel_scan.yaml."""
    log = Path(sys.argv[1]) if len(sys.argv) > 1 else DEFAULT_LOG
    scans = read_scans(log)
    even = scans[0::2]
    grid = build_map(even, [s.reference_pose for s in even])
    out = ROOT / "static_maps"
    save_map(grid, out / "intel.yaml")
    scan = scans[DEMO_SCAN_INDEX]
    (out / "intel_scan.yaml").write_text(scan.to_echo_yaml())
    print(f"wrote {out / 'intel.yaml'} and {out / 'intel_scan.yaml'}; true pose {scan.reference_pose}")


if __name__ == "__main__":
    main()
