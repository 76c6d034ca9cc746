"""The server's callback threads: a pool whose idle threads end, so thread counts come back down.

viser runs every plain ``def`` callback (a page connecting, a click, an upload) on one
`concurrent.futures.ThreadPoolExecutor` of up to 32 threads, and such a pool never ends
a thread it started: 30 tabs opening at once left 9 more threads for good (issue 19).
`Pool` runs the same callbacks with the same cap, but a thread that waits `IDLE_S` for
work ends. `use_pool` gives a server one before any page connects; `call_later` runs a
function on the pool after a delay, from the server's event loop (no thread waits).
"""

from __future__ import annotations

import contextlib
import threading
from collections import deque
from collections.abc import Callable
from concurrent.futures import Executor, Future
from typing import Any

import viser

#: A callback thread with no work for this long ends [s].
IDLE_S = 10.0
#: At most this many callbacks run at once (viser's own cap).
MAX_THREADS = 32


class Pool(Executor):
    """A thread pool of at most ``max_threads`` threads; a thread idle for ``idle_s`` ends."""

    def __init__(self, max_threads: int = MAX_THREADS, idle_s: float = IDLE_S, name: str = "globloc-callback") -> None:
        self.max_threads, self.idle_s, self.name = max_threads, idle_s, name
        self._work: deque[tuple[Future[Any], Callable[..., Any], tuple[Any, ...], dict[str, Any]]] = deque()
        self._ready = threading.Condition()
        self._threads: set[threading.Thread] = set()
        self._idle = 0
        self._shutdown = False

    def submit(self, fn: Callable[..., Any], /, *args: Any, **kwargs: Any) -> Future[Any]:
        """Run ``fn(*args, **kwargs)`` on a pool thread (a new one when none is idle)."""
        future: Future[Any] = Future()
        with self._ready:
            if self._shutdown:
                raise RuntimeError("cannot schedule new futures after shutdown")
            self._work.append((future, fn, args, kwargs))
            if self._idle < len(self._work) and len(self._threads) < self.max_threads:
                thread = threading.Thread(target=self._run, name=f"{self.name}-{len(self._threads)}", daemon=True)
                self._threads.add(thread)
                thread.start()
            self._ready.notify()
        return future

    def _run(self) -> None:
        while True:
            with self._ready:
                self._idle += 1
                self._ready.wait_for(lambda: self._work or self._shutdown, timeout=self.idle_s)
                self._idle -= 1
                if not self._work:  # idle too long, or shut down with nothing left to run
                    self._threads.discard(threading.current_thread())
                    return
                future, fn, args, kwargs = self._work.popleft()
            if future.set_running_or_notify_cancel():
                try:
                    future.set_result(fn(*args, **kwargs))
                except BaseException as err:  # the future carries it to whoever waits (viser prints it)
                    future.set_exception(err)
            del future, fn, args, kwargs  # hold nothing of a finished callback while idle

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        """Refuse new work; the threads end once the queued work is done (or cancelled)."""
        with self._ready:
            self._shutdown = True
            if cancel_futures:
                while self._work:
                    self._work.popleft()[0].cancel()
            self._ready.notify_all()
            threads = list(self._threads)
        if wait:
            for thread in threads:
                thread.join()

    @property
    def threads(self) -> int:
        """How many threads the pool has now."""
        with self._ready:
            return len(self._threads)


def use_pool(server: viser.ViserServer, pool: Pool) -> None:
    """Run ``server``'s callbacks on ``pool`` (call it before any page connects).

    viser hands its executor to the server's gui and scene, and to each client's when
    the client connects (``ClientHandle.__init__``), so these three are all there is.
    """
    old = server._thread_executor
    server._thread_executor = pool  # type: ignore[assignment]
    server.gui._thread_executor = pool  # type: ignore[assignment]
    server.scene._thread_executor = pool  # type: ignore[assignment]
    old.shutdown(wait=False)


def call_later(server: viser.ViserServer, delay_s: float, fn: Callable[[], Any]) -> None:
    """Run ``fn`` on ``server``'s callback pool in ``delay_s`` seconds (from any thread)."""
    loop = server._event_loop
    if loop.is_closed():
        return

    def submit() -> None:
        with contextlib.suppress(RuntimeError):  # the server stopped meanwhile
            server._thread_executor.submit(fn)

    with contextlib.suppress(RuntimeError):  # the loop closed meanwhile
        loop.call_soon_threadsafe(loop.call_later, delay_s, submit)
