"""Forces acting on the strip (paper §2.5) and their mapping to joint space (§2.6, Eq. (3)).

All functions are batched over the configurations of the strip: arrays are shaped
(n, ...) with n the number of configurations.
"""

from __future__ import annotations

import math

import numpy as np

from .cholesky import factor, solve_vector
from .jit import jit, jit_inline

#: Below this total [m], a joint frame does not move along the planned path; its spring is
#: then centred (ratio 1/2).
_STILL = 1e-9


def plan_spacing(P_plan: np.ndarray) -> np.ndarray:
    """Distances d_j^i = |p_j^i - p_j^{i+1}| along the *unmodified* trajectory, shape (n-1, J).

    Args:
        P_plan: control points of the planned configurations [m], shape (n, J, 3).
    """
    return np.linalg.norm(np.diff(P_plan, axis=0), axis=-1)


def contraction_force(P: np.ndarray, d: np.ndarray, k_c: float) -> np.ndarray:
    """Internal contraction force F_int at every control point (§2.5), shape (n, J, 3) [N].

    ``F_ij = k_c (d_{i-1} / (d_{i-1} + d_i) (p_{i+1} - p_{i-1}) - (p_i - p_{i-1}))`` for the
    interior configurations; zero at the first and last one (they are held).

    Args:
        P: control points (joint frame origins) of the current strip [m], shape (n, J, 3).
        d: planned spacing from :func:`plan_spacing`, shape (n-1, J).
        k_c: contraction gain [N/m].
    """
    F = np.zeros_like(P)
    if len(P) < 3:
        return F
    d_prev, d_next = d[:-1], d[1:]
    total = d_prev + d_next
    ratio = np.where(total > _STILL, d_prev / np.where(total > _STILL, total, 1.0), 0.5)
    F[1:-1] = k_c * (ratio[..., None] * (P[2:] - P[:-2]) - (P[1:-1] - P[:-2]))
    return F


def chord_points(Q: np.ndarray) -> np.ndarray:
    """Where the joint-space tension pulls each configuration, shape (n, nq): the point of the
    chord between its neighbours at its own share of their spacing (the internal-force law of
    §2.5 applied to the configurations themselves), the ends where they are.

    It takes slack out of the strip without moving configurations along it: on a straight
    strip every configuration is its own chord point.

    Args:
        Q: the strip's configurations, shape (n, nq).
    """
    C = np.array(Q, dtype=float)
    if len(Q) < 3:
        return C
    d = np.linalg.norm(np.diff(Q, axis=0), axis=1)
    total = d[:-1] + d[1:]
    ratio = np.where(total > _STILL, d[:-1] / np.where(total > _STILL, total, 1.0), 0.5)
    C[1:-1] = Q[:-2] + ratio[:, None] * (Q[2:] - Q[:-2])
    return C


def repulsive_force(distance: np.ndarray, normal: np.ndarray, k_r: float, d0: float) -> np.ndarray:
    """External repulsive force F_ext = k_r (d0 - d) n inside the influence distance (§2.5) [N].

    Args:
        distance: clearance d between a body and an obstacle [m], shape (...,).
        normal: unit direction from the obstacle towards the body, shape (..., 3).
        k_r: repulsion gain [N/m].
        d0: region of influence [m].
    """
    return repulsion_magnitude(distance, k_r, d0)[..., None] * normal


def repulsion_magnitude(distance: np.ndarray, k_r: float, d0: float) -> np.ndarray:
    """|F_ext| = k_r (d0 - d) for d < d0, else 0 [N], shape of ``distance``."""
    return np.where(distance < d0, k_r * (d0 - distance), 0.0)


