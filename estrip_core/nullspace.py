"""The task servo's arithmetic, compiled: ``N dq0 + Jbar e`` per configuration (Eqs. (6)-(7)),
and the end-effector task's Jacobian and pose error (:func:`frame_terms`).

:func:`estrip_core.task.dynamically_consistent_inverse` and
:func:`~estrip_core.task.null_space_projector` state the mathematics in numpy; an update in
``end_effector`` mode calls them on (n, 6, nv) Jacobians and (n, nv, nv) inertias, and numpy's
batched ``solve`` and ``eigh`` plus the einsums around them cost ~40 small array calls per
update whose fixed cost dominated the arithmetic of a 6 x 6 problem. This kernel does the same
arithmetic per configuration in one compiled loop:

1. the held joints are taken out of the mechanism (their Jacobian columns zero, their inertia
   rows and columns replaced by the identity's), as the numpy path does;
2. ``A = L L^T`` by Cholesky (A is symmetric positive definite: a ``crba`` inertia) and
   ``Y = L^-1 J^T``, all m columns in one substitution (:mod:`estrip_core.cholesky`);
3. ``G = J A^-1 J^T = Y^T Y`` (the inverse task-space inertia, m x m, symmetric as computed),
   and ``Lambda`` applied to the task-space residual: by Cholesky where G is provably well
   conditioned (the damping would change the result by less than ``DAMPING_TOLERANCE``,
   relative; see :func:`_well_conditioned_solve`), otherwise diagonalised by cyclic Jacobi
   rotations (exact to rounding for m <= 6; numba's ``eigh`` needs SciPy's LAPACK, which is not
   a dependency), each eigenvalue ``s`` replaced by ``s / (s^2 + lambda^2)`` with ``lambda =
   damping * s_max``: ``Lambda`` as in the numpy path;
4. ``dq = dq0 + Jbar (e - J dq0)`` with ``Jbar = A^-1 J^T Lambda``, applied as ``L^-T (Y
   (Lambda r))``: one back substitution, and neither N nor Jbar formed.

Where an inertia is not positive definite (a NaN in, a singular matrix), the kernel says so and
the caller takes the numpy path, which decides with LU as before.
"""

from __future__ import annotations

import math

import numpy as np

from .cholesky import backward_vector, factor, forward, solve_vector
from .forces import cap_steps
from .jit import jit

#: Jacobi sweeps at most (a 6 x 6 symmetric matrix converges in 5-8).
JACOBI_SWEEPS = 30

#: Largest relative difference from the damped ``Lambda`` that the plain Cholesky solve of a
#: well-conditioned ``G`` may make (see :func:`_well_conditioned_solve`).
DAMPING_TOLERANCE = 1e-8


@jit
def _jacobi_eigen(G, V):
    """Diagonalise the symmetric G (m, m) in place by cyclic Jacobi rotations: on return its
    diagonal holds the eigenvalues and V (m, m) the eigenvectors (columns)."""
    m = G.shape[0]
    for i in range(m):
        for j in range(m):
            V[i, j] = 1.0 if i == j else 0.0
    for _ in range(JACOBI_SWEEPS):
        off = 0.0
        diag = 0.0
        for i in range(m):
            diag += G[i, i] * G[i, i]
            for j in range(i + 1, m):
                off += G[i, j] * G[i, j]
        if not off > 1e-32 * diag:  # converged (and stops on NaN)
            return
        for p in range(m - 1):
            for q in range(p + 1, m):
                apq = G[p, q]
                if apq == 0.0:
                    continue
                theta = (G[q, q] - G[p, p]) / (2.0 * apq)
                if abs(theta) > 1e150:
                    t = 0.5 / theta
                else:
                    t = 1.0 / (abs(theta) + math.sqrt(theta * theta + 1.0))
                    if theta < 0.0:
                        t = -t
                c = 1.0 / math.sqrt(t * t + 1.0)
                s = t * c
                for k in range(m):  # G <- G R (columns p, q)
                    gkp = G[k, p]
                    gkq = G[k, q]
                    G[k, p] = c * gkp - s * gkq
                    G[k, q] = s * gkp + c * gkq
                for k in range(m):  # G <- R^T G (rows p, q)
                    gpk = G[p, k]
                    gqk = G[q, k]
                    G[p, k] = c * gpk - s * gqk
                    G[q, k] = s * gpk + c * gqk
                G[p, q] = 0.0  # zero in exact arithmetic: the rotation was chosen for it
                G[q, p] = 0.0
                for k in range(m):  # V <- V R
                    vkp = V[k, p]
                    vkq = V[k, q]
                    V[k, p] = c * vkp - s * vkq
                    V[k, q] = s * vkp + c * vkq


