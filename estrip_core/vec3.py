"""3-vectors as tuples of floats, for the compiled kernels.

Tuples live in registers: no allocation and no reference counting per call, unlike small
arrays (see :mod:`estrip_core.jit`).
"""

from __future__ import annotations

import math

from .jit import jit


@jit
def dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@jit
def sub(a, b):
    """a - b."""
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


@jit
def axpy(s, a, b):
    """s a + b."""
    return (s * a[0] + b[0], s * a[1] + b[1], s * a[2] + b[2])


@jit
def clip01(x):
    return min(max(x, 0.0), 1.0)


@jit
def unit(v, fallback):
    """v / |v|, or ``fallback`` when |v| <= 1e-12."""
    n = math.sqrt(dot(v, v))
    if n > 1e-12:
        return (v[0] / n, v[1] / n, v[2] / n)
    return fallback


@jit
def row(A, k):
    """Row k of an (N, 3) array."""
    return (A[k, 0], A[k, 1], A[k, 2])


@jit
def at(A, c, s):
    """Entry (c, s) of an (n, S, 3) array."""
    return (A[c, s, 0], A[c, s, 1], A[c, s, 2])