def joint_limit_torque(Q: np.ndarray, lower: np.ndarray, upper: np.ndarray, k_l: float, margin: float) -> np.ndarray:
    """Torque of the joint-limit potential V = k_l/2 (margin - rho)^2 for rho < margin [N m or N].

    rho is the distance of a joint to its nearest limit (Khatib 1986, cited in §2.6).

    Args:
        Q: configurations, shape (n, nq).
        lower, upper: joint limits, shape (nq,).
        k_l: gain; margin: activation distance [rad or m].
    """
    to_lower = Q - lower
    to_upper = upper - Q
    push_up = np.where(to_lower < margin, k_l * (margin - to_lower), 0.0)
    push_down = np.where(to_upper < margin, k_l * (margin - to_upper), 0.0)
    return push_up - push_down


def joint_limit_stiffness(Q: np.ndarray, lower: np.ndarray, upper: np.ndarray, k_l: float, margin: float) -> np.ndarray:
    """Stiffness of the joint-limit potential, diagonal k_l where it is active, shape (n, nq, nq)."""
    active = ((Q - lower) < margin) | ((upper - Q) < margin)
    return np.einsum("nk,kl->nkl", np.where(active, k_l, 0.0), np.eye(Q.shape[1]))


def posture_torque(Q: np.ndarray, Q_desired: np.ndarray, k_p: float) -> np.ndarray:
    """Torque of the posture potential ``V = k_p/2 |q_des - q|^2`` (§2.7), shape (n, nq).

    Args:
        Q, Q_desired: configurations and desired postures, shape (n, nq).
        k_p: gain [N m/rad or N/m].
    """
    return k_p * (Q_desired - Q)


def point_wrench(points: np.ndarray, forces: np.ndarray) -> np.ndarray:
    """The wrench (F, p x F) at the world origin of forces applied at points, shape (..., 6)."""
    return np.concatenate([forces, np.cross(points, forces)], axis=-1)


def row_jacobians(
    J: np.ndarray, points: np.ndarray, directions: np.ndarray, joint: np.ndarray, support: np.ndarray
) -> np.ndarray:
    """Rows ``u^T J_p`` of point Jacobians along directions, shape (n, R, nv).

    With Pinocchio's WORLD Jacobian J (spatial velocity at the world origin), the velocity of a
    point p on joint j's body is ``J_v + J_w x p`` over j's supporting joints, so
    ``u^T J_p = J^T (u, p x u)`` restricted to those columns. Then Eq. (3) is
    ``Gamma = sum_r f_r G_r`` for a force of magnitude f_r along u_r.

    The array form of the rows, for analysis and as the reference of the compiled
    :func:`add_contraction`, :func:`add_repulsion` and :func:`add_self_repulsion` (which the
    strip uses, and which the tests hold equal to the sums over these rows).

    Args:
        J: joint Jacobians, shape (n, 6, nv).
        points: application points in the world [m], shape (n, R, 3).
        directions: unit directions u, shape (n, R, 3).
        joint: the joint each point is attached to, shape (R,).
        support: ``support[j, k] = 1`` when velocity k moves joint j, shape (njoints, nv).
    """
    G = point_wrench(points, directions) @ J  # (n, r, 6) @ (n, 6, nv): one batched BLAS product
    return G * support[joint][None]


# -- Eq. (3) for every force, compiled --------------------------------------------------------
# Each force is a *row*: a point p on joint j's body, a unit direction u, a magnitude f and a
# stiffness w. Its Jacobian row G = u^T J_p (see row_jacobians) is formed in a loop and added
# at once, torque += f G and K += w G^T G, without materialising the (n, R, nv) rows.


@jit_inline
def _add_row(J, support, c, j, p0, p1, p2, u0, u1, u2, f, w, g, torque, K):
    w0, w1, w2 = p1 * u2 - p2 * u1, p2 * u0 - p0 * u2, p0 * u1 - p1 * u0  # p x u
    for k in range(J.shape[2]):
        if support[j, k] == 0.0:
            g[k] = 0.0
            continue
        g[k] = u0 * J[c, 0, k] + u1 * J[c, 1, k] + u2 * J[c, 2, k] + w0 * J[c, 3, k] + w1 * J[c, 4, k] + w2 * J[c, 5, k]
        torque[c, k] += f * g[k]
    if w != 0.0:
        for k in range(J.shape[2]):
            if g[k] != 0.0:
                for m in range(J.shape[2]):
                    K[c, k, m] += w * g[k] * g[m]


