"""Closest points of pairs of primitives, on 3-tuples, for the compiled kernels.

Segment-segment (Ericson, Real-Time Collision Detection, 5.1.9), point-triangle (5.1.5),
segment-triangle and segment-box (outside the box). Degenerate inputs (a point for a segment, a
zero-area triangle) are handled.
"""

from __future__ import annotations

import math

import numpy as np

from .jit import jit
from .vec3 import axpy, clip01, dot, sub


@jit
def segment_segment(a, b, c, d):
    """Parameters (s on [a, b], t on [c, d]) of the closest pair (Ericson 5.1.9)."""
    d1, d2, r = sub(b, a), sub(d, c), sub(a, c)
    A, E, F = dot(d1, d1), dot(d2, d2), dot(d2, r)
    eps = 1e-15
    if A <= eps and E <= eps:
        return 0.0, 0.0
    if A <= eps:  # a point: the closest point of the other segment to it
        return 0.0, clip01(F / E)
    C = dot(d1, r)
    if E <= eps:
        return clip01(-C / A), 0.0
    B = dot(d1, d2)
    denom = A * E - B * B
    s = clip01((B * F - C * E) / denom) if denom > eps * max(A * E, eps) else 0.0
    t = (B * s + F) / E
    if t < 0.0:
        return clip01(-C / A), 0.0
    if t > 1.0:
        return clip01((B - C) / A), 1.0
    return s, t


@jit
def _point_segment(p, a, b):
    """Closest point of the segment [a, b] to p."""
    ab = sub(b, a)
    L2 = dot(ab, ab)
    t = clip01(dot(sub(p, a), ab) / L2) if L2 > 1e-30 else 0.0
    return axpy(t, ab, a)


@jit
def closest_on_triangle(p, a, b, c):
    """Closest point of the triangle abc to p (Ericson 5.1.5); degenerate triangles fall back to
    their edges."""
    ab, ac, ap = sub(b, a), sub(c, a), sub(p, a)
    d1, d2 = dot(ab, ap), dot(ac, ap)
    if d1 <= 0.0 and d2 <= 0.0:
        return a
    bp = sub(p, b)
    d3, d4 = dot(ab, bp), dot(ac, bp)
    if d3 >= 0.0 and d4 <= d3:
        return b
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0 and d1 - d3 > 0.0:
        return axpy(d1 / (d1 - d3), ab, a)
    cp = sub(p, c)
    d5, d6 = dot(ab, cp), dot(ac, cp)
    if d6 >= 0.0 and d5 <= d6:
        return c
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0 and d2 - d6 > 0.0:
        return axpy(d2 / (d2 - d6), ac, a)
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and d4 - d3 >= 0.0 and d5 - d6 >= 0.0 and (d4 - d3) + (d5 - d6) > 0.0:
        return axpy((d4 - d3) / ((d4 - d3) + (d5 - d6)), sub(c, b), b)
    total = va + vb + vc
    if total > 0.0:  # inside the face
        v, w = vb / total, vc / total
        return axpy(w, ac, axpy(v, ab, a))
    # A degenerate (zero-area) triangle: its nearest edge.
    best, best_d = a, np.inf
    for e0, e1 in ((a, b), (b, c), (c, a)):
        x = _point_segment(p, e0, e1)
        d = dot(sub(p, x), sub(p, x))
        if d < best_d:
            best, best_d = x, d
    return best


@jit
def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


@jit
def _segment_crosses(p, d, a, b, c):
    """Parameter in [0, 1] where p + t d crosses the triangle abc, or -1 (Moller-Trumbore)."""
    e1, e2 = sub(b, a), sub(c, a)
    h = _cross(d, e2)
    det = dot(e1, h)
    if abs(det) < 1e-300:  # parallel: the edges and the ends cover every contact
        return -1.0
    inv = 1.0 / det
    s = sub(p, a)
    u = dot(s, h) * inv
    if u < 0.0 or u > 1.0:
        return -1.0
    qv = _cross(s, e1)
    v = dot(d, qv) * inv
    if v < 0.0 or u + v > 1.0:
        return -1.0
    t = dot(e2, qv) * inv
    return t if 0.0 <= t <= 1.0 else -1.0