@jit
def _well_conditioned_solve(G, r, L, dinv, W, damping):
    """``r <- G^-1 r`` by Cholesky where that is ``Lambda r`` to a relative ``DAMPING_TOLERANCE``.

    With ``G = L L^T``, ``s_max <= trace G`` and ``1 / s_min <= trace G^-1 = ||L^-1||_F^2``, so
    ``kappa = trace G * trace G^-1`` bounds G's condition number. The damped inverse scales
    each eigen-direction by ``s^2 / (s^2 + lambda^2)`` relative to the exact one, with
    ``lambda = damping * s_max``: off by at most ``(damping * kappa)^2``, which is below the
    tolerance when ``kappa <= sqrt(DAMPING_TOLERANCE) / damping``. Returns False (r untouched)
    where G is not positive definite or not that well conditioned: Jacobi decides there.
    L, W (m, m) and dinv (m,) are scratch."""
    m = G.shape[0]
    if not factor(G, L, dinv):
        return False
    trace = 0.0
    for i in range(m):
        trace += G[i, i]
        for j in range(m):
            W[i, j] = 1.0 if i == j else 0.0
    forward(L, dinv, W)  # W = L^-1 (lower triangular; the zeros above stay zero)
    trace_inv = 0.0
    for i in range(m):
        for j in range(i + 1):
            trace_inv += W[i, j] * W[i, j]
    if not trace * trace_inv * damping <= math.sqrt(DAMPING_TOLERANCE):
        return False
    solve_vector(L, dinv, r)
    return True


@jit
def _null_space_step_kernel(J, A, held, dq0, e, damping, out):
    """See the module docstring; ``out`` (n, nv). Returns False at the first configuration whose
    inertia is not positive definite (``out`` then incomplete)."""
    n, m, nv = J.shape
    Ah = np.empty((nv, nv))
    dinv = np.empty(nv)
    Y = np.empty((nv, m))  # Jh^T, then L^-1 Jh^T (A = L L^T)
    G = np.empty((m, m))
    V = np.empty((m, m))
    Lg = np.empty((m, m))
    W = np.empty((m, m))
    ginv = np.empty(m)
    inv = np.empty(m)
    r = np.empty(m)
    y = np.empty(m)
    z = np.empty(nv)
    for c in range(n):
        for k in range(nv):
            for i in range(m):
                Y[k, i] = 0.0 if held[c, k] else J[c, i, k]
        for i in range(nv):  # the decoupled inertia (lower triangle: all factor reads)
            for j in range(i + 1):
                if held[c, i] or held[c, j]:
                    Ah[i, j] = 1.0 if i == j else 0.0
                else:
                    Ah[i, j] = A[c, i, j]
        if not factor(Ah, Ah, dinv):
            return False
        for i in range(m):  # r = e - Jh dq0
            s = e[c, i]
            for k in range(nv):
                s -= Y[k, i] * dq0[c, k]
            r[i] = s
        forward(Ah, dinv, Y)
        for i in range(m):  # G = Jh A^-1 Jh^T = Y^T Y: symmetric as computed
            for j in range(i, m):
                s = 0.0
                for k in range(nv):
                    s += Y[k, i] * Y[k, j]
                G[i, j] = s
                G[j, i] = s
        if not _well_conditioned_solve(G, r, Lg, ginv, W, damping):  # else r = G^-1 r already
            _jacobi_eigen(G, V)
            s_max = 0.0
            for i in range(m):
                inv[i] = max(G[i, i], 0.0)
                s_max = max(s_max, inv[i])
            lam2 = max((damping * s_max) ** 2, 1e-30)
            for i in range(m):
                inv[i] = inv[i] / (inv[i] * inv[i] + lam2)
            for j in range(m):  # y = Lambda r = V diag(inv) V^T r
                s = 0.0
                for i in range(m):
                    s += V[i, j] * r[i]
                y[j] = inv[j] * s
            for i in range(m):
                s = 0.0
                for j in range(m):
                    s += V[i, j] * y[j]
                r[i] = s
        for k in range(nv):  # X (Lambda r) = A^-1 Jh^T (Lambda r) = L^-T (Y (Lambda r))
            s = 0.0
            for i in range(m):
                s += Y[k, i] * r[i]
            z[k] = s
        backward_vector(Ah, dinv, z)
        for k in range(nv):  # dq = dq0 + X (Lambda r)
            out[c, k] = dq0[c, k] + z[k]
    return True


