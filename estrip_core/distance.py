"""Batched signed distances from points and segments to every obstacle (paper §2.3).

Every query is resolved against every obstacle in each obstacle's frame by compiled kernels
(numba, see :mod:`estrip_core.jit`): a strip update asks for a few thousand pairs, and numpy's
per-call overhead over the handful of shape cases cost more than the arithmetic (measured:
~0.3 ms per update for 32 configurations x 8 obstacles in numpy, ~0.03 ms compiled).
Distances are *signed*: negative inside an obstacle (then the magnitude is the penetration depth
of a point). ``normal`` is the unit gradient of the distance, pointing from the obstacle towards
the query, and ``closest`` the nearest obstacle surface point.

Segments against spheres and capsules use closed forms; against boxes and cylinders the
distance along the segment is a convex function of the segment parameter (the signed distance
to a convex set is convex). Where the segment stays outside, the minimum is the root of the
slope of the squared distance, which is continuous and non-decreasing: for boxes in closed form
(that slope is piecewise linear), for cylinders by regula falsi (~7x faster than the
golden-section search it replaced). Where a segment reaches a box, its minimum is found exactly
among a few candidate parameters; a cylinder's by golden-section search.

Meshes and point clouds are queried through their bounding volume hierarchies
(:mod:`estrip_core.bvh`): exact primitive distances, with a relative tolerance that makes every
value a lower bound within ``1 + tol`` of the true one. A mesh is its triangle *surface* (as the
judge, ``tools/check_result.py``, reads it): the distance is unsigned, so a body wholly inside a
closed mesh is not detected (a certified strip cannot move into one; only a mesh placed over a
body can). A point cloud is the union of balls of ``POINT_RADIUS_FACTOR * radius`` around its
points, so its distance is signed like the primitives'.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .bvh import point_bound, segment_bound
from .closest import segment_box_t, segment_segment
from .jit import jit, jit_inline
from .obstacles import (
    _BOUND,
    _HALF,
    _HALF_LENGTH,
    _KIND,
    _NODE0,
    _PRIM0,
    _RADIUS,
    _STRIDE,
    BOX,
    CAPSULE,
    MESH,
    SPHERE,
    ObstacleSet,
)
from .vec3 import at, axpy, clip01, dot, row, sub, unit

_GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0
#: Golden-section iterations: the bracket shrinks to 0.618**40 ~ 4e-9 of the segment length.
SEGMENT_ITERATIONS = 40
#: Outside a cylinder: the bracket of the segment parameter [fraction of the segment] at which
#: the root of the squared distance's slope is taken (the distance is then within this fraction
#: of the segment's length of the minimum, as the golden-section bracket), and the most rounds.
CYLINDER_BRACKET = 1e-9
CYLINDER_ROUNDS = 60
#: Relative tolerance of mesh and point-cloud distances (:mod:`estrip_core.bvh`): a bubble
#: radius is at least 1 / (1 + tol) of the true clearance (6 mm lost at 10 cm), a segment
#: distance (forces, reported clearance) likewise with its own tolerance.
CLEARANCE_TOLERANCE = 1.0 / 16.0
SEGMENT_TOLERANCE = 1.0 / 16.0


@dataclass(frozen=True)
class Distances:
    """Signed distances of N queries to M obstacles.

    Attributes:
        distance: signed distance [m], shape (N, M) (+inf where there is no obstacle).
        closest: nearest point on each obstacle's surface [m], shape (N, M, 3).
        normal: unit direction from the obstacle towards the query, shape (N, M, 3).
        t: for segment queries, the parameter in [0, 1] of the query's closest point, shape (N, M).
        point: for segment queries, that closest point on the segment [m], shape (N, M, 3).
    """

    distance: np.ndarray
    closest: np.ndarray
    normal: np.ndarray
    t: np.ndarray | None = None
    point: np.ndarray | None = None


@jit
def _obstacle(obs, m):
    """Row m of a packed world's obstacle rows as a tuple: helpers take it by value (no array
    reference counts per call, measured 1.7x faster than passing the array and the index)."""
    return (
        obs[m, 0], obs[m, 1], obs[m, 2], obs[m, 3], obs[m, 4], obs[m, 5], obs[m, 6], obs[m, 7], obs[m, 8], obs[m, 9],
        obs[m, 10], obs[m, 11], obs[m, 12], obs[m, 13], obs[m, 14], obs[m, 15], obs[m, 16], obs[m, 17], obs[m, 18],
    )  # fmt: skip


@jit
def _to_local_dir(ob, v):
    """R^T v for the obstacle ``ob`` (a row of :attr:`ObstacleSet.packed`, see :func:`_obstacle`)."""
    return (
        ob[3] * v[0] + ob[6] * v[1] + ob[9] * v[2],
        ob[4] * v[0] + ob[7] * v[1] + ob[10] * v[2],
        ob[5] * v[0] + ob[8] * v[1] + ob[11] * v[2],
    )


@jit
def _to_local(ob, x):
    """R^T (x - c): the point x in the obstacle's frame."""
    return _to_local_dir(ob, (x[0] - ob[0], x[1] - ob[1], x[2] - ob[2]))