@jit
def segment_triangle(p, q, a, b, c):
    """(distance, segment parameter t, closest point on the triangle) of the segment [p, q] and
    the triangle abc: zero where the segment crosses it, else the nearest of its two ends against
    the face and the segment against the three edges (where the minimum of a convex distance
    must lie)."""
    d = sub(q, p)
    t = _segment_crosses(p, d, a, b, c)
    if t >= 0.0:
        return 0.0, t, axpy(t, d, p)
    best, best_t, best_x = np.inf, 0.0, a
    for s in (0.0, 1.0):
        e = axpy(s, d, p)
        x = closest_on_triangle(e, a, b, c)
        dist = math.sqrt(dot(sub(e, x), sub(e, x)))
        if dist < best:
            best, best_t, best_x = dist, s, x
    for e0, e1 in ((a, b), (b, c), (c, a)):
        s, u = segment_segment(p, q, e0, e1)
        e, x = axpy(s, d, p), axpy(u, sub(e1, e0), e0)
        dist = math.sqrt(dot(sub(e, x), sub(e, x)))
        if dist < best:
            best, best_t, best_x = dist, s, x
    return best, best_t, best_x


@jit
def box_slope(qa, ab, h, t):
    """Half the derivative of D(t) = |q(t) - clamp(q(t), -h, h)|^2, q(t) = qa + t ab: the squared
    distance of the segment's point to the box [-h, h] (zero inside). D is convex and C^1, and
    its derivative is linear between the parameters where q(t) crosses a face plane."""
    g = 0.0
    for i in range(3):
        q = qa[i] + t * ab[i]
        g += ab[i] * (q - min(max(q, -h[i]), h[i]))
    return g


@jit
def segment_box_t(qa, ab, h):
    """Segment parameter of the minimum of D (see :func:`box_slope`), exactly, from at most
    eight slopes: the root of the non-decreasing, piecewise linear D' lies between the last
    face-plane crossing where D' <= 0 and the first where it is > 0, where D' is linear. The
    closest point to the box wherever the segment stays outside it; where it reaches the box,
    D's minimum is 0 and says nothing of how deep the segment goes."""
    g_lo, g_hi = box_slope(qa, ab, h, 0.0), box_slope(qa, ab, h, 1.0)
    if g_lo >= 0.0:
        return 0.0
    if g_hi <= 0.0:
        return 1.0
    lo, hi = 0.0, 1.0
    for i in range(3):
        if abs(ab[i]) <= 1e-15:
            continue
        for side in (-1.0, 1.0):
            b = (side * h[i] - qa[i]) / ab[i]
            if lo < b < hi:
                g = box_slope(qa, ab, h, b)
                if g <= 0.0:
                    lo, g_lo = b, g
                else:
                    hi, g_hi = b, g
    return lo - g_lo * (hi - lo) / (g_hi - g_lo)


@jit
def segment_box_distance(qa, qb, lo, hi):
    """Distance of the segment [qa, qb] to the axis-aligned box [lo, hi] (0 where they meet)."""
    h = (0.5 * (hi[0] - lo[0]), 0.5 * (hi[1] - lo[1]), 0.5 * (hi[2] - lo[2]))
    pa = (qa[0] - 0.5 * (lo[0] + hi[0]), qa[1] - 0.5 * (lo[1] + hi[1]), qa[2] - 0.5 * (lo[2] + hi[2]))
    ab = sub(qb, qa)
    t = segment_box_t(pa, ab, h)
    s = 0.0
    for i in range(3):
        q = pa[i] + t * ab[i]
        e = q - min(max(q, -h[i]), h[i])
        s += e * e
    return math.sqrt(s)