@jit
def _contraction_kernel(J, support, P, joint, F, k_c, torque, K):
    g = np.empty(J.shape[2])
    n = P.shape[0]
    for c in range(n):
        w = 0.0 if c == 0 or c == n - 1 else k_c  # the held ends get no stiffness
        for r in range(P.shape[1]):
            p0, p1, p2, j = P[c, r, 0], P[c, r, 1], P[c, r, 2], joint[r]
            _add_row(J, support, c, j, p0, p1, p2, 1.0, 0.0, 0.0, F[c, r, 0], w, g, torque, K)
            _add_row(J, support, c, j, p0, p1, p2, 0.0, 1.0, 0.0, F[c, r, 1], w, g, torque, K)
            _add_row(J, support, c, j, p0, p1, p2, 0.0, 0.0, 1.0, F[c, r, 2], w, g, torque, K)


@jit
def _repulsion_kernel(J, support, point, normal, distance, joint, k_r, d0, torque, K):
    g = np.empty(J.shape[2])
    n = point.shape[0]
    for c in range(n):
        w = 0.0 if c == 0 or c == n - 1 else k_r
        for r in range(point.shape[1]):
            if distance[c, r] < d0:
                u0, u1, u2 = normal[c, r, 0], normal[c, r, 1], normal[c, r, 2]
                p0, p1, p2 = point[c, r, 0], point[c, r, 1], point[c, r, 2]
                f = k_r * (d0 - distance[c, r])
                _add_row(J, support, c, joint[r], p0, p1, p2, u0, u1, u2, f, w, g, torque, K)


@jit
def _self_repulsion_kernel(J, support, pa, pb, distance, joint_a, joint_b, k_r, d0, torque, K):
    g = np.empty(J.shape[2])
    n = pa.shape[0]
    for c in range(n):
        w = 0.0 if c == 0 or c == n - 1 else k_r
        for r in range(pa.shape[1]):
            if not distance[c, r] < d0[r]:
                continue
            u0, u1, u2 = pa[c, r, 0] - pb[c, r, 0], pa[c, r, 1] - pb[c, r, 1], pa[c, r, 2] - pb[c, r, 2]
            norm = max(math.sqrt(u0 * u0 + u1 * u1 + u2 * u2), 1e-12)
            u0, u1, u2 = u0 / norm, u1 / norm, u2 / norm  # from b towards a
            f = k_r * (d0[r] - distance[c, r])
            _add_row(J, support, c, joint_a[r], pa[c, r, 0], pa[c, r, 1], pa[c, r, 2], u0, u1, u2, f, w, g, torque, K)
            _add_row(
                J, support, c, joint_b[r], pb[c, r, 0], pb[c, r, 1], pb[c, r, 2], -u0, -u1, -u2, f, w, g, torque, K
            )


def _f64(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float64)


def add_contraction(torque, K, J, support, P, joint, F, k_c: float) -> None:
    """Add the torque and stiffness of the contraction forces (§2.5) to ``torque``, ``K``.

    Args:
        torque: (n, nv), K: (n, nv, nv), accumulated in place.
        J: joint Jacobians (n, 6, nv); support: (njoints, nv), see :func:`row_jacobians`.
        P: control points [m], shape (n, C, 3), on the bodies of joints ``joint`` (C,).
        F: contraction forces at them [N], shape (n, C, 3); k_c: their stiffness [N/m].
    """
    _contraction_kernel(
        _f64(J), _f64(support), _f64(P), np.ascontiguousarray(joint, np.int64), _f64(F), float(k_c), torque, K
    )


