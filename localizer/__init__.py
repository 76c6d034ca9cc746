"""globloc's library: from a ROS map and laser scans to ranked poses with covariance.

Importing this package is cheap: it loads the modules behind a name on first use (so a
script or ``globloc --help`` does not pay for NumPy and Numba until it needs them), and
it compiles nothing (Numba kernels compile, or load from cache, on first use; `warm_up`
does it ahead of time).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from . import limits
from ._lazy import lazy_names
from .errors import ConfigError, ExportError, LocalizerError, MapError, OutputError, ScanError, format_error

#: Where each lazily loaded name lives.
_LAZY = {
    "._types": ("Region",),
    "._validate": ("check_lidar_pose",),
    ".api": ("localize", "refine_pose", "scan_endpoints_in_map"),
    ".covariance": ("CovarianceConfig",),
    ".drive": ("Drive", "DriveConfig", "DriveError"),
    ".field": ("DistanceField", "build_field"),
    ".frames": ("GridFrame",),
    ".geometry": ("Pose",),
    ".hypotheses": ("Candidate", "Hypotheses", "HypothesisConfig"),
    ".kernel_cache": ("warm_up_estimate_s",),
    ".maps": ("OccupancyMap", "cell_to_world", "decode_image", "load_map", "map_from_bytes", "parse_map_yaml",
              "save_map", "world_to_cell"),
    ".model": ("LOSSES", "ModelConfig", "ScanPoints", "scan_points"),
    ".prepared": ("PreparedMap", "prepare"),
    ".scans": ("LaserScan",),
    ".search": ("METHODS", "BnbConfig", "GridConfig", "SearchCancelled", "SearchConfig", "SearchStats"),
    ".settings": ("Settings",),
    ".warm": ("warm_up",),
}
__getattr__, __dir__ = lazy_names(__name__, globals(), _LAZY)


if TYPE_CHECKING:
    from ._types import Region
    from ._validate import check_lidar_pose
    from .api import localize, refine_pose, scan_endpoints_in_map
    from .covariance import CovarianceConfig
    from .drive import Drive, DriveConfig, DriveError
    from .field import DistanceField, build_field
    from .frames import GridFrame
    from .geometry import Pose
    from .hypotheses import Candidate, Hypotheses, HypothesisConfig
    from .kernel_cache import warm_up_estimate_s
    from .maps import (
        OccupancyMap,
        cell_to_world,
        decode_image,
        load_map,
        map_from_bytes,
        parse_map_yaml,
        save_map,
        world_to_cell,
    )
    from .model import LOSSES, ModelConfig, ScanPoints, scan_points
    from .prepared import PreparedMap, prepare
    from .scans import LaserScan
    from .search import METHODS, BnbConfig, GridConfig, SearchCancelled, SearchConfig, SearchStats
    from .settings import Settings
    from .warm import warm_up

__all__ = [
    "LOSSES",
    "METHODS",
    "BnbConfig",
    "Candidate",
    "ConfigError",
    "CovarianceConfig",
    "DistanceField",
    "Drive",
    "DriveConfig",
    "DriveError",
    "ExportError",
    "GridConfig",
    "GridFrame",
    "Hypotheses",
    "HypothesisConfig",
    "LaserScan",
    "LocalizerError",
    "MapError",
    "ModelConfig",
    "OccupancyMap",
    "OutputError",
    "Pose",
    "PreparedMap",
    "Region",
    "ScanError",
    "ScanPoints",
    "SearchCancelled",
    "SearchConfig",
    "SearchStats",
    "Settings",
    "build_field",
    "cell_to_world",
    "check_lidar_pose",
    "decode_image",
    "format_error",
    "limits",
    "load_map",
    "localize",
    "map_from_bytes",
    "parse_map_yaml",
    "prepare",
    "refine_pose",
    "save_map",
    "scan_endpoints_in_map",
    "scan_points",
    "warm_up",
    "warm_up_estimate_s",
    "world_to_cell",
]
