"""The decorator of the compiled kernels (numba), and where their compiled code is kept.

The hot path of a strip update is many small geometric problems (a few thousand segment-obstacle
pairs, a few hundred bubbles, a few dozen self-collision pairs, per update); in numpy each is a
chain of array calls whose fixed cost (~1-5 us each) dominated the arithmetic: the measured
update was 2.2 ms for 32 configurations x 8 obstacles, ~1300 Python-level calls per update, with
a flat profile. Compiled loops over the pairs do the same arithmetic without that overhead.

- ``cache=True``: compiled code is kept on disk, so only the first run on a machine pays the
  compilation (~7 s for all kernels on the 2-core CI machine), not every process. numba refuses
  to import a cached function when it has no writable directory for it (a read-only install
  run by a user without a home, as in a container), so :func:`_cache_dir` finds one first.
- ``nogil=True``: the kernels release the GIL, so the app's server thread runs meanwhile.
- ``error_model="numpy"``: a division by zero gives inf/nan as in numpy instead of raising;
  every kernel guards its divisions, and a NaN input yields NaN distances, never an exception.
- no ``fastmath``: IEEE semantics (inf and NaN comparisons) are part of the certificates.

Inside kernels, helpers take tuples and scalars rather than arrays where they are called per
element: every array argument costs reference counting per call (measured 1.7x on the
clearance kernel), which neither LLVM nor ``inline="always"`` removed.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numba


def _writable(directory: Path) -> bool:
    try:
        directory.mkdir(parents=True, exist_ok=True)
        tempfile.TemporaryFile(dir=directory).close()
    except OSError:
        return False
    return True


def _cache_dir() -> bool:
    """Make sure numba has a writable cache directory; False when there is none at all.

    numba uses ``NUMBA_CACHE_DIR`` when set, else the ``__pycache__`` beside the sources. When
    that is not writable (an installed package), the kernels go to the user's cache directory,
    or to a per-user directory under the system's temporary directory.
    """
    if numba.config.CACHE_DIR or _writable(Path(__file__).parent / "__pycache__"):
        return True
    user = "estrip-numba-" + str(os.getuid() if hasattr(os, "getuid") else "user")
    candidates = [Path(tempfile.gettempdir()) / user]
    cache_home = os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache")
    if os.path.isabs(cache_home):
        candidates.insert(0, Path(cache_home) / "estrip" / "numba")
    for directory in candidates:
        if _writable(directory):
            numba.config.CACHE_DIR = str(directory)
            return True
    return False  # compile in every process: slower to start, the same results


_CACHE = _cache_dir()

jit = numba.njit(cache=_CACHE, nogil=True, error_model="numpy")
#: For small helpers taking many arrays: inlined into the caller by numba itself.
jit_inline = numba.njit(cache=_CACHE, nogil=True, error_model="numpy", inline="always")
