"""Batched signed distances from points and segments to every obstacle (paper §2.3).

Everything is computed in each obstacle's frame with numpy, for all queries against all
obstacles of a kind in one go. Distances are *signed*: negative inside an obstacle (then the
magnitude is the penetration depth of a point). ``normal`` is the unit gradient of the distance,
pointing from the obstacle towards the query, and ``closest`` the nearest obstacle surface point.

Segments against spheres and capsules use closed forms; against boxes and cylinders the
distance along the segment is a convex function of the segment parameter (the signed distance
to a convex set is convex): for boxes its minimum is found exactly among a few candidate
parameters, for cylinders by a vectorised golden-section search.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .obstacles import SHAPES, ObstacleSet

SPHERE, BOX, CAPSULE, CYLINDER = (SHAPES.index(s) for s in ("sphere", "box", "capsule", "cylinder"))
_GOLDEN = (np.sqrt(5.0) - 1.0) / 2.0
#: Golden-section iterations: the bracket shrinks to 0.618**40 ~ 4e-9 of the segment length.
SEGMENT_ITERATIONS = 40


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


def _to_local(P: np.ndarray, obs: ObstacleSet, idx: np.ndarray) -> np.ndarray:
    """Points (N, 3) or (N, m, 3) in the frames of obstacles ``idx`` (m,): shape (N, m, 3)."""
    # As rows, R^T (p - c) is (p - c)^T R: one stacked matmul over the m obstacles, which is
    # 2-5x faster than einsum on these shapes (and has no path search per call).
    c = obs.centre[idx]
    D = P[None, :, :] - c[:, None, :] if P.ndim == 2 else (P - c).transpose(1, 0, 2)  # (m, N, 3)
    return (D @ obs.rot[idx]).transpose(1, 0, 2)


def _to_world(v: np.ndarray, obs: ObstacleSet, idx: np.ndarray, point: bool) -> np.ndarray:
    w = (v.transpose(1, 0, 2) @ obs.rot[idx].transpose(0, 2, 1)).transpose(1, 0, 2)  # rows R v
    return w + obs.centre[idx] if point else w


def _unit(v: np.ndarray, fallback: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    n = np.linalg.norm(v, axis=-1)
    safe = n > 1e-12
    u = np.where(safe[..., None], v / np.where(safe, n, 1.0)[..., None], fallback)
    return u, n


def _local_sdf(kind: int, q: np.ndarray, obs: ObstacleSet, idx: np.ndarray, full: bool):
    """Signed distance of local points q (N, m, 3) to obstacles ``idx`` of one kind.

    Returns (distance (N, m), normal (N, m, 3) | None, closest (N, m, 3) | None), local frame.
    """
    ex = np.array([1.0, 0.0, 0.0])
    if kind in (SPHERE, CAPSULE):
        r = obs.radius[idx]
        if kind == CAPSULE:
            hl = obs.half_length[idx]
            axis = np.zeros_like(q)
            axis[..., 2] = np.clip(q[..., 2], -hl, hl)
            v = q - axis
        else:
            axis = 0.0
            v = q
        n = np.linalg.norm(v, axis=-1)
        d = n - r
        if not full:
            return d, None, None
        u, _ = _unit(v, ex)
        return d, u, axis + r[..., None] * u
    if kind == BOX:
        h = obs.half[idx]
        e = np.abs(q) - h
        outside = np.maximum(e, 0.0)
        d_out = np.linalg.norm(outside, axis=-1)
        e_max = e.max(axis=-1)
        d = np.where(e_max > 0.0, d_out, e_max)
        if not full:
            return d, None, None
        sgn = np.where(q >= 0.0, 1.0, -1.0)
        face = np.argmax(e, axis=-1)
        face_n = np.zeros_like(q)
        np.put_along_axis(face_n, face[..., None], np.take_along_axis(sgn, face[..., None], -1), axis=-1)
        out_n, _ = _unit(sgn * outside, face_n)
        inside = (e_max <= 0.0)[..., None]
        normal = np.where(inside, face_n, out_n)
        closest_out = np.clip(q, -h, h)
        closest_in = q.copy()
        np.put_along_axis(closest_in, face[..., None], np.take_along_axis(sgn * h, face[..., None], -1), axis=-1)
        return d, normal, np.where(inside, closest_in, closest_out)
    if kind == CYLINDER:
        R = obs.radius[idx]
        hl = obs.half_length[idx]
        rho = np.linalg.norm(q[..., :2], axis=-1)
        e1 = rho - R
        e2 = np.abs(q[..., 2]) - hl
        o1, o2 = np.maximum(e1, 0.0), np.maximum(e2, 0.0)
        e_max = np.maximum(e1, e2)
        d = np.where(e_max > 0.0, np.hypot(o1, o2), e_max)
        if not full:
            return d, None, None
        er = np.zeros_like(q)
        safe = rho > 1e-12
        er[..., 0] = np.where(safe, q[..., 0] / np.where(safe, rho, 1.0), 1.0)
        er[..., 1] = np.where(safe, q[..., 1] / np.where(safe, rho, 1.0), 0.0)
        ez = np.zeros_like(q)
        ez[..., 2] = np.where(q[..., 2] >= 0.0, 1.0, -1.0)
        radial_face = (e1 >= e2)[..., None]
        face_n = np.where(radial_face, er, ez)
        out_n, _ = _unit(o1[..., None] * er + o2[..., None] * ez, face_n)
        inside = (e_max <= 0.0)[..., None]
        normal = np.where(inside, face_n, out_n)
        z_clip = np.clip(q[..., 2], -hl, hl)
        closest_out = np.minimum(rho, R)[..., None] * er + z_clip[..., None] * ez * ez[..., 2:3]
        closest_in = np.where(
            radial_face,
            R[..., None] * er + q[..., 2:3] * np.abs(ez),
            q * np.array([1.0, 1.0, 0.0]) + hl[..., None] * ez,
        )
        return d, normal, np.where(inside, closest_in, closest_out)
    raise ValueError(f"unknown obstacle kind {kind}")


def _groups(obs: ObstacleSet):
    for kind in range(len(SHAPES)):
        idx = np.flatnonzero(obs.kind == kind)
        if len(idx):
            yield kind, idx


def point_clearance(P: np.ndarray, obs: ObstacleSet) -> np.ndarray:
    """Signed distance of each point to the *nearest* obstacle, rho(p) of §2.3 [m], shape (N,).

    Args:
        P: query points [m], shape (N, 3).
    """
    best = np.full(len(P), np.inf)
    for kind, idx in _groups(obs):
        d, _, _ = _local_sdf(kind, _to_local(P, obs, idx), obs, idx, full=False)
        np.minimum(best, d.min(axis=1), out=best)
    return best


def point_distances(P: np.ndarray, obs: ObstacleSet) -> Distances:
    """Signed distance, closest point and normal of each point to each obstacle.

    Args:
        P: query points [m], shape (N, 3).
    """
    N, M = len(P), obs.count
    dist = np.full((N, M), np.inf)
    closest = np.zeros((N, M, 3))
    normal = np.zeros((N, M, 3))
    for kind, idx in _groups(obs):
        d, n, c = _local_sdf(kind, _to_local(P, obs, idx), obs, idx, full=True)
        dist[:, idx] = d
        normal[:, idx] = _to_world(n, obs, idx, point=False)
        closest[:, idx] = _to_world(c, obs, idx, point=True)
    return Distances(dist, closest, normal)


def segment_segment_params(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Parameters (s on [a, b], t on [c, d]) of the closest pair between two segments.

    Ericson, Real-Time Collision Detection, 5.1.9; degenerate (point) segments handled. All
    arrays broadcast to (..., 3); returns two arrays of shape (...,) in [0, 1].
    """
    d1, d2, r = b - a, d - c, a - c
    A = np.einsum("...i,...i", d1, d1)
    E = np.einsum("...i,...i", d2, d2)
    F = np.einsum("...i,...i", d2, r)
    C = np.einsum("...i,...i", d1, r)
    B = np.einsum("...i,...i", d1, d2)
    eps = 1e-15
    A_ok, E_ok = A > eps, E > eps
    A_safe, E_safe = np.where(A_ok, A, 1.0), np.where(E_ok, E, 1.0)
    denom = A * E - B * B
    s = np.where(
        denom > eps * np.maximum(A * E, eps), np.clip((B * F - C * E) / np.where(denom > 0, denom, 1.0), 0.0, 1.0), 0.0
    )
    t = (B * s + F) / E_safe
    s = np.where(t < 0.0, np.clip(-C / A_safe, 0.0, 1.0), np.where(t > 1.0, np.clip((B - C) / A_safe, 0.0, 1.0), s))
    t = np.clip(t, 0.0, 1.0)
    # A point segment: the closest point of the other segment to it.
    s = np.where(A_ok, s, 0.0)
    t = np.where(A_ok, t, np.clip(F / E_safe, 0.0, 1.0))
    s = np.where(E_ok, s, np.clip(-C / A_safe, 0.0, 1.0))
    t = np.where(E_ok, t, 0.0)
    return np.where(A_ok | E_ok, s, 0.0), np.where(A_ok | E_ok, t, 0.0)


