"""Calls into ``rosbags``, each turning the library's exceptions into `ScanError`.

A bag is third-party binary data, and the library raises many exception types for a
damaged one; the bag and ``/tf_static`` readers call it only through these helpers
(open an ``AnyReader``, one guarded call, a guarded iteration, a message field), so that
every failure is one `ScanError` naming the file. ``rosbags`` is imported on first use.
"""

from __future__ import annotations

import contextlib
import functools
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

from .._validate import check_stamp
from ..errors import ScanError, shown, summarize
from .bagcheck import cap_decompressors, check_chunks

if TYPE_CHECKING:
    from rosbags.highlevel import AnyReader
    from rosbags.typesys.store import Typestore

_T = TypeVar("_T")


@contextlib.contextmanager
def _bag_errors(label: str, bag: Path) -> Iterator[None]:
    """Turn any exception from ``rosbags`` (or the storage beneath it) into `ScanError`.

    Used only around calls into the library: a bag is third-party binary data and the
    library's readers raise many types (their ``ReaderError``, ``apsw`` errors, ``struct``
    and decompression errors, ...) for damaged input. Their message is summarised on one
    short line (`summarize`): a damaged bag's message can hold its raw bytes.
    """
    try:
        yield
    except ScanError:
        raise
    except Exception as err:
        try:
            text = str(err)[:4096].replace(str(bag), label)
        except Exception:
            text = ""
        detail = summarize(text or type(err).__name__)
        hint = ""
        if "index" in detail.lower() and bag.suffix == ".bag":
            hint = " (a bag cut short needs `rosbag reindex`)"
        raise ScanError(f"{label}: cannot read bag: {detail}{hint}") from err


def _call(label: str, bag: Path, func: Callable[..., _T], *args: Any) -> _T:
    """Run one library call under `_bag_errors`."""
    with _bag_errors(label, bag):
        return func(*args)


def _guarded(items: Iterator[_T], label: str, bag: Path) -> Iterator[_T]:
    """Iterate a library generator, each step under `_bag_errors`."""
    while True:
        with _bag_errors(label, bag):
            try:
                item = next(items)
            except StopIteration:
                return
        yield item


@functools.cache
def _default_typestore() -> Typestore:
    """Message types for bags that carry no definitions (older ROS 2 ``.db3``)."""
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.LATEST)


@contextlib.contextmanager
def _open_bag(bag: Path, label: str) -> Iterator[AnyReader]:
    """An open ``AnyReader`` on ``bag``, closed on exit."""
    from rosbags.highlevel import AnyReader

    check_chunks(bag, label)
    cap_decompressors()
    with _bag_errors(label, bag):
        reader = AnyReader([bag], default_typestore=_default_typestore())
        reader.open()
    try:
        yield reader
    finally:
        with contextlib.suppress(Exception):
            reader.close()


def _field(obj: object, name: str, where: str) -> Any:
    """An attribute of a deserialized message, as a `ScanError` when it is missing."""
    try:
        return getattr(obj, name)
    except AttributeError:
        raise ScanError(f"{where}: message has no field {name}") from None


def _number(obj: object, name: str, where: str) -> float:
    """A numeric message field as a float, as a `ScanError` when it is not one."""
    value = _field(obj, name, where)
    try:
        return float(value)
    except (TypeError, ValueError, OverflowError):
        raise ScanError(f"{where}: field {name} is not a number: {shown(value)}") from None


def header_stamp(header: object, t_ns: int, where: str) -> float:
    """``header.stamp`` in seconds, checked; the record time ``t_ns`` when the stamp is zero."""
    stamp_msg = _field(header, "stamp", where)
    stamp = _number(stamp_msg, "sec", where) + 1e-9 * _number(stamp_msg, "nanosec", where)
    check_stamp("header.stamp", stamp, where=f"{where}: ", error=ScanError)
    return stamp if stamp > 0.0 else 1e-9 * t_ns
