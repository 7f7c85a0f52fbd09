"""Distances between a convex body and an obstacle primitive, by GJK, as proven lower bounds.

The exact level of the certificate (:mod:`estrip_core.exact`) needs the distance between a
robot body's convex hull (a vertex set) and a sphere, box, capsule or cylinder, for a few dozen
(configuration, body) entries per update. GJK (Gilbert, Johnson, Keerthi 1988) finds it from
support points of the Minkowski difference C = body - obstacle: its iterate v (the point of the
current simplex nearest the origin) bounds the distance from above, and every support point
w = s_C(-v) bounds it from below, since every point c of C has ``c . v >= w . v``, so
``|c| >= (w . v) / |v|``. The kernel returns the best such lower bound: sound whether or not the
iteration converged, and within ``tol`` of the distance when it did.
"""

from __future__ import annotations

import math

import numpy as np

from .jit import jit
from .obstacles import _HALF, _HALF_LENGTH, _KIND, _RADIUS, BOX, CAPSULE, SPHERE
from .vec3 import dot, sub

#: GJK iterations at most (polytope-primitive pairs converge in a handful).
ITERATIONS = 32


@jit
def _scale(s, a):
    return (s * a[0], s * a[1], s * a[2])


@jit
def _add(a, b):
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


@jit
def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


@jit
def _core_radius(ob):
    """The radius GJK leaves out of obstacle ``ob``: a sphere is its centre grown by its radius
    and a capsule its segment, so GJK runs on the point or segment (:func:`_obstacle_support`),
    whose support has no curvature, and the radius is subtracted from its bound after (the
    distance to a convex set grown by r is the distance to the set minus r). On the ball itself
    GJK converged only linearly, near a face of the body ten and more iterations."""
    kind = int(ob[_KIND])
    return ob[_RADIUS] if kind == SPHERE or kind == CAPSULE else 0.0


@jit
def _obstacle_support(ob, d):
    """The point of obstacle ``ob`` (a packed row as a tuple) farthest along world direction d;
    of a sphere or capsule, of its core (the centre, the segment: see :func:`_core_radius`)."""
    kind = int(ob[_KIND])
    c = (ob[0], ob[1], ob[2])
    if kind == SPHERE:
        return c
    # the direction in the obstacle's frame: R^T d (R row-major in columns 3..11)
    l0 = ob[3] * d[0] + ob[6] * d[1] + ob[9] * d[2]
    l1 = ob[4] * d[0] + ob[7] * d[1] + ob[10] * d[2]
    l2 = ob[5] * d[0] + ob[8] * d[1] + ob[11] * d[2]
    if kind == BOX:
        p = (
            ob[_HALF] if l0 >= 0.0 else -ob[_HALF],
            ob[_HALF + 1] if l1 >= 0.0 else -ob[_HALF + 1],
            ob[_HALF + 2] if l2 >= 0.0 else -ob[_HALF + 2],
        )
    elif kind == CAPSULE:
        p = (0.0, 0.0, ob[_HALF_LENGTH] if l2 >= 0.0 else -ob[_HALF_LENGTH])
    else:  # CYLINDER
        rho = math.sqrt(l0 * l0 + l1 * l1)
        r = ob[_RADIUS]
        p = (
            r * l0 / rho if rho > 1e-300 else 0.0,
            r * l1 / rho if rho > 1e-300 else 0.0,
            ob[_HALF_LENGTH] if l2 >= 0.0 else -ob[_HALF_LENGTH],
        )
    world = (
        ob[3] * p[0] + ob[4] * p[1] + ob[5] * p[2],
        ob[6] * p[0] + ob[7] * p[1] + ob[8] * p[2],
        ob[9] * p[0] + ob[10] * p[1] + ob[11] * p[2],
    )
    return _add(c, world)


