"""Laser scans: the `LaserScan` model, its readers (one module per format) and the echo writer.

`read_scans` reads any supported source (a path or an `Upload`), detecting its `Format`;
`read_echo_yaml`, `read_carmen` and `read_bag` read one format. Each returns a `ScanRead`:
the scans as a sequence, with one-line warnings about doubtful but usable input. Every
problem with the input is a `ScanError` naming the file and the bad value. Importing this
package does not import ``rosbags`` (the bag reader does, on first use).
"""

from .bag import list_scan_topics as list_scan_topics
from .bag import read_bag as read_bag
from .carmen import read_carmen as read_carmen
from .common import ScanRead as ScanRead
from .dispatch import read_scans as read_scans
from .echo import read_echo_yaml as read_echo_yaml
from .echo import to_echo_yaml as to_echo_yaml
from .laserscan import LaserScan as LaserScan
from .source import MAX_BEAMS as MAX_BEAMS
from .source import MAX_FILE_BYTES as MAX_FILE_BYTES
from .source import Format as Format
from .source import ScanSource as ScanSource
from .source import Upload as Upload

__all__ = [
    "MAX_BEAMS",
    "MAX_FILE_BYTES",
    "Format",
    "LaserScan",
    "ScanRead",
    "ScanSource",
    "Upload",
    "list_scan_topics",
    "read_bag",
    "read_carmen",
    "read_echo_yaml",
    "read_scans",
    "to_echo_yaml",
]
