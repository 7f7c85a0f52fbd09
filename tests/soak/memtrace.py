"""Where a process's memory goes: the Python heap (tracemalloc) against glibc's malloc heap.

A growing RSS has three usual causes, told apart by these figures:

- Python objects kept alive (a list that only grows, a cache without bound): ``traced_mb`` grows
  and :func:`top_growth` names the allocation sites;
- native allocations kept (C/C++ objects of an extension): ``malloc.in_use_mb`` grows while
  ``traced_mb`` is flat;
- malloc keeping freed memory (fragmentation, one arena per thread that ever allocated):
  ``in_use_mb`` is flat, ``free_mb`` and the number of ``heaps`` (arenas) grow.

``mallinfo2`` and ``malloc_info`` are glibc's (2.33+); elsewhere :func:`malloc_stats` is None.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import os
import re
import tempfile
import tracemalloc
from typing import Any

_MB = 1024.0 * 1024.0


class _Mallinfo2(ctypes.Structure):
    _fields_ = [
        (name, ctypes.c_size_t)
        for name in ("arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks", "fsmblks", "uordblks", "fordblks")
    ] + [("keepcost", ctypes.c_size_t)]


def _libc() -> ctypes.CDLL | None:
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        libc.mallinfo2.restype = _Mallinfo2
        return libc
    except (OSError, AttributeError):
        return None


_LIBC = _libc()


def malloc_heaps() -> int | None:
    """How many malloc heaps (the main arena plus one per arena threads were given) exist."""
    if _LIBC is None or not hasattr(_LIBC, "malloc_info"):
        return None
    fd, path = tempfile.mkstemp(prefix="estrip-malloc-info-")
    os.close(fd)
    try:
        _LIBC.fopen.restype = ctypes.c_void_p
        _LIBC.fclose.argtypes = [ctypes.c_void_p]
        _LIBC.malloc_info.argtypes = [ctypes.c_int, ctypes.c_void_p]
        fp = _LIBC.fopen(path.encode(), b"w")
        if not fp:
            return None
        _LIBC.malloc_info(0, fp)
        _LIBC.fclose(fp)
        with open(path) as f:
            return len(re.findall(r"<heap nr=", f.read()))
    finally:
        os.unlink(path)


def malloc_stats() -> dict[str, Any] | None:
    """glibc's view of the heap [MB]: in use, free but kept, mmapped, and the number of heaps."""
    if _LIBC is None:
        return None
    mi = _LIBC.mallinfo2()
    return {
        "in_use_mb": (mi.uordblks + mi.hblkhd) / _MB,  # allocated chunks, mmapped ones included
        "free_mb": mi.fordblks / _MB,  # freed chunks malloc keeps (fragmentation)
        "mmapped_mb": mi.hblkhd / _MB,
        "arena_mb": mi.arena / _MB,  # sbrk'd and arena memory, in use or free
        "heaps": malloc_heaps(),
    }


def os_threads() -> int:
    """Threads of this process (Linux), Python's and native ones."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("Threads:"):
                return int(line.split()[1])
    return -1


def live_objects(names: tuple[str, ...]) -> dict[str, int]:
    """Live objects the garbage collector tracks, of the types named (by class name), and in all;
    ``collections``: full collections so far. Walks the whole heap (tens of milliseconds)."""
    counts = dict.fromkeys(names, 0)
    total = 0
    for obj in gc.get_objects():
        total += 1
        name = type(obj).__name__
        if name in counts:
            counts[name] += 1
    return {**counts, "all": total, "collections": gc.get_stats()[2]["collections"]}


def top_growth(base: tracemalloc.Snapshot, now: tracemalloc.Snapshot, limit: int = 12) -> list[dict[str, Any]]:
    """The allocation sites whose live size grew most from ``base`` to ``now``."""
    filters = [tracemalloc.Filter(False, tracemalloc.__file__), tracemalloc.Filter(False, __file__)]
    stats = now.filter_traces(filters).compare_to(base.filter_traces(filters), "traceback")
    out = []
    for s in sorted(stats, key=lambda s: s.size_diff, reverse=True)[:limit]:
        out.append(
            {
                "size_diff_kb": round(s.size_diff / 1024.0, 1),
                "size_kb": round(s.size / 1024.0, 1),
                "count_diff": s.count_diff,
                "traceback": [f"{f.filename}:{f.lineno}" for f in s.traceback],
            }
        )
    return out