@jit
def _farthest(V, graph, first, last, start, l0, l1, l2):
    """The index of the vertex of V[first:last] farthest along body-frame direction (l0, l1, l2).

    Over the hull's vertex graph (``graph`` = (adj_off, adj, axes): CSR over V's rows and each
    body's extreme vertices along the six axis directions, :func:`estrip_core.exact.body_graph`)
    by steepest ascent from vertex ``start`` (-1: the extreme vertex along the axis nearest the
    direction): on a convex polytope whose every vertex is a hull vertex, a vertex no neighbour
    improves on is a maximum of any linear function (the directions into the body from it are
    spanned by its edges), so a few steps from a near vertex replace a scan of them all. A body
    without a graph (a box's eight corners, or a graph that failed its check) is scanned.
    """
    adj_off, adj, axes = graph
    if adj_off[first] == adj_off[last]:
        best, k_best = -np.inf, first
        for k in range(first, last):
            s = V[k, 0] * l0 + V[k, 1] * l1 + V[k, 2] * l2
            if s > best:
                best, k_best = s, k
        return k_best
    k = start
    if k < 0:
        a0, a1, a2 = abs(l0), abs(l1), abs(l2)
        if a0 >= a1 and a0 >= a2:
            k = axes[first, 0 if l0 >= 0.0 else 1]
        elif a1 >= a2:
            k = axes[first, 2 if l1 >= 0.0 else 3]
        else:
            k = axes[first, 4 if l2 >= 0.0 else 5]
    best = V[k, 0] * l0 + V[k, 1] * l1 + V[k, 2] * l2
    while True:
        k_next = k
        for e in range(adj_off[k], adj_off[k + 1]):
            m = adj[e]
            s = V[m, 0] * l0 + V[m, 1] * l1 + V[m, 2] * l2
            if s > best:
                best, k_next = s, m
        if k_next == k:
            return k
        k = k_next


@jit
def _body_support(V, graph, first, last, start, R, t, d):
    """The vertex of V[first:last] (body frame), placed by rotation R (3x3 array) and
    translation t, farthest along world direction d (in the world), and its index (the next
    search's start; ``start`` -1: none, see :func:`_farthest`)."""
    l0 = R[0, 0] * d[0] + R[1, 0] * d[1] + R[2, 0] * d[2]
    l1 = R[0, 1] * d[0] + R[1, 1] * d[1] + R[2, 1] * d[2]
    l2 = R[0, 2] * d[0] + R[1, 2] * d[1] + R[2, 2] * d[2]
    k_best = _farthest(V, graph, first, last, start, l0, l1, l2)
    v = (V[k_best, 0], V[k_best, 1], V[k_best, 2])
    point = (
        R[0, 0] * v[0] + R[0, 1] * v[1] + R[0, 2] * v[2] + t[0],
        R[1, 0] * v[0] + R[1, 1] * v[1] + R[1, 2] * v[2] + t[1],
        R[2, 0] * v[0] + R[2, 1] * v[1] + R[2, 2] * v[2] + t[2],
    )
    return point, k_best


@jit
def _closest_segment(S, n):
    """The point of segment S[0], S[1] nearest the origin; keeps in S only the vertices it needs.
    Returns (point, count)."""
    a, b = (S[0, 0], S[0, 1], S[0, 2]), (S[1, 0], S[1, 1], S[1, 2])
    ab = sub(b, a)
    L2 = dot(ab, ab)
    t = -dot(a, ab) / L2 if L2 > 1e-300 else 0.0
    if t <= 0.0:
        return a, 1
    if t >= 1.0:
        for x in range(3):
            S[0, x] = S[1, x]
        return b, 1
    return _add(a, _scale(t, ab)), 2


@jit
def _closest_triangle(S):
    """The point of triangle S[0..2] nearest the origin (Ericson 5.1.5, p the origin); keeps in
    S only the vertices of the feature it lies on. Returns (point, count)."""
    a = (S[0, 0], S[0, 1], S[0, 2])
    b = (S[1, 0], S[1, 1], S[1, 2])
    c = (S[2, 0], S[2, 1], S[2, 2])
    ab, ac, ap = sub(b, a), sub(c, a), _scale(-1.0, a)
    d1, d2 = dot(ab, ap), dot(ac, ap)
    if d1 <= 0.0 and d2 <= 0.0:
        return a, 1
    bp = _scale(-1.0, b)
    d3, d4 = dot(ab, bp), dot(ac, bp)
    if d3 >= 0.0 and d4 <= d3:
        for x in range(3):
            S[0, x] = b[x]
        return b, 1
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        v = d1 / (d1 - d3)
        return _add(a, _scale(v, ab)), 2  # edge ab: S[0], S[1]
    cp = _scale(-1.0, c)
    d5, d6 = dot(ab, cp), dot(ac, cp)
    if d6 >= 0.0 and d5 <= d6:
        for x in range(3):
            S[0, x] = c[x]
        return c, 1
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        w = d2 / (d2 - d6)
        for x in range(3):
            S[1, x] = c[x]
        return _add(a, _scale(w, ac)), 2  # edge ac
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:
        w = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        for x in range(3):
            S[0, x] = b[x]
            S[1, x] = c[x]
        return _add(b, _scale(w, sub(c, b))), 2  # edge bc
    denom = 1.0 / (va + vb + vc)
    v, w = vb * denom, vc * denom
    return _add(a, _add(_scale(v, ab), _scale(w, ac))), 3


