"""Keep a long-running app's memory flat: glibc's malloc, told about a server with many threads.

The soak (tests/soak) found the app's resident memory growing in steps, ~14 MB in 10 minutes,
while the Python heap (tracemalloc: ~23 MB, numpy arrays included) and the memory malloc had
handed out stayed flat. What grew was memory malloc had been given back and kept: glibc gives
every thread that allocates its own arena (up to 8 per core), viser runs GUI and drag callbacks
on a pool of up to 32 threads started on demand, and each new arena keeps the free chunks of
its peaks (a drag to a new place: more configurations, bigger arrays) instead of returning
them to the system. Two settings stop that (glibc only; elsewhere both are no-ops):

- :func:`limit_arenas`: at most ``ARENAS`` arenas, before the threads start;
- :class:`MallocTrimmer`: ``malloc_trim(0)`` every ``period_s``, which hands the free pages of
  every arena back to the system (a few milliseconds).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging
import threading
import time

log = logging.getLogger("estrip.app")

#: glibc's mallopt parameter for the largest number of arenas (malloc.h).
M_ARENA_MAX = -8

#: Arenas the app's threads share: the strip loop and the publisher allocate most; the others
#: (viser's event loop and callback pool, the watchdog) little.
ARENAS = 2


def _libc():
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        libc.mallopt.argtypes, libc.mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
        libc.malloc_trim.argtypes, libc.malloc_trim.restype = [ctypes.c_size_t], ctypes.c_int
        return libc
    except (OSError, AttributeError):  # not glibc
        return None


_LIBC = _libc()


def limit_arenas(arenas: int = ARENAS) -> bool:
    """Cap malloc's arenas (for threads that have none yet: call before starting them)."""
    return _LIBC is not None and _LIBC.mallopt(M_ARENA_MAX, arenas) == 1


def trim() -> bool:
    """Return the free memory of every arena to the system; True if some was."""
    return _LIBC is not None and _LIBC.malloc_trim(0) == 1


class MallocTrimmer:
    """A daemon thread calling :func:`trim` every ``period_s`` seconds until stopped."""

    def __init__(self, period_s: float = 10.0):
        self.period_s = period_s
        self.trims = 0
        self.seconds = 0.0  # time spent in malloc_trim [s]
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="MallocTrimmer", daemon=True)

    def start(self) -> MallocTrimmer:
        if _LIBC is not None:
            self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(2.0)

    def _run(self) -> None:
        while not self._stop.wait(self.period_s):
            t0 = time.perf_counter()
            trim()
            self.trims += 1
            self.seconds += time.perf_counter() - t0
        log.debug("malloc_trim: %d calls, %.1f ms each on average", self.trims, 1e3 * self.seconds / max(self.trims, 1))