def _box_segment_t(qa: np.ndarray, ab: np.ndarray, h: np.ndarray) -> np.ndarray:
    """Exact segment parameter of the minimum signed distance to boxes, shape (N, m).

    The signed distance along a segment is convex and piecewise smooth; its minimum lies at a
    segment end, where the closest box feature changes (the segment crosses a face plane
    ``q_i = +-h_i``), at the closest approach to an edge or a vertex, or, inside the box where it
    is ``max_i(|q_i| - h_i)``, where ``q_i = 0`` or two of those terms are equal. Evaluating the
    distance at all these candidates and keeping the best is exact.

    Args:
        qa: segment starts in the box frames, shape (N, m, 3); ab: segment directions, (N, m, 3).
        h: half extents, shape (m, 3).
    """
    N, m = qa.shape[:2]
    hb = np.broadcast_to(h, (N, m, 3))
    safe = np.where(np.abs(ab) > 1e-15, ab, 1e-15)
    cands = [np.zeros((N, m, 1)), np.ones((N, m, 1))]
    cands += [(hb - qa) / safe, (-hb - qa) / safe, -qa / safe]  # face planes and q_i = 0
    for i, j in ((0, 1), (0, 2), (1, 2)):
        for si in (1.0, -1.0):
            for sj in (1.0, -1.0):
                den = si * ab[..., i] - sj * ab[..., j]
                num = h[:, i] - h[:, j] - si * qa[..., i] + sj * qa[..., j]
                cands.append((num / np.where(np.abs(den) > 1e-15, den, 1e-15))[..., None])
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)
    vertices = signs[None, None] * hb[:, :, None, :]  # (N, m, 8, 3)
    L2 = np.maximum(np.einsum("nmi,nmi->nm", ab, ab), 1e-18)
    cands.append(((vertices - qa[:, :, None]) @ ab[..., None])[..., 0] / L2[..., None])
    for axis in range(3):  # the 4 edges along each axis
        others = [k for k in range(3) if k != axis]
        for s1 in (-1.0, 1.0):
            for s2 in (-1.0, 1.0):
                e0 = np.zeros((N, m, 3))
                e0[..., others[0]] = s1 * h[:, others[0]]
                e0[..., others[1]] = s2 * h[:, others[1]]
                e1 = e0.copy()
                e0[..., axis] = -h[:, axis]
                e1[..., axis] = h[:, axis]
                cands.append(segment_segment_params(qa, qa + ab, e0, e1)[0][..., None])
    T = np.clip(np.concatenate(cands, axis=-1), 0.0, 1.0)  # (N, m, K)
    q = qa[:, :, None, :] + T[..., None] * ab[:, :, None, :]
    e = np.abs(q) - hb[:, :, None, :]
    e_max = e.max(axis=-1)
    d = np.where(e_max > 0.0, np.linalg.norm(np.maximum(e, 0.0), axis=-1), e_max)
    return np.take_along_axis(T, np.argmin(d, axis=-1)[..., None], axis=-1)[..., 0]


