"""Batched signed distances from points and segments to every obstacle (paper §2.3).

Everything is computed in each obstacle's frame with numpy, for all queries against all
obstacles of a kind in one go. Distances are *signed*: negative inside an obstacle (then the
magnitude is the penetration depth of a point). ``normal`` is the unit gradient of the distance,
pointing from the obstacle towards the query, and ``closest`` the nearest obstacle surface point.

Segments against spheres and capsules use closed forms; against boxes and cylinders the
distance along the segment is a convex function of the segment parameter (the signed distance
to a convex set is convex), so a vectorised golden-section search finds its minimum.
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
    if P.ndim == 2:
        P = P[:, None, :]
    return np.einsum("mji,nmj->nmi", obs.rot[idx], P - obs.centre[idx])


def _to_world(v: np.ndarray, obs: ObstacleSet, idx: np.ndarray, point: bool) -> np.ndarray:
    w = np.einsum("mij,nmj->nmi", obs.rot[idx], v)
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
        closest_in = np.where(radial_face, R[..., None] * er + q[..., 2:3] * np.abs(ez),
                              q * np.array([1.0, 1.0, 0.0]) + hl[..., None] * ez)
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
    s = np.where(denom > eps * np.maximum(A * E, eps), np.clip((B * F - C * E) / np.where(denom > 0, denom, 1.0), 0.0, 1.0), 0.0)
    t = (B * s + F) / E_safe
    s = np.where(t < 0.0, np.clip(-C / A_safe, 0.0, 1.0), np.where(t > 1.0, np.clip((B - C) / A_safe, 0.0, 1.0), s))
    t = np.clip(t, 0.0, 1.0)
    # A point segment: the closest point of the other segment to it.
    s = np.where(A_ok, s, 0.0)
    t = np.where(A_ok, t, np.clip(F / E_safe, 0.0, 1.0))
    s = np.where(E_ok, s, np.clip(-C / A_safe, 0.0, 1.0))
    t = np.where(E_ok, t, 0.0)
    return np.where(A_ok | E_ok, s, 0.0), np.where(A_ok | E_ok, t, 0.0)


def segment_distances(Pa: np.ndarray, Pb: np.ndarray, obs: ObstacleSet, iterations: int = SEGMENT_ITERATIONS) -> Distances:
    """Signed distance of each segment [Pa, Pb] to each obstacle, with the closest points.

    Args:
        Pa, Pb: segment ends [m], shape (N, 3) each (equal ends make a point query).
        iterations: golden-section iterations for boxes and cylinders.
    """
    N, M = len(Pa), obs.count
    dist = np.full((N, M), np.inf)
    t_all = np.zeros((N, M))
    closest = np.zeros((N, M, 3))
    normal = np.zeros((N, M, 3))
    for kind, idx in _groups(obs):
        qa = _to_local(Pa, obs, idx)  # (N, m, 3)
        qb = _to_local(Pb, obs, idx)
        ab = qb - qa
        if kind == SPHERE:
            L2 = np.einsum("nmi,nmi->nm", ab, ab)
            t = np.clip(-np.einsum("nmi,nmi->nm", qa, ab) / np.where(L2 > 1e-18, L2, 1.0), 0.0, 1.0)
            t = np.where(L2 > 1e-18, t, 0.0)
        elif kind == CAPSULE:
            hl = obs.half_length[idx][None, :, None]
            c = np.zeros_like(qa)
            c[..., 2] = -hl[..., 0]
            e = np.zeros_like(qa)
            e[..., 2] = hl[..., 0]
            t = segment_segment_params(qa, qb, c, e)[0]
        else:
            lo = np.zeros(qa.shape[:2])
            hi = np.ones(qa.shape[:2])
            x1 = hi - _GOLDEN * (hi - lo)
            x2 = lo + _GOLDEN * (hi - lo)

            def f(t):
                return _local_sdf(kind, qa + t[..., None] * ab, obs, idx, full=False)[0]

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
            t = np.where(f(np.ones_like(t)) < f(t), 1.0, t)
        q = qa + t[..., None] * ab
        d, n, c = _local_sdf(kind, q, obs, idx, full=True)
        dist[:, idx] = d
        t_all[:, idx] = t
        normal[:, idx] = _to_world(n, obs, idx, point=False)
        closest[:, idx] = _to_world(c, obs, idx, point=True)
    point = Pa[:, None, :] + t_all[..., None] * (Pb - Pa)[:, None, :]
    return Distances(dist, closest, normal, t_all, point)