def add_repulsion(torque, K, J, support, point, normal, distance, joint, k_r: float, d0: float) -> None:
    """Add the torque and stiffness of the repulsive forces ``k_r (d0 - d) n`` where d < d0 (§2.5).

    Args:
        torque: (n, nv), K: (n, nv, nv), accumulated in place.
        point: application points [m], shape (n, R, 3), on the bodies of joints ``joint`` (R,).
        normal: unit directions from the obstacle towards the body, shape (n, R, 3).
        distance: clearance d [m], shape (n, R); k_r: gain [N/m]; d0: region of influence [m].
    """
    args = (_f64(point), _f64(normal), _f64(distance), np.ascontiguousarray(joint, np.int64))
    _repulsion_kernel(_f64(J), _f64(support), *args, float(k_r), float(d0), torque, K)


def add_self_repulsion(torque, K, J, support, pa, pb, distance, joint_a, joint_b, k_r: float, d0) -> None:
    """Add the link-link repulsion pushing the bodies of self-collision pairs apart (§2.5).

    Args:
        torque: (n, nv), K: (n, nv, nv), accumulated in place.
        pa, pb: closest points of the two spines of each pair [m], shape (n, P, 3), on the bodies
            of joints ``joint_a``, ``joint_b`` (P,).
        distance: their capsule clearance [m], shape (n, P); d0: region of influence of each
            pair [m], shape (P,) (-inf: the pair does not repel).
    """
    idx = (np.ascontiguousarray(joint_a, np.int64), np.ascontiguousarray(joint_b, np.int64))
    _self_repulsion_kernel(
        _f64(J), _f64(support), _f64(pa), _f64(pb), _f64(distance), *idx, float(k_r), _f64(d0), torque, K
    )


def joint_displacement(M: np.ndarray, K: np.ndarray, torque: np.ndarray, step: float, max_step: float) -> np.ndarray:
    """Joint displacement from torques through the joint-space inertia, bounded (§2.6).

    The strip's configurations follow ``A(q) dq = h Gamma(q + dq)`` (Gamma: torques of the
    forces, A from ``crba``), one backward-Euler step of gain h with the force stiffness
    linearised, ``Gamma(q + dq) ~ Gamma - K dq``: ``dq = (A + h K)^-1 h Gamma``. For a small h
    this is ``h A^-1 Gamma``, the dynamic model of the paper; unlike the explicit step it stays
    stable where light links (a wrist) meet stiff springs. The result is then scaled down as a
    whole (direction kept) so that no joint moves more than ``max_step`` in one update.

    Args:
        M: joint-space inertia A(q), shape (n, nv, nv).
        K: stiffness of the forces in joint space, ``sum_r w_r G_r G_r^T``, shape (n, nv, nv).
        torque: Gamma, shape (n, nv).
        step: the gain h [s^2].
        max_step: largest joint displacement per update [rad or m].
    """
    A = np.ascontiguousarray(M + step * K, dtype=np.float64)
    dq = step * np.ascontiguousarray(torque, dtype=np.float64)
    if not _cholesky_solve(A, dq):  # not positive definite (a NaN, a singular A): LU decides
        dq = np.asarray(np.linalg.solve(M + step * K, step * torque[..., None])[..., 0], dtype=np.float64)
    peak = np.abs(dq).max(axis=-1, keepdims=True)
    return dq * np.minimum(1.0, max_step / np.maximum(peak, 1e-300))


@jit
def _cholesky_solve(A, b):
    """Solve A x = b for each symmetric positive-definite A (n, k, k), in place (x into b, A
    overwritten by its Cholesky factor; :mod:`estrip_core.cholesky`). Returns False, leaving
    the rest undone, at the first matrix that is not positive definite."""
    dinv = np.empty(A.shape[1])
    for c in range(A.shape[0]):
        if not factor(A[c], A[c], dinv):
            return False
        solve_vector(A[c], dinv, b[c])
    return True


# -- the fused update: every force of an update and its step, in two compiled calls -----------------