def _golden_segment_t(kind: int, qa: np.ndarray, ab: np.ndarray, obs: ObstacleSet, idx: np.ndarray, iterations: int):
    """Segment parameter of the minimum signed distance by golden-section search, (N, m).

    Valid because the signed distance to a convex set is convex along a segment.
    """

    def f(t: np.ndarray) -> np.ndarray:
        return _local_sdf(kind, qa + t[..., None] * ab, obs, idx, full=False)[0]

    lo = np.zeros(qa.shape[:2])
    hi = np.ones(qa.shape[:2])
    x1 = hi - _GOLDEN * (hi - lo)
    x2 = lo + _GOLDEN * (hi - lo)
    f1, f2 = f(x1), f(x2)
    for _ in range(iterations):
        left = f1 < f2  # the minimum lies in [lo, x2]
        hi = np.where(left, x2, hi)
        lo = np.where(left, lo, x1)
        x2n = np.where(left, x1, lo + _GOLDEN * (hi - lo))
        x1n = np.where(left, hi - _GOLDEN * (hi - lo), x2)
        fn = f(np.where(left, x1n, x2n))
        f1, f2 = np.where(left, fn, f2), np.where(left, f1, fn)
        x1, x2 = x1n, x2n
    t = 0.5 * (lo + hi)
    # The ends are candidates too (a convex minimum may sit exactly on a boundary).
    t = np.where(f(np.zeros_like(t)) <= f(t), 0.0, t)
    return np.where(f(np.ones_like(t)) < f(t), 1.0, t)


