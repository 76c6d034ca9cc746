"""globloc's library: from a ROS map and laser scans to ranked poses with covariance.

Importing this package is cheap: it compiles nothing (Numba kernels compile, or load
from cache, on first use).
"""

from .api import localize, refine_pose, scan_endpoints_in_map
from .errors import ConfigError, ExportError, LocalizerError, MapError, ScanError
from .field import DistanceField, build_field
from .geometry import Pose
from .hypotheses import Candidate, Hypotheses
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
from .scans import LaserScan
from .search import METHODS, SearchCancelled, SearchConfig

__all__ = [
    "LOSSES",
    "METHODS",
    "Candidate",
    "ConfigError",
    "DistanceField",
    "ExportError",
    "Hypotheses",
    "LaserScan",
    "LocalizerError",
    "MapError",
    "ModelConfig",
    "OccupancyMap",
    "Pose",
    "ScanError",
    "ScanPoints",
    "SearchCancelled",
    "SearchConfig",
    "build_field",
    "cell_to_world",
    "decode_image",
    "load_map",
    "localize",
    "map_from_bytes",
    "parse_map_yaml",
    "refine_pose",
    "save_map",
    "scan_endpoints_in_map",
    "scan_points",
    "world_to_cell",
]