@jit
def _contraction_rows_kernel(J, support, P, joint, d, k_c, torque, K):
    """:func:`contraction_force` and :func:`add_contraction` in one pass (F formed per point).

    A point's three rows (the world axes, one stiffness k_c) add ``k_c Jp^T Jp`` to K, with Jp
    its (3, nv) point Jacobian; that is summed over the points of a configuration on the joints
    that move each point (the others' columns are zero) and in the lower triangle only, then
    added to K mirrored: a third of the multiplications of three rank-one updates each over
    all nv x nv entries (the torque is added row by row, as :func:`_add_row` does)."""
    nv = J.shape[2]
    G = np.empty((3, nv))
    Kc = np.empty((nv, nv))  # this configuration's sum of Jp^T Jp, lower triangle
    moving = np.empty(nv, np.int64)
    n = P.shape[0]
    for c in range(1, n - 1):  # the held ends feel no internal force
        for k in range(nv):
            for m in range(k + 1):
                Kc[k, m] = 0.0
        for r in range(P.shape[1]):
            total = d[c - 1, r] + d[c, r]
            ratio = d[c - 1, r] / total if total > _STILL else 0.5
            f0 = k_c * (ratio * (P[c + 1, r, 0] - P[c - 1, r, 0]) - (P[c, r, 0] - P[c - 1, r, 0]))
            f1 = k_c * (ratio * (P[c + 1, r, 1] - P[c - 1, r, 1]) - (P[c, r, 1] - P[c - 1, r, 1]))
            f2 = k_c * (ratio * (P[c + 1, r, 2] - P[c - 1, r, 2]) - (P[c, r, 2] - P[c - 1, r, 2]))
            p0, p1, p2, j = P[c, r, 0], P[c, r, 1], P[c, r, 2], joint[r]
            count = 0
            for k in range(nv):
                if support[j, k] != 0.0:
                    moving[count] = k
                    count += 1
            for t in range(count):  # the rows u = x, y, z: u . J_v + (p x u) . J_w
                k = moving[t]
                G[0, k] = J[c, 0, k] + p2 * J[c, 4, k] - p1 * J[c, 5, k]
                G[1, k] = J[c, 1, k] - p2 * J[c, 3, k] + p0 * J[c, 5, k]
                G[2, k] = J[c, 2, k] + p1 * J[c, 3, k] - p0 * J[c, 4, k]
                torque[c, k] += f0 * G[0, k]
                torque[c, k] += f1 * G[1, k]
                torque[c, k] += f2 * G[2, k]
            for t in range(count):
                k = moving[t]
                g0, g1, g2 = G[0, k], G[1, k], G[2, k]
                for v in range(t + 1):
                    m = moving[v]
                    Kc[k, m] += g0 * G[0, m] + g1 * G[1, m] + g2 * G[2, m]
        for k in range(nv):
            K[c, k, k] += k_c * Kc[k, k]
            for m in range(k):
                w = k_c * Kc[k, m]
                K[c, k, m] += w
                K[c, m, k] += w


def add_contraction_forces(torque, K, J, support, P, joint, d, k_c: float) -> None:
    """Add the torque and stiffness of the contraction forces (§2.5) at control points P
    (n, C, 3) on joints ``joint`` (C,), with the planned spacing d (n-1, C): the compiled form of
    ``add_contraction(..., contraction_force(P, d, k_c), k_c)``."""
    _contraction_rows_kernel(
        _f64(J), _f64(support), _f64(P), np.ascontiguousarray(joint, np.int64), _f64(d), float(k_c), torque, K
    )