def bounding_radius(obs: ObstacleSet) -> np.ndarray:
    """Radius of the smallest centred sphere containing each obstacle [m], shape (M,)."""
    r = np.where(obs.kind == SPHERE, obs.radius, 0.0)
    r = np.where(obs.kind == BOX, np.linalg.norm(obs.half, axis=1), r)
    r = np.where(obs.kind == CAPSULE, obs.radius + obs.half_length, r)
    return np.where(obs.kind == CYLINDER, np.hypot(obs.radius, obs.half_length), r)


def _segment_t_local(kind: int, qa: np.ndarray, ab: np.ndarray, obs: ObstacleSet, idx: np.ndarray, iterations: int):
    """Segment parameter of the closest point to obstacles ``idx`` of one kind, (N, m)."""
    if kind == SPHERE:
        L2 = np.einsum("nmi,nmi->nm", ab, ab)
        t = np.clip(-np.einsum("nmi,nmi->nm", qa, ab) / np.where(L2 > 1e-18, L2, 1.0), 0.0, 1.0)
        return np.where(L2 > 1e-18, t, 0.0)
    if kind == CAPSULE:
        c = np.zeros_like(qa)
        c[..., 2] = -obs.half_length[idx]
        return segment_segment_params(qa, qa + ab, c, -c)[0]
    if kind == BOX:
        return _box_segment_t(qa, ab, obs.half[idx])
    return _golden_segment_t(kind, qa, ab, obs, idx, iterations)


def segment_distances(
    Pa: np.ndarray,
    Pb: np.ndarray,
    obs: ObstacleSet,
    cutoff: float | None = None,
    iterations: int = SEGMENT_ITERATIONS,
) -> Distances:
    """Signed distance of each segment [Pa, Pb] to each obstacle, with the closest points.

    Args:
        Pa, Pb: segment ends [m], shape (N, 3) each (equal ends make a point query).
        cutoff: when given, pairs whose bounding-sphere distance exceeds it are not resolved:
            their ``distance`` is that lower bound (> cutoff) and their closest points and
            normal are the bounding sphere's. Pairs within ``cutoff`` are exact.
        iterations: golden-section iterations for cylinders.
    """
    N, M = len(Pa), obs.count
    ab_w = Pb - Pa
    # Closest point of each segment to each obstacle centre, and the bounding-sphere bound.
    L2 = np.maximum(np.einsum("ni,ni->n", ab_w, ab_w), 1e-18)
    t_c = np.clip(np.einsum("nmi,ni->nm", obs.centre[None] - Pa[:, None], ab_w) / L2[:, None], 0.0, 1.0)
    p_c = Pa[:, None] + t_c[..., None] * ab_w[:, None]
    away = p_c - obs.centre[None]
    n_c = np.linalg.norm(away, axis=-1)
    lower = n_c - bounding_radius(obs)[None]
    near = np.ones((N, M), dtype=bool) if cutoff is None else lower <= cutoff

    dist = lower.copy()
    t_all = t_c.copy()
    normal = np.where(n_c[..., None] > 1e-12, away / np.maximum(n_c, 1e-12)[..., None], np.array([1.0, 0.0, 0.0]))
    closest = p_c - lower[..., None] * normal
    for kind, _ in _groups(obs):
        seg, ob = np.nonzero(near & (obs.kind == kind)[None])
        if len(seg) == 0:
            continue
        # Near pairs of this kind as one batch: N' = 1 query row, m' = K pairs.
        qa = _to_local(Pa[seg][None], obs, ob)  # (1, K, 3)
        ab = _to_local(Pb[seg][None], obs, ob) - qa
        t = _segment_t_local(kind, qa, ab, obs, ob, iterations)
        d, n, c = _local_sdf(kind, qa + t[..., None] * ab, obs, ob, full=True)
        dist[seg, ob] = d[0]
        t_all[seg, ob] = t[0]
        normal[seg, ob] = _to_world(n, obs, ob, point=False)[0]
        closest[seg, ob] = _to_world(c, obs, ob, point=True)[0]
    point = Pa[:, None, :] + t_all[..., None] * ab_w[:, None, :]
    return Distances(dist, closest, normal, t_all, point)