@jit
def _outside(p, q, r, s):
    """Whether the origin and point s lie on opposite sides of plane (p, q, r) (or the origin on it)."""
    n = _cross(sub(q, p), sub(r, p))
    side_o = -dot(n, p)
    side_s = dot(n, sub(s, p))
    return side_o * side_s <= 0.0


@jit
def _closest_tetrahedron(S, T):
    """The point of tetrahedron S[0..3] nearest the origin; keeps in S the vertices of the
    feature it lies on (T: scratch). Returns (point, count); count 4: the origin is inside."""
    pts = (
        (S[0, 0], S[0, 1], S[0, 2]),
        (S[1, 0], S[1, 1], S[1, 2]),
        (S[2, 0], S[2, 1], S[2, 2]),
        (S[3, 0], S[3, 1], S[3, 2]),
    )
    best, best_d2, best_n = (0.0, 0.0, 0.0), np.inf, 4
    faces = ((0, 1, 2, 3), (0, 1, 3, 2), (0, 2, 3, 1), (1, 2, 3, 0))
    for f in faces:
        p, q, r, s = pts[f[0]], pts[f[1]], pts[f[2]], pts[f[3]]
        if not _outside(p, q, r, s):
            continue
        for x in range(3):
            T[0, x], T[1, x], T[2, x] = p[x], q[x], r[x]
        point, count = _closest_triangle(T)
        d2 = dot(point, point)
        if d2 < best_d2:
            best_d2, best, best_n = d2, point, count
            for k in range(count):
                for x in range(3):
                    T[3 + k, x] = T[k, x]
    if best_n == 4:
        return best, 4
    for k in range(best_n):
        for x in range(3):
            S[k, x] = T[3 + k, x]
    return best, best_n


@jit
def _swept_support(V, graph, first, last, k1, k2, R1, t1, R2, t2, two, d):
    """The support point along d of the body placed by (R1, t1), or, when ``two``, of the
    convex hull of the body at both placements (the farther of the two support points); with
    the two placements' support vertices (k1, k2: the next search's starts)."""
    a, k1 = _body_support(V, graph, first, last, k1, R1, t1, d)
    if not two:
        return a, k1, k2
    b, k2 = _body_support(V, graph, first, last, k2, R2, t2, d)
    return (b if dot(b, d) > dot(a, d) else a), k1, k2


@jit
def _lower_bound(V, graph, first, last, R1, t1, R2, t2, two, ob, tol):
    """GJK between the body (at one placement, or the hull of two: see :func:`_swept_support`)
    and obstacle ``ob``'s core: the best separating-plane lower bound of its iterations, less
    the core's radius (:func:`_core_radius`), and 0 where they touch or overlap."""
    return max(_core_lower_bound(V, graph, first, last, R1, t1, R2, t2, two, ob, tol) - _core_radius(ob), 0.0)


@jit
def _core_lower_bound(V, graph, first, last, R1, t1, R2, t2, two, ob, tol):
    """:func:`_lower_bound` before the core's radius is subtracted."""
    S = np.empty((4, 3))
    T = np.empty((6, 3))
    c = (ob[0], ob[1], ob[2])
    d0 = sub(t1, c) if not two else sub(_scale(0.5, _add(t1, t2)), c)
    if dot(d0, d0) < 1e-24:
        d0 = (1.0, 0.0, 0.0)
    p, k1, k2 = _swept_support(V, graph, first, last, -1, -1, R1, t1, R2, t2, two, _scale(-1.0, d0))
    w = sub(p, _obstacle_support(ob, d0))
    for x in range(3):
        S[0, x] = w[x]
    n = 1
    v = w
    lower = 0.0
    for _ in range(ITERATIONS):
        if dot(v, v) < 1e-24:
            return 0.0
        p, k1, k2 = _swept_support(V, graph, first, last, k1, k2, R1, t1, R2, t2, two, _scale(-1.0, v))
        v, n, lower, done = _iteration(S, T, n, v, sub(p, _obstacle_support(ob, v)), lower, tol)
        if done:
            return lower
    return lower


