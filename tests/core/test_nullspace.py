"""The compiled task-consistent step (:mod:`estrip_core.nullspace`) against its numpy statement."""

import numpy as np
import pinocchio as pin
import pytest

from estrip_core import task as tasks
from estrip_core.kinematics import BatchKinematics, support_matrix
from estrip_core.nullspace import DAMPING_TOLERANCE, _jacobi_eigen, frame_terms, null_space_step
from estrip_core.plan import PlannedPath
from estrip_core.task import DAMPING, Task


def _task_problem(robot, rng, n, mode="end_effector"):
    lo, hi = np.maximum(robot.lower, -3.0), np.minimum(robot.upper, 3.0)
    Q = lo + rng.random((n, robot.nq)) * (hi - lo)
    kin = BatchKinematics(robot, n).compute(Q, jacobians=True, inertia=True)
    task = Task.build(robot, mode)
    pos, _ = tasks.frame_poses(kin.joint_pos, kin.joint_rot, task)
    J = tasks.frame_jacobian(kin.J, support_matrix(robot.model), task.joint, pos)
    return J, kin.M


@pytest.mark.parametrize("name", ["mobile_ur5", "panda"])
def test_kernel_equals_the_numpy_statement(name, request):
    robot = request.getfixturevalue(name)
    rng = np.random.default_rng(11)
    n = 40
    J, M = _task_problem(robot, rng, n)
    dq0 = rng.normal(size=(n, robot.model.nv))
    e = rng.normal(size=(n, 6)) * 0.01
    for held in (
        np.zeros((n, robot.model.nv), bool),
        rng.random((n, robot.model.nv)) < 0.3,  # random locked / pressed joints, different per configuration
        np.ones((n, robot.model.nv), bool),  # everything held: nothing moves but dq0 itself
    ):
        want = tasks.null_space_displacement(J, M, held, dq0, e)
        got = null_space_step(J, M, held, dq0, e, DAMPING)
        assert got is not None
        # Within the damping's documented share (the kernel solves well-conditioned G exactly).
        np.testing.assert_allclose(got, want, rtol=1e-7, atol=10 * DAMPING_TOLERANCE * max(1.0, np.abs(want).max()))
    # Held joints never move beyond what dq0 gives them (the servo zeroes dq0 there).
    held = rng.random((n, robot.model.nv)) < 0.3
    dq0[held] = 0.0
    got = null_space_step(J, M, held, dq0, e, DAMPING)
    assert got is not None and np.all(got[held] == 0.0)


def test_kernel_at_singular_and_rank_deficient_jacobians(ur5):
    robot = ur5
    q = np.zeros((3, robot.nq))  # the UR5 stretched out: singular
    q[1, 2] = 1e-9
    kin = BatchKinematics(robot, 4).compute(q, jacobians=True, inertia=True)
    task = Task.build(robot, "end_effector")
    pos, _ = tasks.frame_poses(kin.joint_pos, kin.joint_rot, task)
    J = tasks.frame_jacobian(kin.J, support_matrix(robot.model), task.joint, pos)
    J[2] = 0.0  # no Jacobian at all: Lambda's damped inverse is zero, the step is dq0
    held = np.zeros((3, robot.model.nv), bool)
    dq0 = np.ones((3, robot.model.nv)) * 0.01
    e = np.full((3, 6), 0.02)
    want = tasks.null_space_displacement(J, kin.M, held, dq0, e)
    got = null_space_step(J, kin.M, held, dq0, e, DAMPING)
    assert got is not None and np.all(np.isfinite(got))
    np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-8)
    np.testing.assert_array_equal(got[2], dq0[2])


def test_kernel_refuses_an_inertia_that_is_not_positive_definite(panda):
    rng = np.random.default_rng(2)
    J, M = _task_problem(panda, rng, 3)
    held = np.zeros((3, panda.model.nv), bool)
    dq0, e = np.zeros((3, panda.model.nv)), np.zeros((3, 6))
    bad = M.copy()
    bad[1, 0, 0] = -1.0
    assert null_space_step(J, bad, held, dq0, e, DAMPING) is None
    bad[1, 0, 0] = np.nan
    assert null_space_step(J, bad, held, dq0, e, DAMPING) is None


