"""Small symmetric positive-definite solves, compiled: the Cholesky factor and its substitutions.

The servo (:mod:`estrip_core.nullspace`) and the implicit force step
(:func:`estrip_core.forces.potentials_and_step`) solve a 9 x 9 joint-space inertia and a 6 x 6 task
inertia per configuration, tens of times an update. At that size the arithmetic is cheap and
what costs is latency: a division takes ~15 cycles and each substitution is one dependent chain.
So the factor keeps the reciprocals of its diagonal (one division per row, every other one a
multiplication), and :func:`forward` solves many right-hand sides at once with the right-hand
sides innermost (independent chains the CPU overlaps), instead of one substitution per column.
Rounding differs from dividing by the diagonal by an ulp per operation; no ``fastmath``.
"""

from __future__ import annotations

import math

from .jit import jit


@jit
def factor(M, L, dinv):
    """``M = L L^T`` for the symmetric M (k, k), read from its lower triangle, into the lower
    triangle of L (k, k), with ``dinv[i] = 1 / L[i, i]`` (k,). L may be M itself (each element
    of M is read before its place in L is written). Returns False where M is not positive
    definite (a NaN included)."""
    k = M.shape[0]
    for i in range(k):
        for j in range(i + 1):
            s = M[i, j]
            for m in range(j):
                s -= L[i, m] * L[j, m]
            if i == j:
                if not s > 0.0:
                    return False
                L[i, i] = math.sqrt(s)
                dinv[i] = 1.0 / L[i, i]
            else:
                L[i, j] = s * dinv[j]
    return True


@jit
def forward(L, dinv, B):
    """``B <- L^-1 B`` in place for a factor of :func:`factor` and B (k, r): all r right-hand
    sides at once."""
    k, r = B.shape
    for i in range(k):
        for p in range(i):
            lip = L[i, p]
            for j in range(r):
                B[i, j] -= lip * B[p, j]
        d = dinv[i]
        for j in range(r):
            B[i, j] *= d


@jit
def forward_vector(L, dinv, b):
    """``b <- L^-1 b`` in place, b (k,)."""
    k = b.shape[0]
    for i in range(k):
        s = b[i]
        for p in range(i):
            s -= L[i, p] * b[p]
        b[i] = s * dinv[i]


@jit
def backward_vector(L, dinv, b):
    """``b <- L^-T b`` in place, b (k,)."""
    k = b.shape[0]
    for i in range(k - 1, -1, -1):
        s = b[i]
        for p in range(i + 1, k):
            s -= L[p, i] * b[p]
        b[i] = s * dinv[i]


@jit
def solve_vector(L, dinv, b):
    """``b <- (L L^T)^-1 b`` in place, b (k,)."""
    forward_vector(L, dinv, b)
    backward_vector(L, dinv, b)