def null_space_step(
    J: np.ndarray, A: np.ndarray, held: np.ndarray, dq0: np.ndarray, e: np.ndarray, damping: float
) -> np.ndarray | None:
    """``N dq0 + Jbar e`` (Eqs. (6)-(7)) per configuration, the joints ``held`` taken out.

    Args:
        J: task Jacobians, (n, m, nv); A: joint-space inertia, (n, nv, nv); held: (n, nv) bool;
        dq0: null-space displacements, (n, nv); e: task-space displacements, (n, m);
        damping: relative damping of ``Lambda``'s inverse (see the module docstring).

    Returns:
        The displacements (n, nv), or None where an inertia is not positive definite (the
        caller decides with LU).
    """
    n, m, nv = J.shape
    out = np.empty((n, nv))
    ok = _null_space_step_kernel(
        np.ascontiguousarray(J, dtype=np.float64),
        np.ascontiguousarray(A, dtype=np.float64),
        np.ascontiguousarray(held, dtype=np.bool_),
        np.ascontiguousarray(dq0, dtype=np.float64),
        np.ascontiguousarray(e, dtype=np.float64),
        float(damping),
        out,
    )
    return out if ok else None


# -- the servo's blend and its limit pass --------------------------------------------------------


@jit
def _blend_and_press_kernel(w, dq_task, dQ, Q, lower, upper, held, dq, pressed):
    """``dq = w dq_task + (1 - w) dQ`` per configuration, and ``pressed``: the joints that step
    would push onto or past a limit; returns how many of them are not ``held`` already."""
    new = 0
    for c in range(dq.shape[0]):
        a = w[c]
        for k in range(dq.shape[1]):
            d = a * dq_task[c, k] + (1.0 - a) * dQ[c, k]
            dq[c, k] = d
            q = Q[c, k] + d
            p = (q <= lower[k] and d < 0.0) or (q >= upper[k] and d > 0.0)
            pressed[c, k] = p
            if p and not held[c, k]:
                new += 1
    return new


def blend_and_press(
    w: np.ndarray,
    dq_task: np.ndarray,
    dQ: np.ndarray,
    Q: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    held: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, int]:
    """The servo's displacement ``w dq_task + (1 - w) dQ`` (n, nv) for weights w (n,), the joints
    it presses against a limit (n, nv) bool, and how many of those are not ``held`` yet."""
    f64 = np.float64
    dq = np.empty(dQ.shape)
    pressed = np.empty(dQ.shape, dtype=np.bool_)
    new = _blend_and_press_kernel(
        np.ascontiguousarray(w, dtype=f64), np.ascontiguousarray(dq_task, dtype=f64),
        np.ascontiguousarray(dQ, dtype=f64), np.ascontiguousarray(Q, dtype=f64),
        np.ascontiguousarray(lower, dtype=f64), np.ascontiguousarray(upper, dtype=f64),
        np.ascontiguousarray(held, dtype=np.bool_), dq, pressed,
    )  # fmt: skip
    return dq, pressed, int(new)


def hold_and_cap(dq: np.ndarray, held: np.ndarray, max_step: float) -> np.ndarray:
    """``dq`` (n, nv) in place with the ``held`` joints zeroed, each configuration's step
    scaled (direction kept) so that no joint moves more than ``max_step`` [rad or m], as
    ``dq * min(1, max_step / max|dq|)`` (a NaN step stays NaN; :func:`forces.cap_steps`, the
    implicit step's own cap)."""
    dq[held] = 0.0
    return cap_steps(dq, max_step)


# -- the end-effector task's Jacobian and error, fused ----------------------------------------------

#: Below this sin(theta) the rotation vector's scale uses its series (as ``task.log3``).
_SMALL_SIN = 1e-6


