"""Aliases of `localizer.scans`, kept for the public API of the former ``readers`` module.

No logic lives here: `read_scans_bytes` and `list_scan_topics_bytes` are `read_scans` and
`list_scan_topics` of an `Upload`, and every other name is the one in `localizer.scans`.
`MAX_BEAMS` and `MAX_FILE_BYTES` are the default limits; change the limits in force with
`localizer.limits.configure` or `override` (the CLI: the `--max-*` flags).
"""

from __future__ import annotations

from .scans import (
    MAX_BEAMS,
    MAX_FILE_BYTES,
    ScanRead,
    Upload,
    list_scan_topics,
    read_bag,
    read_carmen,
    read_echo_yaml,
    read_scans,
)

__all__ = [
    "MAX_BEAMS",
    "MAX_FILE_BYTES",
    "list_scan_topics",
    "list_scan_topics_bytes",
    "read_bag",
    "read_carmen",
    "read_echo_yaml",
    "read_scans",
    "read_scans_bytes",
]


def read_scans_bytes(name: str, content: bytes, topic: str | None = None) -> ScanRead:
    """`read_scans` of ``Upload(name, content)``."""
    return read_scans(Upload(name, content), topic)


def list_scan_topics_bytes(name: str, content: bytes) -> list[str]:
    """`list_scan_topics` of ``Upload(name, content)``."""
    return list_scan_topics(Upload(name, content))
