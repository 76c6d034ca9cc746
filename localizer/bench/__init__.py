"""`globloc bench`: accuracy and timing on real logs with corrected poses.

- `core`: the clean bench (maps from the logs' even scans, random odd scans as echo YAML),
  ray-cast scans on shared maps, the method comparison and the exhaustive check;
- `variants`: the same cases corrupted as real robots see them (clutter, a narrow field
  of view, a forgotten lidar mount, scans from another building, stacks taken while
  driving or standing), with the verdicts scored: confidently wrong, right but flagged.
"""

from .core import (
    BuildingResult,
    CaseResult,
    bench_log,
    bench_map,
    building_name,
    format_compare,
    format_table,
    run_bench,
)

__all__ = [
    "BuildingResult",
    "CaseResult",
    "bench_log",
    "bench_map",
    "building_name",
    "format_compare",
    "format_table",
    "run_bench",
]