@jit
def _frame_terms_kernel(joint_pos, joint_rot, J, support, joint, local_pos, local_rot, p_ref, R_ref, Jt, e):
    """``task.frame_poses``, ``frame_jacobian`` and ``pose_error`` in one pass per configuration.
    Writes Jt (n, 6, nv) and e (n, 6); returns the configurations whose orientation error is
    within 1e-3 rad of pi (n,) bool, where the antisymmetric part vanishes and ``pin.log3`` decides."""
    n = J.shape[0]
    nv = J.shape[2]
    near_pi = np.zeros(n, dtype=np.bool_)
    R = np.empty((3, 3))
    E = np.empty((3, 3))
    for c in range(n):
        for i in range(3):  # the frame: R = R_j local_rot, p = R_j local_pos + p_j
            s = joint_pos[c, joint, i]
            for k in range(3):
                s += joint_rot[c, joint, i, k] * local_pos[k]
            e[c, i] = p_ref[c, i] - s
            for j in range(3):
                r = 0.0
                for k in range(3):
                    r += joint_rot[c, joint, i, k] * local_rot[k, j]
                R[i, j] = r
        p0 = p_ref[c, 0] - e[c, 0]
        p1 = p_ref[c, 1] - e[c, 1]
        p2 = p_ref[c, 2] - e[c, 2]
        for k in range(nv):  # LOCAL_WORLD_ALIGNED: v = J_v + J_w x p, w = J_w, supporting joints only
            m = support[k]
            w0 = J[c, 3, k] * m
            w1 = J[c, 4, k] * m
            w2 = J[c, 5, k] * m
            Jt[c, 0, k] = J[c, 0, k] * m + (w1 * p2 - w2 * p1)
            Jt[c, 1, k] = J[c, 1, k] * m + (w2 * p0 - w0 * p2)
            Jt[c, 2, k] = J[c, 2, k] * m + (w0 * p1 - w1 * p0)
            Jt[c, 3, k] = w0
            Jt[c, 4, k] = w1
            Jt[c, 5, k] = w2
        for i in range(3):  # E = R_ref R^T
            for j in range(3):
                s = 0.0
                for k in range(3):
                    s += R_ref[c, i, k] * R[j, k]
                E[i, j] = s
        cos = (E[0, 0] + E[1, 1] + E[2, 2] - 1.0) / 2.0
        if cos > 1.0:  # clipped as np.clip does (a NaN passes through both tests, stays NaN)
            cos = 1.0
        elif cos < -1.0:
            cos = -1.0
        theta = math.acos(cos)
        sin = math.sin(theta)
        if sin < _SMALL_SIN:
            scale = 0.5 + theta * theta / 12.0
            near_pi[c] = theta > math.pi - 1e-3
        else:
            scale = theta / (2.0 * sin)
        e[c, 3] = (E[2, 1] - E[1, 2]) * scale
        e[c, 4] = (E[0, 2] - E[2, 0]) * scale
        e[c, 5] = (E[1, 0] - E[0, 1]) * scale
    return near_pi


def frame_terms(
    joint_pos: np.ndarray,
    joint_rot: np.ndarray,
    J: np.ndarray,
    support: np.ndarray,
    joint: int,
    local_pos: np.ndarray,
    local_rot: np.ndarray,
    p_ref: np.ndarray,
    R_ref: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The end-effector task's LOCAL_WORLD_ALIGNED Jacobian (n, 6, nv), pose error (n, 6) and
    the configurations (n,) bool whose orientation error is near pi (see the kernel), for
    joint frames (n, nj, 3) / (n, nj, 3, 3), WORLD joint Jacobians (n, 6, nv), the frame's
    ``support`` row (nv,) and placement on ``joint``, and the reference pose (n, 3) / (n, 3, 3)."""
    n, _, nv = J.shape
    Jt = np.empty((n, 6, nv))
    e = np.empty((n, 6))
    f64 = np.float64
    near_pi = _frame_terms_kernel(
        np.ascontiguousarray(joint_pos, dtype=f64),
        np.ascontiguousarray(joint_rot, dtype=f64),
        np.ascontiguousarray(J, dtype=f64),
        np.ascontiguousarray(support, dtype=f64),
        int(joint),
        np.ascontiguousarray(local_pos, dtype=f64),
        np.ascontiguousarray(local_rot, dtype=f64),
        np.ascontiguousarray(p_ref, dtype=f64),
        np.ascontiguousarray(R_ref, dtype=f64),
        Jt,
        e,
    )
    return Jt, e, near_pi