@jit
def _potentials_and_step(Q, lower, upper, k_l, margin, Q_des, k_p, k_t, M, K, torque, step, max_step, A, dq):
    """Add the joint-limit, posture and tension potentials to ``torque`` and ``K`` (in place),
    then solve ``(M + step K) dq = step torque`` (Cholesky, in the scratch A) and scale dq to
    ``max_step``. Returns False at the first matrix that is not positive definite (the caller
    decides)."""
    n, nv = Q.shape
    for c in range(n):
        if k_t > 0.0 and 0 < c < n - 1:  # toward the chord point (chord_points), stiffness k_t I
            d_prev = d_next = 0.0
            for k in range(nv):
                d_prev += (Q[c, k] - Q[c - 1, k]) ** 2
                d_next += (Q[c + 1, k] - Q[c, k]) ** 2
            d_prev, d_next = np.sqrt(d_prev), np.sqrt(d_next)
            total = d_prev + d_next
            ratio = d_prev / total if total > _STILL else 0.5
            for k in range(nv):
                chord = Q[c - 1, k] + ratio * (Q[c + 1, k] - Q[c - 1, k])
                torque[c, k] += k_t * (chord - Q[c, k])
                K[c, k, k] += k_t
        for k in range(nv):
            lo, hi = Q[c, k] - lower[k], upper[k] - Q[c, k]
            if lo < margin:
                torque[c, k] += k_l * (margin - lo)
            if hi < margin:
                torque[c, k] -= k_l * (margin - hi)
            if lo < margin or hi < margin:
                K[c, k, k] += k_l
            if k_p > 0.0:
                torque[c, k] += k_p * (Q_des[c, k] - Q[c, k])
                K[c, k, k] += k_p
        for k in range(nv):
            for m in range(nv):
                A[c, k, m] = M[c, k, m] + step * K[c, k, m]
            dq[c, k] = step * torque[c, k]
    if not _cholesky_solve(A, dq):
        return False
    _cap(dq, max_step)
    return True


@jit
def _cap(dq, max_step):
    """Scale each configuration's displacement (n, nv) so that no joint moves more than max_step:
    ``dq * min(1, max_step / max|dq|)`` as :func:`joint_displacement` has it, a row with a NaN
    all NaN (``np.max`` and ``np.minimum`` propagate it)."""
    for c in range(dq.shape[0]):
        peak = 0.0
        for k in range(dq.shape[1]):
            a = abs(dq[c, k])
            if math.isnan(a) or math.isnan(peak):
                peak = math.nan
            elif a > peak:
                peak = a
        if not peak <= max_step:  # beyond it, or NaN
            scale = max_step / peak
            for k in range(dq.shape[1]):
                dq[c, k] *= scale


def cap_steps(dq: np.ndarray, max_step: float) -> np.ndarray:
    """``dq`` (n, nv) scaled in place, each configuration's step as a whole (direction kept), so
    that no joint moves more than ``max_step`` [rad or m] (:func:`_cap`); returns it."""
    _cap(dq, float(max_step))
    return dq


def potentials_and_step(
    Q,
    lower,
    upper,
    k_limit: float,
    margin: float,
    Q_desired,
    k_posture: float,
    M,
    K,
    torque,
    step: float,
    max_step: float,
    k_tension: float = 0.0,
) -> np.ndarray:
    """:func:`joint_displacement` with the joint-limit (:func:`joint_limit_torque`,
    :func:`joint_limit_stiffness`), posture (:func:`posture_torque`, stiffness ``k_posture I``)
    and tension (``k_tension (chord_points(Q) - Q)``, stiffness ``k_tension I`` on the inner
    configurations) potentials added to ``torque`` and ``K`` first (in place), compiled."""
    n, nv = Q.shape
    dq, A = np.empty((n, nv)), np.empty((n, nv, nv))
    M64 = _f64(M)
    if _potentials_and_step(
        _f64(Q), _f64(lower), _f64(upper), float(k_limit), float(margin), _f64(Q_desired), float(k_posture),
        float(k_tension), M64, K, torque, float(step), float(max_step), A, dq,
    ):  # fmt: skip
        return dq
    return joint_displacement(M64, K, torque, step, max_step)  # not positive definite: LU decides
