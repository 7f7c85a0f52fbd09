"""Keep a long-running app's memory flat: collect cyclic garbage promptly, and cap glibc's arenas.

The soak (tests/soak) found the app's resident memory growing in steps (+14 MB in 10 minutes,
"~1.8 GB a day") while the Python heap stayed flat (tracemalloc: ~23 MB, numpy arrays
included). Two causes, both measured there:

- Garbage in reference cycles that holds native memory. Every websocket client that leaves
  leaves its connection behind in cycles (viser's per-client handles, asyncio tasks, frames of
  the cancelled coroutines), with its zstd compression context and buffers: native memory
  tracemalloc does not see and Python's collector does not weigh. With 8 clients coming and
  going, 5 to 36 dead connections were alive at once, freed only by the rare full collection
  (4 in 2 minutes); in_use memory rose and fell with them. (A replaced strip is such garbage
  too: ``ElasticStrip`` and its replanning supervisor refer to each other, ~15 MB of native
  Pinocchio data each.) :class:`MemoryKeeper` runs a full collection every second.
- glibc's malloc keeping freed memory per thread. Every thread that allocates gets its own
  arena (up to 8 per core), viser runs callbacks on a pool of up to 32 threads started on
  demand, and an arena keeps the free chunks of its peaks for itself: RSS grew in a step with
  each new arena (6 -> 11 arenas, 7 -> 12 threads in 10 minutes; 18 threads in another run).
  :func:`limit_arenas` caps them at ``ARENAS`` before the threads start, so freed memory is
  reused by every thread (glibc only; elsewhere a no-op). No periodic ``malloc_trim``: it
  lowered RSS between peaks but made it swing by ~10 MB every 10 s (memory given back, then
  taken again), where without it RSS stays at its high-water mark, which no longer rises.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import logging
import threading
import time
from collections.abc import Callable

log = logging.getLogger("estrip.app")

#: glibc's mallopt parameter for the largest number of arenas (malloc.h).
M_ARENA_MAX = -8

#: Arenas the app's threads share: the strip loop and the publisher allocate most; the others
#: (viser's event loop and callback pool, the watchdog) little.
ARENAS = 2


def _libc() -> ctypes.CDLL | None:
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        libc.mallopt.argtypes, libc.mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
        return libc
    except (OSError, AttributeError):  # not glibc
        return None


_LIBC = _libc()


def limit_arenas(arenas: int = ARENAS) -> bool:
    """Cap malloc's arenas (for threads that have none yet: call before starting them)."""
    return _LIBC is not None and _LIBC.mallopt(M_ARENA_MAX, arenas) == 1


#: Seconds between collections. Dead connections pile up at about one a second with 8 clients
#: coming and going, ~1.5 MB each: collected every 10 s, in_use memory swung by ~18 MB and each
#: new peak raised RSS's high-water mark (+7 MB in one step); every second, by ~2 MB.
PERIOD_S = 1.0


class MemoryKeeper:
    """A daemon thread that has a full garbage collection run every ``period_s`` seconds until
    stopped. It holds the GIL while it walks the heap: with the app's startup objects frozen
    (:meth:`start`) that takes 1-4 ms (~0.3 % of the time at one a second). ``collect_s`` adds
    up the time spent [s] over ``runs``.

    Args:
        period_s: seconds between collections.
        call: runs a function on the thread that owns the garbage (viser's event loop): a
            collection runs the finalizers of what it frees there, and a dead connection's
            coroutines, finalized, remove their waiters from the asyncio events they waited on;
            done from this thread that raced with the publisher setting the same event ("deque
            mutated during iteration", twice in a 30-minute soak). None: collect here.
    """

    def __init__(self, period_s: float = PERIOD_S, call: Callable[[Callable[[], None]], object] | None = None):
        self.period_s = period_s
        self._call = call
        self.runs = 0
        self.collect_s = 0.0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="MemoryKeeper", daemon=True)

    def start(self, freeze: bool = True) -> MemoryKeeper:
        """Start the thread. With ``freeze``, everything alive now (the app as built: modules,
        robot, scene, viser's server; ~140 000 objects) is first moved out of the collector's
        sight (``gc.freeze``): a full collection then walks only what came later, in 1-4 ms
        instead of ~100 ms (measured in the soak: a 100 ms pause of every thread every 10 s)."""
        if freeze:
            gc.collect()
            gc.freeze()
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(2.0)

    def _collect(self) -> None:
        t0 = time.perf_counter()
        gc.collect()
        self.collect_s += time.perf_counter() - t0
        self.runs += 1

    def _run(self) -> None:
        while not self._stop.wait(self.period_s):
            if self._call is None:
                self._collect()
                continue
            try:
                self._call(self._collect)
            except RuntimeError:  # the event loop has closed: the server is stopping
                return
        log.debug(
            "memory keeper: %d collections, %.1f ms on average", self.runs, 1e3 * self.collect_s / max(self.runs, 1)
        )
