"""One exception family for everything a user can get wrong.

The CLI prints ``str(err)`` on one line and exits with 2; the GUI shows it as a
notification. Messages name the file (or argument) and the bad value.
"""

from __future__ import annotations


class LocalizerError(Exception):
    """Base class of all user-facing errors."""


class MapError(LocalizerError):
    """A map YAML or image that cannot be read as map_server reads it."""


class ScanError(LocalizerError):
    """A scan file that cannot be read, or holds no usable ranges."""


class ConfigError(LocalizerError):
    """A parameter outside its allowed range."""


class ExportError(LocalizerError):
    """A pose that cannot be exported (for example, no valid covariance)."""