@jit
def _iteration(S, T, n, v, w, lower, tol):
    """One GJK iteration, given the support point w of the difference body along -v (v: the
    iterate, nonzero): the separating-plane bound ``(v . w) / |v|`` raises ``lower``; then either
    the gap ``|v| - lower`` is within ``tol`` (done: ``lower`` is the answer), or w joins the
    simplex S[:n], which is reduced to the face nearest the origin (the next iterate), or the
    simplex holds the origin (done: they touch, lower 0). Returns (v, n, lower, done)."""
    vn = math.sqrt(dot(v, v))
    bound = dot(v, w) / vn
    if bound > lower:
        lower = bound
    if vn - lower <= tol:
        return v, n, lower, True
    for x in range(3):
        S[n, x] = w[x]
    n += 1
    if n == 2:
        v, n = _closest_segment(S, n)
    elif n == 3:
        v, n = _closest_triangle(S)
    else:
        v, n = _closest_tetrahedron(S, T)
        if n == 4:
            return v, n, 0.0, True
    return v, n, lower, False


@jit
def _pair_support(V, graph, a0, a1, ka, Ra, ta, b0, b1, kb, Rb, tb, d):
    """The support point along d of the difference body A - body B (A: V[a0:a1] placed by Ra, ta;
    B: V[b0:b1] placed by Rb, tb): A's along d less B's along -d; with their support vertices
    (ka, kb: the next search's starts)."""
    a, ka = _body_support(V, graph, a0, a1, ka, Ra, ta, d)
    b, kb = _body_support(V, graph, b0, b1, kb, Rb, tb, _scale(-1.0, d))
    return sub(a, b), ka, kb


@jit
def body_pair_lower_bound(V, graph, a0, a1, Ra, ta, b0, b1, Rb, tb, tol):
    """A lower bound [m] on the distance between the convex hulls of V[a0:a1] (placed by Ra, ta)
    and of V[b0:b1] (placed by Rb, tb), both given in their joints' frames (``graph``: their
    vertex graphs, :func:`estrip_core.exact.body_graph`): GJK on their difference, the best
    separating-plane bound of its iterations (within ``tol`` of the distance when they
    converge), 0 when the two touch or overlap. The self-collision pairs' exact level
    (:mod:`estrip_core.selfcollision`)."""
    S = np.empty((4, 3))
    T = np.empty((6, 3))
    d0 = sub(ta, tb)
    if dot(d0, d0) < 1e-24:
        d0 = (1.0, 0.0, 0.0)
    v, ka, kb = _pair_support(V, graph, a0, a1, -1, Ra, ta, b0, b1, -1, Rb, tb, _scale(-1.0, d0))
    for x in range(3):
        S[0, x] = v[x]
    n = 1
    lower = 0.0
    for _ in range(ITERATIONS):
        if dot(v, v) < 1e-24:
            return 0.0
        w, ka, kb = _pair_support(V, graph, a0, a1, ka, Ra, ta, b0, b1, kb, Rb, tb, _scale(-1.0, v))
        v, n, lower, done = _iteration(S, T, n, v, w, lower, tol)
        if done:
            return lower
    return lower


@jit
def body_obstacle_lower_bound(V, graph, first, last, R, t, ob, tol):
    """A lower bound [m] on the distance between the convex hull of V[first:last] (body frame,
    placed by R, t; ``graph``: its vertex graph) and obstacle ``ob`` (a packed row tuple;
    sphere, box, capsule or cylinder): the best separating-plane bound of GJK's iterations,
    within ``tol`` of the distance when they converge; 0 when the two touch or overlap."""
    return _lower_bound(V, graph, first, last, R, t, R, t, False, ob, tol)


@jit
def swept_obstacle_lower_bound(V, graph, first, last, R1, t1, R2, t2, ob, tol):
    """As :func:`body_obstacle_lower_bound`, for the convex hull of the body's hull vertices at
    two placements (R1, t1) and (R2, t2): the hull every chord between a vertex's two positions
    lies in (:mod:`estrip_core.swept`)."""
    return _lower_bound(V, graph, first, last, R1, t1, R2, t2, True, ob, tol)
