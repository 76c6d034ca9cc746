"""`read_scans`, the facade over the formats: check the source, sniff its format once, read.

The registry `_READERS` maps each `Format` to the one reader of its module; every reader
takes the opened `Input` (and a topic, which only bags use) and returns a `ScanRead`.
It lives here rather than in `localizer.scans.source` because the readers import that
module.
"""

from __future__ import annotations

from collections.abc import Callable

from .bag import _read_bag
from .carmen import _read_carmen
from .common import ScanRead, _require_valid
from .echo import _read_echo
from .pointcloud import CloudConfig, _read_pcd
from .source import Format, Input, ScanSource, open_input

_Reader = Callable[[Input, "str | None"], ScanRead]

_READERS: dict[Format, _Reader] = {
    Format.ECHO: _read_echo,
    Format.CARMEN: _read_carmen,
    Format.BAG1: _read_bag,
    Format.DB3: _read_bag,
    Format.MCAP: _read_bag,
    Format.BAG_DIR: _read_bag,
}
_CloudReader = Callable[[Input, "str | None", "CloudConfig | None"], ScanRead]


def _read_pcd_file(inp: Input, topic: str | None, cloud: CloudConfig | None) -> ScanRead:
    return _read_pcd(inp, cloud)


#: The formats that may hold a 3-D cloud (cut to a planar scan) take its `CloudConfig` too.
_CLOUD_READERS: dict[Format, _CloudReader] = {
    Format.PCD: _read_pcd_file,
    **{fmt: _read_bag for fmt in (Format.BAG1, Format.DB3, Format.MCAP, Format.BAG_DIR)},
}


def read_scans(source: ScanSource, topic: str | None = None, cloud: CloudConfig | None = None) -> ScanRead:
    """Read every scan in a file, bag folder or upload, detecting the format.

    Parameters
    ----------
    source : str, path-like or Upload
        A ROS 1 ``.bag``, a ROS 2 bag folder (or its ``metadata.yaml``, ``.db3`` or
        ``.mcap``), a CARMEN log (plain or gzip) or a ``ros2 topic echo`` YAML dump; or
        an `Upload` of one file (a ROS 2 bag must then be one ``.db3`` or ``.mcap``).
    topic : str, optional
        The ``sensor_msgs/LaserScan`` (or ``PointCloud2``) topic to read from a bag. Not
        needed when the bag has one; ignored by the other formats.
    cloud : CloudConfig, optional
        How a 3-D cloud (a ``.pcd`` file, a bag's ``PointCloud2``) is cut to a planar scan:
        the height band in the base frame (`localizer.scans.pointcloud`).

    Returns
    -------
    ScanRead
        The scans in file order (a sequence: index, slice, iterate, ``len``), with the
        warnings about them, the format read and the source's name.

    Raises
    ------
    ScanError
        If the format is unknown, the file is empty, truncated, corrupt or too large, or
        no scan in it has a single valid range; or when it passes a limit of
        `localizer.limits` (file and text bytes, line or document bytes, YAML values,
        beams per scan, scans and beams per file, bag chunk bytes). Limits are checked
        while reading, before the memory they bound is taken.

    Notes
    -----
    The format comes from the content (gzip, ROS 1 bag, SQLite and MCAP magic bytes;
    CARMEN message keywords or LaserScan keys in the first 64 KiB of text), then from the
    suffix (``.bag``, ``.db3``, ``.mcap``, ``.log``/``.clf``/``.gz``, ``.yaml``/``.yml``);
    see `localizer.scans.source.sniff`. A folder is a ROS 2 bag. When some but not all
    scans have no valid range a warning says how many. An upload of a bag is read from a
    temporary copy, removed before returning; text formats are parsed in memory.
    """
    inp = open_input(source)
    cloud_reader = _CLOUD_READERS.get(inp.format)
    if cloud_reader is not None:
        return _require_valid(cloud_reader(inp, topic, cloud))
    return _require_valid(_READERS[inp.format](inp, topic))