@jit
def _rotate(ob, v):
    """R v."""
    return (
        ob[3] * v[0] + ob[4] * v[1] + ob[5] * v[2],
        ob[6] * v[0] + ob[7] * v[1] + ob[8] * v[2],
        ob[9] * v[0] + ob[10] * v[1] + ob[11] * v[2],
    )


@jit
def _segment_segment_kernel(a, b, c, d, s, t):
    for k in range(a.shape[0]):
        s[k], t[k] = segment_segment(row(a, k), row(b, k), row(c, k), row(d, k))


def segment_segment_params(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Parameters (s on [a, b], t on [c, d]) of the closest pair between two segments.

    Ericson, Real-Time Collision Detection, 5.1.9; degenerate (point) segments handled. All
    arrays broadcast to (..., 3); returns two arrays of shape (...,) in [0, 1].
    """
    a, b, c, d = np.broadcast_arrays(*(np.asarray(x, dtype=np.float64) for x in (a, b, c, d)))
    shape = a.shape[:-1]
    fa, fb, fc, fd = (np.ascontiguousarray(x.reshape(-1, 3)) for x in (a, b, c, d))
    s, t = np.empty(len(fa)), np.empty(len(fa))
    _segment_segment_kernel(fa, fb, fc, fd, s, t)
    return s.reshape(shape), t.reshape(shape)


# -- signed distance of a local point to one primitive -------------------------------------------
@jit
def _sdf(ob, q):
    """Signed distance of the point q (in the obstacle's frame) to the obstacle ``ob``."""
    kind = int(ob[_KIND])
    r, hl = ob[_RADIUS], ob[_HALF_LENGTH]
    if kind == SPHERE:
        return math.sqrt(dot(q, q)) - r
    if kind == CAPSULE:
        z = min(max(q[2], -hl), hl)
        return math.sqrt(q[0] * q[0] + q[1] * q[1] + (q[2] - z) ** 2) - r
    if kind == BOX:
        e0, e1, e2 = abs(q[0]) - ob[13], abs(q[1]) - ob[14], abs(q[2]) - ob[15]
        e_max = max(e0, e1, e2)
        if e_max > 0.0:
            o0, o1, o2 = max(e0, 0.0), max(e1, 0.0), max(e2, 0.0)
            return math.sqrt(o0 * o0 + o1 * o1 + o2 * o2)
        return e_max
    e1 = math.hypot(q[0], q[1]) - r  # cylinder
    e2 = abs(q[2]) - hl
    e_max = max(e1, e2)
    if e_max > 0.0:
        return math.hypot(max(e1, 0.0), max(e2, 0.0))
    return e_max


@jit
def _sdf_full(ob, q):
    """(distance, normal, closest point) of the local point q; normal and point in the local frame."""
    kind = int(ob[_KIND])
    r, hl = ob[_RADIUS], ob[_HALF_LENGTH]
    ex = (1.0, 0.0, 0.0)
    if kind == SPHERE or kind == CAPSULE:
        z = min(max(q[2], -hl), hl) if kind == CAPSULE else 0.0
        v = (q[0], q[1], q[2] - z)
        u = unit(v, ex)
        return math.sqrt(dot(v, v)) - r, u, (r * u[0], r * u[1], z + r * u[2])
    if kind == BOX:
        h = (ob[_HALF], ob[_HALF + 1], ob[_HALF + 2])
        e = (abs(q[0]) - h[0], abs(q[1]) - h[1], abs(q[2]) - h[2])
        sgn = (1.0 if q[0] >= 0.0 else -1.0, 1.0 if q[1] >= 0.0 else -1.0, 1.0 if q[2] >= 0.0 else -1.0)
        face = 0
        if e[1] > e[face]:
            face = 1
        if e[2] > e[face]:
            face = 2
        e_max = e[face]
        if e_max <= 0.0:  # inside: the nearest face
            normal = (sgn[0] if face == 0 else 0.0, sgn[1] if face == 1 else 0.0, sgn[2] if face == 2 else 0.0)
            closest = (
                sgn[0] * h[0] if face == 0 else q[0],
                sgn[1] * h[1] if face == 1 else q[1],
                sgn[2] * h[2] if face == 2 else q[2],
            )
            return e_max, normal, closest
        o = (max(e[0], 0.0), max(e[1], 0.0), max(e[2], 0.0))
        face_n = (sgn[0] if face == 0 else 0.0, sgn[1] if face == 1 else 0.0, sgn[2] if face == 2 else 0.0)
        normal = unit((sgn[0] * o[0], sgn[1] * o[1], sgn[2] * o[2]), face_n)
        closest = (min(max(q[0], -h[0]), h[0]), min(max(q[1], -h[1]), h[1]), min(max(q[2], -h[2]), h[2]))
        return math.sqrt(dot(o, o)), normal, closest
    # cylinder
    rho = math.hypot(q[0], q[1])
    e1, e2 = rho - r, abs(q[2]) - hl
    er = (q[0] / rho, q[1] / rho, 0.0) if rho > 1e-12 else ex
    ez = (0.0, 0.0, 1.0 if q[2] >= 0.0 else -1.0)
    radial_face = e1 >= e2
    face_n = er if radial_face else ez
    e_max = max(e1, e2)
    if e_max <= 0.0:
        if radial_face:
            return e_max, face_n, (r * er[0], r * er[1], q[2])
        return e_max, face_n, (q[0], q[1], hl * ez[2])
    o1, o2 = max(e1, 0.0), max(e2, 0.0)
    normal = unit((o1 * er[0], o1 * er[1], o2 * ez[2]), face_n)
    radial = min(rho, r)
    return math.hypot(o1, o2), normal, (radial * er[0], radial * er[1], min(max(q[2], -hl), hl))


# -- the segment parameter of the minimum distance -------------------------------------------
@jit
def _box_edge(axis, s1, s2, h, end):
    """End ``end`` (+-1) of the box edge along ``axis`` at signs s1, s2 of the other two axes."""
    if axis == 0:
        return (end * h[0], s1 * h[1], s2 * h[2])
    if axis == 1:
        return (s1 * h[0], end * h[1], s2 * h[2])
    return (s1 * h[0], s2 * h[1], end * h[2])


@jit
def _better(ob, qa, ab, t, best_t, best_d):
    """The better of the best parameter so far and the candidate t (clipped to [0, 1])."""
    t = clip01(t)
    d = _sdf(ob, axpy(t, ab, qa))
    return (t, d) if d < best_d else (best_t, best_d)


@jit
def _box_segment_t(ob, qa, ab):
    """Exact segment parameter of the minimum signed distance to a box.

    The signed distance along a segment is convex and piecewise smooth; its minimum lies at a
    segment end, where the closest box feature changes (the segment crosses a face plane
    ``q_i = +-h_i``), at the closest approach to an edge or a vertex, or, inside the box where it
    is ``max_i(|q_i| - h_i)``, where ``q_i = 0`` or two of those terms are equal. Evaluating the
    distance at all these candidates and keeping the best is exact.
    """
    h = (ob[_HALF], ob[_HALF + 1], ob[_HALF + 2])
    t, d = _better(ob, qa, ab, 1.0, 0.0, _sdf(ob, qa))
    for i in range(3):  # face planes and q_i = 0
        safe = ab[i] if abs(ab[i]) > 1e-15 else 1e-15
        t, d = _better(ob, qa, ab, (h[i] - qa[i]) / safe, t, d)
        t, d = _better(ob, qa, ab, (-h[i] - qa[i]) / safe, t, d)
        t, d = _better(ob, qa, ab, -qa[i] / safe, t, d)
    for i, j in ((0, 1), (0, 2), (1, 2)):  # two of the |q_i| - h_i terms equal
        for si in (1.0, -1.0):
            for sj in (1.0, -1.0):
                den = si * ab[i] - sj * ab[j]
                num = h[i] - h[j] - si * qa[i] + sj * qa[j]
                t, d = _better(ob, qa, ab, num / (den if abs(den) > 1e-15 else 1e-15), t, d)
    L2 = max(dot(ab, ab), 1e-18)
    for sx in (-1.0, 1.0):  # vertices
        for sy in (-1.0, 1.0):
            for sz in (-1.0, 1.0):
                t, d = _better(ob, qa, ab, dot(sub((sx * h[0], sy * h[1], sz * h[2]), qa), ab) / L2, t, d)
    qb = axpy(1.0, ab, qa)
    for axis in range(3):  # the 4 edges along each axis
        for s1 in (-1.0, 1.0):
            for s2 in (-1.0, 1.0):
                e0, e1 = _box_edge(axis, s1, s2, h, -1.0), _box_edge(axis, s1, s2, h, 1.0)
                t, d = _better(ob, qa, ab, segment_segment(qa, qb, e0, e1)[0], t, d)
    return t


@jit
def _cylinder_slope(qa, ab, r, hl, t):
    """Half the derivative of D(t) = |q(t) - P(q(t))|^2, q(t) = qa + t ab, P the projection onto
    the solid cylinder (radius r, half-length hl, axis z): the squared distance of the segment's
    point to it (zero inside). D is convex and C^1 (the gradient of a convex set's squared
    distance is 2 (q - P(q)), continuous), so this is continuous and non-decreasing in t."""
    x, y, z = qa[0] + t * ab[0], qa[1] + t * ab[1], qa[2] + t * ab[2]
    rho = math.sqrt(x * x + y * y)
    s = 1.0 - r / rho if rho > r else 0.0
    return ab[0] * x * s + ab[1] * y * s + ab[2] * (z - min(max(z, -hl), hl))


@jit
def _cylinder_exterior_t(ob, qa, ab):
    """Segment parameter of the minimum of D (see :func:`_cylinder_slope`): the root of its
    non-decreasing derivative by regula falsi with the Illinois rule (superlinear; the bracket
    shrinks from both sides), to a bracket of ``CYLINDER_BRACKET`` of the segment or a zero
    slope, -1.0 when ``CYLINDER_ROUNDS`` do not get there. The minimum of the signed distance
    wherever the segment stays outside the cylinder; where it reaches the cylinder, D's minimum
    is 0 and says nothing of how deep the segment goes."""
    r, hl = ob[_RADIUS], ob[_HALF_LENGTH]
    g_lo, g_hi = _cylinder_slope(qa, ab, r, hl, 0.0), _cylinder_slope(qa, ab, r, hl, 1.0)
    if g_lo >= 0.0:
        return 0.0
    if g_hi <= 0.0:
        return 1.0
    lo, hi, side = 0.0, 1.0, 0
    for _ in range(CYLINDER_ROUNDS):
        t = lo - g_lo * (hi - lo) / (g_hi - g_lo)
        if not lo < t < hi:  # rounding at a bracket of a few ulps: t is the root to that width
            t = 0.5 * (lo + hi)
        g = _cylinder_slope(qa, ab, r, hl, t)
        if g == 0.0:
            return t
        if g < 0.0:
            lo, g_lo = t, g
            if side < 0:  # the same end moved twice: halve the other's slope (Illinois)
                g_hi *= 0.5
            side = -1
        else:
            hi, g_hi = t, g
            if side > 0:
                g_lo *= 0.5
            side = 1
        if hi - lo <= CYLINDER_BRACKET:
            return 0.5 * (lo + hi)
    return -1.0


@jit
def _golden_segment_t(ob, qa, ab, iterations):
    """Segment parameter of the minimum signed distance by golden-section search.

    Valid because the signed distance to a convex set is convex along a segment.
    """
    lo, hi = 0.0, 1.0
    x1, x2 = hi - _GOLDEN * (hi - lo), lo + _GOLDEN * (hi - lo)
    f1, f2 = _sdf(ob, axpy(x1, ab, qa)), _sdf(ob, axpy(x2, ab, qa))
    for _ in range(iterations):
        if f1 < f2:  # the minimum lies in [lo, x2]
            hi, x2, f2 = x2, x1, f1
            x1 = hi - _GOLDEN * (hi - lo)
            f1 = _sdf(ob, axpy(x1, ab, qa))
        else:
            lo, x1, f1 = x1, x2, f2
            x2 = lo + _GOLDEN * (hi - lo)
            f2 = _sdf(ob, axpy(x2, ab, qa))
    t = 0.5 * (lo + hi)
    f = _sdf(ob, axpy(t, ab, qa))
    # The ends are candidates too (a convex minimum may sit exactly on a boundary).
    f0 = _sdf(ob, qa)
    if f0 <= f:
        t, f = 0.0, f0
    if _sdf(ob, axpy(1.0, ab, qa)) < f:
        t = 1.0
    return t


@jit
def _segment_t(ob, qa, ab, iterations):
    """Segment parameter of the closest point of [qa, qa + ab] (local frame) to the obstacle."""
    kind = int(ob[_KIND])
    if kind == SPHERE:
        L2 = dot(ab, ab)
        return clip01(-dot(qa, ab) / L2) if L2 > 1e-18 else 0.0
    if kind == CAPSULE:
        hl = ob[_HALF_LENGTH]
        return segment_segment(qa, axpy(1.0, ab, qa), (0.0, 0.0, -hl), (0.0, 0.0, hl))[0]
    if kind == BOX:
        # Outside the box (nearly always), the closed form; where the segment reaches it, the
        # candidates of the exact signed minimum (about six times the work).
        t = segment_box_t(qa, ab, (ob[_HALF], ob[_HALF + 1], ob[_HALF + 2]))
        if _sdf(ob, axpy(t, ab, qa)) > 0.0:
            return t
        return _box_segment_t(ob, qa, ab)
    # cylinder: outside it, the root of the slope; where the segment reaches it (or the root
    # is not found), the golden-section search for the signed minimum
    t = _cylinder_exterior_t(ob, qa, ab)
    if t >= 0.0 and _sdf(ob, axpy(t, ab, qa)) > 0.0:
        return t
    return _golden_segment_t(ob, qa, ab, iterations)


# -- the batched kernels -------------------------------------------------------------------------
@jit
def _geometry_segment(nodes, prims, ob, a, ab, cutoff):
    """(distance, t, normal, closest) of the segment [a, a + ab] (world) to a mesh or point cloud
    ``ob``: a lower bound on the distance (:data:`SEGMENT_TOLERANCE`). Parts of the hierarchy
    beyond ``cutoff`` are not opened; when nothing is nearer, the distance is a bound at least
    ``cutoff`` (the search limit is ``cutoff (1 + tol)``, so what the tolerance skips is beyond
    it too) and the bounding sphere gives normal and closest point."""
    r = ob[_RADIUS]
    qa, qab = _to_local(ob, a), _to_local_dir(ob, ab)
    qb = axpy(1.0, qab, qa)
    limit = cutoff * (1.0 + SEGMENT_TOLERANCE) if cutoff > 0.0 else cutoff
    node0, prim0, stride = int(ob[_NODE0]), int(ob[_PRIM0]), int(ob[_STRIDE])
    d, t, x, found = segment_bound(nodes, prims, node0, prim0, stride, qa, qb, limit, SEGMENT_TOLERANCE, r)
    c = (ob[0], ob[1], ob[2])
    if not found:  # nothing within the cutoff: the bound, with the bounding sphere's direction
        L2 = max(dot(ab, ab), 1e-18)
        t = clip01(dot(sub(c, a), ab) / L2)
        p = axpy(t, ab, a)
        nrm = unit(sub(p, c), (1.0, 0.0, 0.0))
        return d, t, nrm, axpy(-d, nrm, p)
    q = axpy(t, qab, qa)
    n_local = unit(sub(q, x), unit(q, (1.0, 0.0, 0.0)))
    nrm = _rotate(ob, n_local)
    return d, t, nrm, axpy(1.0, _rotate(ob, axpy(r, n_local, x)), c)


@jit_inline
def segment_pair(rows, nodes, prims, m, a, ab, cutoff, iterations):
    """(distance, t, normal, closest, point) of the segment [a, a + ab] (world) to obstacle m of
    the packed world ``(rows, nodes, prims)``, as :func:`segment_distances` gives each pair.
    Inlined into its callers: called, it took the 544 x 8 sphere case from 0.26 to 0.43-0.53 ms;
    inlined it costs 0.26 -> 0.29 ms, the price of one shared copy for the segment kernel and
    the swept hulls' (alternated with the fused loop, two to three runs each)."""
    L2 = max(dot(ab, ab), 1e-18)
    ob = _obstacle(rows, m)
    c = (ob[0], ob[1], ob[2])
    # Closest point of the segment to the obstacle centre: the bounding-sphere bound.
    t = clip01(dot(sub(c, a), ab) / L2)
    p = axpy(t, ab, a)
    away = sub(p, c)
    lower = math.sqrt(dot(away, away)) - ob[_BOUND]
    if lower > cutoff:
        d, nrm = lower, unit(away, (1.0, 0.0, 0.0))
        cl = axpy(-lower, nrm, p)
    elif int(ob[_KIND]) >= MESH:
        d, t, nrm, cl = _geometry_segment(nodes, prims, ob, a, ab, cutoff)
        p = axpy(t, ab, a)
    else:
        qa, qab = _to_local(ob, a), _to_local_dir(ob, ab)
        t = _segment_t(ob, qa, qab, iterations)
        p = axpy(t, ab, a)
        d, nl, cl_local = _sdf_full(ob, axpy(t, qab, qa))
        nrm = _rotate(ob, nl)
        cl = axpy(1.0, _rotate(ob, cl_local), c)
    return d, t, nrm, cl, p


@jit
def _segment_kernel(Pa, Pb, obs, cutoff, iterations, known, dist, closest, normal, t_out, point):
    """Fill the (N, M) outputs of :func:`segment_distances` (segment n's cutoff: ``cutoff[n % C]``;
    a segment whose ``known`` bound exceeds it is not resolved against any obstacle)."""
    rows, nodes, prims = obs
    C = cutoff.shape[0]
    for n in range(Pa.shape[0]):
        a = row(Pa, n)
        ab = sub(row(Pb, n), a)
        if known[n] > cutoff[n % C]:  # beyond the cutoff from every obstacle: the bound
            for m in range(rows.shape[0]):
                dist[n, m], t_out[n, m] = known[n], 0.5
                for i in range(3):
                    normal[n, m, i] = 1.0 if i == 0 else 0.0
                    closest[n, m, i] = point[n, m, i] = a[i] + 0.5 * ab[i]
            continue
        for m in range(rows.shape[0]):
            d, t, nrm, cl, p = segment_pair(rows, nodes, prims, m, a, ab, cutoff[n % C], iterations)
            dist[n, m], t_out[n, m] = d, t
            for i in range(3):
                normal[n, m, i], closest[n, m, i], point[n, m, i] = nrm[i], cl[i], p[i]


@jit
def clearance(obs, p):
    """rho(p) of §2.3: the smallest signed distance of the point p to any obstacle [m].

    ``obs`` is :attr:`ObstacleSet.packed`. An obstacle whose bounding sphere is no nearer than
    the best distance so far cannot be nearer itself, so its exact distance is skipped. A mesh
    or point cloud gives a lower bound (:data:`CLEARANCE_TOLERANCE`), which is all a bubble
    needs. NaN in, NaN out: a NaN is never skipped (every comparison with it is false) and ends
    the search, so it cannot pass for "far".
    """
    rows, nodes, prims = obs
    best = np.inf
    for m in range(rows.shape[0]):
        ob = _obstacle(rows, m)
        dx, dy, dz = p[0] - ob[0], p[1] - ob[1], p[2] - ob[2]
        if math.sqrt(dx * dx + dy * dy + dz * dz) - ob[_BOUND] >= best:
            continue
        q = _to_local(ob, p)
        if int(ob[_KIND]) >= MESH:
            if math.isnan(q[0] + q[1] + q[2]):
                return np.nan
            node0, prim0, stride = int(ob[_NODE0]), int(ob[_PRIM0]), int(ob[_STRIDE])
            d = point_bound(nodes, prims, node0, prim0, stride, q, best, CLEARANCE_TOLERANCE, ob[_RADIUS])
        else:
            d = _sdf(ob, q)
        if math.isnan(d):
            return d
        best = min(best, d)
    return best


@jit
def _clearance_kernel(P, obs, out):
    for n in range(P.shape[0]):
        out[n] = clearance(obs, row(P, n))


def _points(P: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(np.asarray(P, dtype=np.float64).reshape(-1, 3))


def point_clearance(P: np.ndarray, obs: ObstacleSet) -> np.ndarray:
    """Signed distance of each point to the *nearest* obstacle, rho(p) of §2.3 [m], shape (N,).

    Args:
        P: query points [m], shape (N, 3).
    """
    P = _points(P)
    out = np.empty(len(P))
    _clearance_kernel(P, obs.packed, out)
    return out


def point_distances(P: np.ndarray, obs: ObstacleSet) -> Distances:
    """Signed distance, closest point and normal of each point to each obstacle.

    Args:
        P: query points [m], shape (N, 3).
    """
    seg = segment_distances(P, P, obs)
    return Distances(seg.distance, seg.closest, seg.normal)


def segment_distances(
    Pa: np.ndarray,
    Pb: np.ndarray,
    obs: ObstacleSet,
    cutoff: float | np.ndarray | None = None,
    iterations: int = SEGMENT_ITERATIONS,
    known: np.ndarray | None = None,
) -> Distances:
    """Signed distance of each segment [Pa, Pb] to each obstacle, with the closest points.

    Args:
        Pa, Pb: segment ends [m], shape (N, 3) each (equal ends make a point query).
        cutoff: when given [m], one for all segments, or C values repeated over them (segment n
            gets ``cutoff[n % C]``, N a multiple of C: one per segment, or one per spine of
            configurations laid end to end): pairs whose bounding-sphere distance exceeds it
            are not resolved: their ``distance`` is that lower bound (> cutoff) and their closest
            points and normal are the bounding sphere's. Pairs within ``cutoff`` are exact
            (meshes and point clouds: within their tolerance).
        iterations: golden-section iterations for cylinders.
        known: a lower bound on each segment's distance to every obstacle [m], shape (N,) (NaN:
            none), e.g. from a bubble (:meth:`hulls.ProtectiveHulls.clearance_bound`). A segment
            whose bound exceeds its cutoff is beyond it for every obstacle and is not resolved:
            its ``distance`` to each is that bound, its normal and points are nominal (+x, the
            segment's midpoint). Nothing within a cutoff is ever skipped this way.
    """
    Pa, Pb = _points(Pa), _points(Pb)
    N, M = len(Pa), obs.count
    dist, t = np.empty((N, M)), np.empty((N, M))
    closest, normal, point = np.empty((N, M, 3)), np.empty((N, M, 3)), np.empty((N, M, 3))
    limit = np.array(np.inf if cutoff is None else cutoff, dtype=np.float64, ndmin=1)
    if N % len(limit):
        raise ValueError(f"{len(limit)} cutoffs do not repeat over {N} segments")
    bound = np.full(N, np.nan) if known is None else np.array(np.broadcast_to(known, (N,)), dtype=np.float64)
    _segment_kernel(Pa, Pb, obs.packed, limit, int(iterations), bound, dist, closest, normal, t, point)
    return Distances(dist, closest, normal, t, point)


@jit
def _nearest_clearance_kernel(A, B, radius, obs, margin, iterations, out):
    """out[c]: the smallest capsule clearance of configuration c (+inf without spines or
    obstacles, NaN where any is NaN), each pair as :func:`_segment_kernel` resolves it."""
    rows, nodes, prims = obs
    for c in range(A.shape[0]):
        best = math.inf
        for s in range(A.shape[1]):
            a = at(A, c, s)
            ab = sub(at(B, c, s), a)
            cut = margin + radius[s]
            for m in range(rows.shape[0]):
                d = segment_pair(rows, nodes, prims, m, a, ab, cut, iterations)[0] - radius[s]
                if math.isnan(d) or math.isnan(best):
                    best = math.nan
                elif d < best:
                    best = d
        out[c] = best


def nearest_clearance(
    A: np.ndarray, B: np.ndarray, radius: np.ndarray, obs: ObstacleSet, margin: float = np.inf
) -> np.ndarray:
    """Each configuration's smallest spine-capsule clearance [m], shape (n,), for spines A, B
    (n, S, 3) of radii ``radius`` (S,): ``spine_distances(A, B, radius, obs, margin).nearest()``
    in one compiled pass, without the (n, S, M) distances, normals and points that only the
    forces read (exact up to ``margin``, a lower bound above it beyond; +inf without obstacles)."""
    n = A.shape[0]
    out = np.empty(n)
    f64 = np.float64
    _nearest_clearance_kernel(
        np.ascontiguousarray(A, dtype=f64), np.ascontiguousarray(B, dtype=f64),
        np.ascontiguousarray(radius, dtype=f64), obs.packed, float(margin), SEGMENT_ITERATIONS, out,
    )  # fmt: skip
    return out


@jit_inline
def nearest_less(c, i, s, shift):
    """``min over m of c[i, s, m] - shift[m]`` (+inf for no m), NaN where any term is NaN, as
    ``np.min``: a NaN clearance passes no test. Inlined into its compiled callers."""
    m = math.inf
    for k in range(c.shape[2]):
        v = c[i, s, k] - shift[k]
        if math.isnan(v):
            return v
        m = min(m, v)
    return m


@jit
def _nearest_kernel(c, shift, out):
    for i in range(c.shape[0]):
        for s in range(c.shape[1]):
            out[i, s] = nearest_less(c, i, s, shift)


def nearest_obstacle(clearance: np.ndarray) -> np.ndarray:
    """Each capsule's smallest clearance over the obstacles [m], shape (n, S), of ``clearance``
    (n, S, M); +inf where M is 0. ``clearance.min(axis=2)`` in one compiled pass: numpy's
    reduction over a short last axis costs ~10 us for 44 x 6 x 2 entries, and it ran in every
    capsule test. NaN where any of a capsule's clearances is NaN, as in ``np.min``."""
    out = np.empty(clearance.shape[:2])
    _nearest_kernel(np.ascontiguousarray(clearance, dtype=np.float64), np.zeros(clearance.shape[2]), out)
    return out


@dataclass(frozen=True)
class SpineDistances:
    """Clearance of the spine capsules of n configurations to each of M obstacles.

    Attributes:
        clearance: capsule surface to obstacle [m] (negative: penetration), shape (n, S, M).
            Exact within the cutoff it was computed with; beyond, a lower bound above it.
        normal: unit direction from the obstacle towards the spine, shape (n, S, M, 3).
        point: closest point on each spine [m], shape (n, S, M, 3).
    """

    clearance: np.ndarray
    normal: np.ndarray
    point: np.ndarray

    def nearest(self) -> np.ndarray:
        """Each configuration's smallest clearance [m] (+inf without obstacles), shape (n,)."""
        n = self.clearance.shape[0]
        return self.clearance.reshape(n, -1).min(axis=1) if self.clearance.size else np.full(n, np.inf)


def spine_distances(
    A: np.ndarray,
    B: np.ndarray,
    radius: np.ndarray,
    obs: ObstacleSet,
    margin: float = np.inf,
    known: np.ndarray | None = None,
) -> SpineDistances:
    """Capsule clearance of every spine [A, B] (radius ``radius``) to every obstacle (paper §2.3).

    Args:
        A, B: spine ends in the world [m], shape (n, S, 3) each.
        radius: capsule radii [m], shape (S,).
        margin: clearances up to this are exact [m]; farther pairs get a cheap lower bound.
            The segment's cutoff is ``margin`` plus its own capsule's radius: with the widest
            radius for every spine (a mobile base's 0.29 m against a wrist's 0.06 m), point-cloud
            distances of the thin spines searched 0.23 m farther than any force needs (the
            point_cloud scene's spine distances 0.29 -> 0.08 ms with every cutoff at the thin one's).
        known: a lower bound on each capsule's clearance to every obstacle [m], shape (n, S) (NaN:
            none). A capsule whose bound exceeds the margin is resolved against no obstacle: its
            clearance to each is that bound, its normal and point nominal (no force reads them
            beyond the margin). With the bound of the bubble at each spine's centre, which the
            certificate has computed anyway (:meth:`hulls.ProtectiveHulls.clearance_bound`),
            this skips most capsules of a strip clear of obstacles (97 % of mobile_ur5 32 x 8's in
            ``estrip bench``, 29-61 % in its clutter cases).
    """
    n, S = A.shape[:2]
    M = obs.count
    radius = np.asarray(radius, dtype=np.float64)
    cutoff = margin + radius if S else margin  # (S,), repeated over the configurations
    seg_known = None if known is None else (np.asarray(known, dtype=np.float64) + radius[None, :]).reshape(-1)
    seg = segment_distances(A.reshape(-1, 3), B.reshape(-1, 3), obs, cutoff=cutoff, known=seg_known)
    clearance = seg.distance.reshape(n, S, M) - radius[None, :, None]
    assert seg.point is not None  # a segment query always gives its closest points
    return SpineDistances(clearance, seg.normal.reshape(n, S, M, 3), seg.point.reshape(n, S, M, 3))
