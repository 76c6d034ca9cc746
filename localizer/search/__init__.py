"""Global search over (x, y, yaw): two sibling methods over one set of shared parts.

- `grid`: the seed's coarse grid and ×2 refinement (method.md §6);
- `bnb`: exact branch and bound over every free cell and a fine set of headings;
- `common`: the result and its counters, progress and cancel, the local refinement;
- `headings`: the branch and bound's headings and heading tables;
- `exhaustive`: every leaf of the branch and bound's grid, the reference it must match;
- `config`: `SearchConfig` (both), `GridConfig`, `BnbConfig`.
"""

from ..choices import METHODS
from ..stats import BnbStats, SearchStats
from .bnb import BnbResult, bnb_search, branch_and_bound
from .common import Progress, SearchCancelled, SearchResult, local_refine, refine_grid
from .config import BnbConfig, GridConfig, SearchConfig
from .exhaustive import exhaustive_leaves
from .grid import candidate_positions, grid_search

__all__ = [
    "METHODS",
    "BnbConfig",
    "BnbResult",
    "BnbStats",
    "GridConfig",
    "Progress",
    "SearchCancelled",
    "SearchConfig",
    "SearchResult",
    "SearchStats",
    "bnb_search",
    "branch_and_bound",
    "candidate_positions",
    "exhaustive_leaves",
    "grid_search",
    "local_refine",
    "refine_grid",
]