def test_jacobi_diagonalises_symmetric_matrices():
    rng = np.random.default_rng(5)
    for m in (1, 2, 3, 6):
        for _ in range(50):
            B = rng.normal(size=(m, m))
            G = B @ B.T if rng.random() < 0.5 else B + B.T  # definite and indefinite
            if rng.random() < 0.2:
                G[0] = G[:, 0] = 0.0  # a zero eigenvalue, exactly
            work, V = G.copy(), np.empty((m, m))
            _jacobi_eigen(work, V)
            s = np.diag(work)
            np.testing.assert_allclose(V @ np.diag(s) @ V.T, G, atol=1e-10 * max(1.0, np.abs(G).max()))
            np.testing.assert_allclose(V.T @ V, np.eye(m), atol=1e-12)
            np.testing.assert_allclose(np.sort(s), np.linalg.eigvalsh(G), atol=1e-10 * max(1.0, np.abs(G).max()))


@pytest.mark.parametrize("name", ["mobile_ur5", "panda"])
def test_fused_frame_terms_equal_the_numpy_functions(name, request):
    robot = request.getfixturevalue(name)
    rng = np.random.default_rng(4)
    n = 30
    lo, hi = np.maximum(robot.lower, -3.0), np.minimum(robot.upper, 3.0)
    Q = lo + rng.random((n, robot.nq)) * (hi - lo)
    kin = BatchKinematics(robot, n).compute(Q, jacobians=True)
    task = Task.build(robot, "end_effector")
    support = support_matrix(robot.model)
    pos, rot = tasks.frame_poses(kin.joint_pos, kin.joint_rot, task)
    # References: random poses, the pose itself (zero error), and a half turn (the near-pi branch).
    ref_pos = pos + rng.normal(size=pos.shape) * 0.1
    ref_rot = np.array([pin.exp3(rng.normal(size=3)) for _ in range(n)]) @ rot
    ref_pos[:3], ref_rot[:3] = pos[:3], rot[:3]
    ref_rot[3:6] = np.array([pin.exp3(np.pi * np.array([0.0, 0.0, 1.0])) @ r for r in rot[3:6]])
    Jt, e, near_pi = frame_terms(
        kin.joint_pos, kin.joint_rot, kin.J, support[task.joint], task.joint, task.local_pos, task.local_rot,
        ref_pos, ref_rot,
    )  # fmt: skip
    np.testing.assert_allclose(Jt, tasks.frame_jacobian(kin.J, support, task.joint, pos), atol=1e-12)
    want = tasks.pose_error(pos, rot, ref_pos, ref_rot)
    assert near_pi[3:6].all() and not near_pi[:3].any() and not near_pi[6:].any()
    far = ~near_pi
    np.testing.assert_allclose(e[far], want[far], atol=1e-10)
    np.testing.assert_allclose(e[:3], 0.0, atol=1e-12)
    # The servo's own entry point settles the near-pi rows as log3 does (the axis from Pinocchio).
    servo = tasks.make_servo(robot, task, PlannedPath(robot, Q[:2]))
    ref = tasks.TaskReference(Q, ref_pos, ref_rot, np.zeros((n, 0, 3)), np.zeros((n, 0, 3)))
    Jt_servo, e_servo = servo.jacobian_error(kin, Q, ref)
    np.testing.assert_array_equal(Jt_servo, Jt)
    np.testing.assert_allclose(e_servo, want, atol=1e-10)
    # A NaN configuration gives a NaN error, never a finite one.
    bad = kin.joint_rot.copy()
    bad[0] = np.nan
    _, e_nan, _ = frame_terms(
        kin.joint_pos, bad, kin.J, support[task.joint], task.joint, task.local_pos, task.local_rot, ref_pos, ref_rot
    )
    assert np.isnan(e_nan[0, 3:]).all()


