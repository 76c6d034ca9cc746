"""One background search at a time, with progress and cancel.

viser runs plain ``def`` callbacks in a thread pool, so two quick clicks on **Run search**
arrive on two threads; `SearchWorker.start` lets only the first one through.
"""

from __future__ import annotations

import logging
import os
import threading
from collections.abc import Callable
from typing import Generic, TypeVar

from localizer import LocalizerError, SearchCancelled
from localizer.errors import format_error

_log = logging.getLogger(__name__)

T = TypeVar("T")
Progress = Callable[[float, str], bool]


class SearchWorker(Generic[T]):
    """Runs ``job(progress)`` in a daemon thread; at most one job at a time.

    ``progress(fraction, stage)`` forwards to ``on_progress`` and returns ``False`` once
    `cancel` was called, which is how `localizer.localize` learns to stop.
    """

    def __init__(self) -> None:
        self._busy = threading.Lock()
        self._cancel = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def running(self) -> bool:
        """Whether a job is running now."""
        return self._busy.locked()

    def start(
        self,
        job: Callable[[Progress], T],
        on_progress: Callable[[float, str], None],
        on_done: Callable[[T], None],
        on_error: Callable[[str], None],
        on_cancelled: Callable[[], None],
    ) -> bool:
        """Start ``job`` unless one is running; returns whether it started.

        Exactly one of ``on_done``, ``on_error`` (a user-facing one-line message) or
        ``on_cancelled`` is called from the worker thread when the job ends.
        """
        if not self._busy.acquire(blocking=False):
            return False
        self._cancel.clear()

        def progress(fraction: float, stage: str) -> bool:
            on_progress(fraction, stage)
            return not self._cancel.is_set()

        def body() -> None:
            try:
                result = job(progress)
            except SearchCancelled:
                on_cancelled()
            except LocalizerError as err:
                on_error(format_error(err))
            except Exception as err:  # a bug: report it in one line, keep the page alive
                _log.warning("globloc: search failed: %s", format_error(err),
                             exc_info=bool(os.environ.get("GLOBLOC_DEBUG")))
                on_error(format_error(err))
            else:
                on_done(result)
            finally:
                self._busy.release()

        self._thread = threading.Thread(target=body, name="globloc-search", daemon=True)
        self._thread.start()
        return True

    def cancel(self) -> None:
        """Ask the running job to stop at its next progress report."""
        self._cancel.set()

    def join(self, timeout: float | None = None) -> None:
        """Wait for the current job (for tests and shutdown)."""
        if self._thread is not None:
            self._thread.join(timeout)
