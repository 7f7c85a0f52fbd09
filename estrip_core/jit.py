"""The decorator of the compiled kernels (numba).

The hot path of a strip update is many small geometric problems (a few thousand segment-obstacle
pairs, a few hundred bubbles, a few dozen self-collision pairs, per update); in numpy each is a
chain of array calls whose fixed cost (~1-5 us each) dominated the arithmetic: the measured
update was 2.2 ms for 32 configurations x 8 obstacles, ~1300 Python-level calls per update, with
a flat profile. Compiled loops over the pairs do the same arithmetic without that overhead.

- ``cache=True``: compiled code is stored beside the sources (or in ``NUMBA_CACHE_DIR``), so
  only the first run on a machine pays the compilation (seconds), not every process.
- ``nogil=True``: the kernels release the GIL, so the app's server thread runs meanwhile.
- ``error_model="numpy"``: a division by zero gives inf/nan as in numpy instead of raising;
  every kernel guards its divisions, and a NaN input yields NaN distances, never an exception.
- no ``fastmath``: IEEE semantics (inf and NaN comparisons) are part of the certificates.
"""

from __future__ import annotations

import numba

jit = numba.njit(cache=True, nogil=True, error_model="numpy")
#: For small helpers taking many arrays: inlined into the caller by numba itself, as passing
#: each array costs a few words and LLVM does not always inline across compiled functions.
jit_inline = numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