def test_cholesky_factor_and_substitutions_equal_numpy():
    from estrip_core.cholesky import backward_vector, factor, forward, forward_vector, solve_vector

    rng = np.random.default_rng(8)
    for k in (1, 3, 6, 9):
        B = rng.normal(size=(k, k))
        M = B @ B.T + 0.1 * np.eye(k)
        L, dinv = np.zeros((k, k)), np.empty(k)
        assert factor(M, L, dinv)
        want = np.linalg.cholesky(M)
        np.testing.assert_allclose(np.tril(L), want, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(dinv, 1.0 / np.diag(want), rtol=1e-14)
        rhs = rng.normal(size=(k, 4))
        Y = rhs.copy()
        forward(L, dinv, Y)
        np.testing.assert_allclose(Y, np.linalg.solve(want, rhs), rtol=1e-10, atol=1e-12)
        b = rhs[:, 0].copy()
        forward_vector(L, dinv, b)
        np.testing.assert_allclose(b, Y[:, 0], rtol=1e-14, atol=1e-15)
        backward_vector(L, dinv, b)
        np.testing.assert_allclose(b, np.linalg.solve(M, rhs[:, 0]), rtol=1e-9, atol=1e-12)
        x = rhs[:, 1].copy()
        solve_vector(L, dinv, x)
        np.testing.assert_allclose(x, np.linalg.solve(M, rhs[:, 1]), rtol=1e-9, atol=1e-12)
        inplace = M.copy()  # the factor may overwrite the matrix it reads
        assert factor(inplace, inplace, dinv)
        np.testing.assert_allclose(np.tril(inplace), want, rtol=1e-12, atol=1e-12)
        bad = M.copy()
        bad[k - 1, k - 1] = -1.0  # not positive definite
        assert not factor(bad, L, dinv)
        bad[k - 1, k - 1] = np.nan
        assert not factor(bad, L, dinv)


def test_the_servo_blend_and_cap_equal_their_numpy_statement():
    from estrip_core.nullspace import blend_and_press, hold_and_cap

    rng = np.random.default_rng(9)
    n, nv = 20, 9
    lower, upper = -np.ones(nv), np.ones(nv)
    Q = rng.uniform(-1.0, 1.0, (n, nv))
    Q[0, 2], Q[1, 3] = -1.0, 0.999  # at a limit, and just below one
    w = rng.uniform(0.0, 1.0, n)
    w[:3] = 1.0
    dq_task, dQ = rng.normal(size=(n, nv)) * 0.05, rng.normal(size=(n, nv)) * 0.05
    dq_task[0, 2], dq_task[1, 3] = -0.01, 0.01  # pushed onto the limit
    held = rng.random((n, nv)) < 0.2
    dq, pressed, new = blend_and_press(w, dq_task, dQ, Q, lower, upper, held)
    want = w[:, None] * dq_task + (1.0 - w[:, None]) * dQ
    np.testing.assert_allclose(dq, want, rtol=1e-15, atol=1e-18)
    want_pressed = ((Q + want <= lower) & (want < 0)) | ((Q + want >= upper) & (want > 0))
    np.testing.assert_array_equal(pressed, want_pressed)
    assert pressed[0, 2] and pressed[1, 3] and new == int((want_pressed & ~held).sum()) > 0
    dq[5, 4] = np.nan  # a NaN step stays NaN, as numpy's max and minimum propagate it
    dq[6] *= 40.0  # well beyond max_step
    expect = dq.copy()
    expect[held] = 0.0
    peak = np.abs(expect).max(axis=-1, keepdims=True)
    expect = expect * np.minimum(1.0, 0.02 / np.maximum(peak, 1e-300))
    got = hold_and_cap(dq, held, 0.02)
    np.testing.assert_allclose(got, expect, rtol=1e-15, atol=0.0)  # NaN in the same places
    assert np.all(np.isnan(got[5])) and np.nanmax(np.abs(got[6])) == pytest.approx(0.02)
    assert np.all(got[held & ~np.isnan(got)] == 0.0)
