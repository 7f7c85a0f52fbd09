"""Task frames, their Jacobians and the dynamically consistent null space (paper §3, Eqs. (4)-(7))."""

import numpy as np
import pinocchio as pin
import pytest

from estrip_core import SceneError
from estrip_core import task as tasks
from estrip_core.kinematics import BatchKinematics, support_matrix
from estrip_core.task import Task


def _random_q(robot, rng, n):
    lo, hi = np.maximum(robot.lower, -3.0), np.minimum(robot.upper, 3.0)
    return lo + rng.random((n, robot.nq)) * (hi - lo)


def _frame_pose(robot, q, name):
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, q)
    M = data.oMf[robot.model.getFrameId(name)]
    return M.translation.copy(), M.rotation.copy()


@pytest.mark.parametrize("name", ["mobile_ur5", "panda"])
def test_frame_pose_and_jacobian_match_pinocchio_and_finite_differences(name, request):
    robot = request.getfixturevalue(name)
    rng = np.random.default_rng(3)
    task = Task.build(robot, "end_effector")
    Q = _random_q(robot, rng, 5)
    kin = BatchKinematics(robot, 8).compute(Q, jacobians=True)
    pos, rot = tasks.frame_poses(kin.joint_pos, kin.joint_rot, task)
    J = tasks.frame_jacobian(kin.J, support_matrix(robot.model), task.joint, pos)
    data = robot.model.createData()
    fid = robot.model.getFrameId(task.frame)
    eps = 1e-6
    for i, q in enumerate(Q):
        p_ref, R_ref = _frame_pose(robot, q, task.frame)
        np.testing.assert_allclose(pos[i], p_ref, atol=1e-12)
        np.testing.assert_allclose(rot[i], R_ref, atol=1e-12)
        J_pin = pin.computeFrameJacobian(robot.model, data, q, fid, pin.LOCAL_WORLD_ALIGNED)
        np.testing.assert_allclose(J[i], J_pin, atol=1e-10)
        for k in range(robot.nq):  # columns against central differences of the pose
            dq = np.zeros(robot.nq)
            dq[k] = eps
            p1, R1 = _frame_pose(robot, q + dq, task.frame)
            p0, R0 = _frame_pose(robot, q - dq, task.frame)
            np.testing.assert_allclose((p1 - p0) / (2 * eps), J[i, :3, k], atol=1e-6)
            np.testing.assert_allclose(pin.log3(R1 @ R0.T) / (2 * eps), J[i, 3:, k], atol=1e-6)


def test_log3_and_pose_error_match_pinocchio():
    rng = np.random.default_rng(5)
    w = rng.normal(size=(50, 3)) * rng.random((50, 1)) * 3.0
    w[0] = 0.0
    w[1] = [1e-9, 0, 0]
    R = np.array([pin.exp3(x) for x in w])
    got = tasks.log3(R)
    want = np.array([pin.log3(r) for r in R])
    np.testing.assert_allclose(got, want, atol=1e-7)
    p = rng.normal(size=(50, 3))
    e = tasks.pose_error(p, R, p + 0.1, R)
    np.testing.assert_allclose(e, np.tile([0.1, 0.1, 0.1, 0, 0, 0], (50, 1)), atol=1e-12)


def test_dynamically_consistent_inverse_and_projector_identities(mobile_ur5):
    robot = mobile_ur5
    rng = np.random.default_rng(7)
    task = Task.build(robot, "end_effector")
    Q = _random_q(robot, rng, 6)
    kin = BatchKinematics(robot, 8).compute(Q, jacobians=True, inertia=True)
    pos, _ = tasks.frame_poses(kin.joint_pos, kin.joint_rot, task)
    J = tasks.frame_jacobian(kin.J, support_matrix(robot.model), task.joint, pos)
    A = kin.M
    Jbar, Lam = tasks.dynamically_consistent_inverse(J, A)
    N = tasks.null_space_projector(J, Jbar)
    eye6 = np.eye(6)[None]
    for i in range(len(Q)):  # Eq. (4): Lambda = (J A^-1 J^T)^-1, Eq. (7): Jbar = A^-1 J^T Lambda
        Ai = np.linalg.inv(A[i])
        Lam_exact = np.linalg.inv(J[i] @ Ai @ J[i].T)
        # Equal up to the damping, which is relative to the largest eigenvalue.
        np.testing.assert_allclose(Lam[i], Lam_exact, atol=1e-5 * np.abs(Lam_exact).max())
        np.testing.assert_allclose(Jbar[i], Ai @ J[i].T @ Lam[i], rtol=1e-9, atol=1e-12)
        # Eq. (6): N A^-1 = A^-1 (I - J^T Jbar^T): null-space displacements are Eq. (6)'s torques.
        lhs = N[i] @ Ai
        rhs = Ai @ (np.eye(robot.nq) - J[i].T @ Jbar[i].T)
        np.testing.assert_allclose(lhs, rhs, atol=1e-9)
    np.testing.assert_allclose(J @ Jbar, np.broadcast_to(eye6, (len(Q), 6, 6)), atol=1e-8)  # generalised inverse
    np.testing.assert_allclose(J @ N, 0.0, atol=1e-8)  # the task frame does not move
    np.testing.assert_allclose(N @ N, N, atol=1e-8)  # a projector
    # A null-space step really leaves the frame still (to second order).
    dq = np.einsum("nkl,nl->nk", N, rng.normal(size=Q.shape)) * 1e-4
    for i, q in enumerate(Q):
        p0, R0 = _frame_pose(robot, q, task.frame)
        p1, R1 = _frame_pose(robot, q + dq[i], task.frame)
        assert np.linalg.norm(p1 - p0) < 1e-6 and np.linalg.norm(pin.log3(R1 @ R0.T)) < 1e-6


def test_damped_inverse_is_finite_at_a_singularity(ur5):
    robot = ur5
    task = Task.build(robot, "end_effector")
    q = np.zeros((2, robot.nq))  # the UR5 stretched out: a singular arm
    q[1, 2] = 1e-9
    kin = BatchKinematics(robot, 4).compute(q, jacobians=True, inertia=True)
    pos, _ = tasks.frame_poses(kin.joint_pos, kin.joint_rot, task)
    J = tasks.frame_jacobian(kin.J, support_matrix(robot.model), task.joint, pos)
    assert np.linalg.matrix_rank(J[0], tol=1e-6) < 6
    Jbar, Lam = tasks.dynamically_consistent_inverse(J, kin.M)
    N = tasks.null_space_projector(J, Jbar)
    assert np.all(np.isfinite(Jbar)) and np.all(np.isfinite(Lam)) and np.all(np.isfinite(N))
    zero = tasks.dynamically_consistent_inverse(np.zeros((1, 6, robot.nq)), kin.M[:1])[0]
    assert np.all(zero == 0.0)


def test_task_build_rejects_bad_input(mobile_ur5, ur5):
    with pytest.raises(SceneError, match="task.frame"):
        Task.build(mobile_ur5, "end_effector", "nope")
    with pytest.raises(SceneError, match="task.mode"):
        Task.build(mobile_ur5, "fly")
    with pytest.raises(SceneError, match="base"):
        Task.build(ur5, "base")
    with pytest.raises(SceneError, match="task.posture"):
        Task.build(mobile_ur5, "base", posture=np.full(9, np.nan))
    base = Task.build(mobile_ur5, "base")
    assert base.dim == 3 and list(base.base_dofs) == [0, 1, 2]
    assert Task.build(mobile_ur5, "end_effector").frame == mobile_ur5.tool_frame


def test_projection_onto_the_task_reaches_the_planned_frame_and_holds_locked_joints(mobile_ur5):
    """TaskServo.project (task-constrained sampling's projection): configurations 0.2-0.3 rad
    off the plan end on the planned tool pose, by Newton steps through the servo."""
    from estrip_core.plan import PlannedPath

    q0 = np.array([0.0, 0.0, 0.0, 0.0, -1.2, 1.5, -0.3, 1.57, 0.0])
    q1 = q0.copy()
    q1[0] = 2.0
    plan = PlannedPath(mobile_ur5, np.stack([q0, q1]))
    task = Task.build(mobile_ur5, "end_effector", "tool0")
    locked = np.zeros(mobile_ur5.nq, dtype=bool)
    locked[8] = True  # the last wrist joint
    servo = tasks.make_servo(mobile_ur5, task, plan, locked)
    u = np.linspace(0.1, 0.9, 6)
    rng = np.random.default_rng(3)
    Q = plan.at(u) + rng.uniform(0.2, 0.3, (6, mobile_ur5.nq)) * rng.choice([-1, 1], (6, mobile_ur5.nq))
    Q[:, 8] = 0.0
    P, e_pos = servo.project(Q, u)
    assert e_pos.max() < 1e-6
    np.testing.assert_array_equal(P[:, 8], 0.0)
    # Checked with Pinocchio, independently of the servo's own error.
    model, data = mobile_ur5.model, mobile_ur5.model.createData()
    fid = model.getFrameId("tool0")
    for q, q_ref in zip(P, plan.at(u), strict=True):
        pin.framesForwardKinematics(model, data, q_ref)
        ref = data.oMf[fid].copy()
        pin.framesForwardKinematics(model, data, q)
        assert np.linalg.norm(data.oMf[fid].translation - ref.translation) < 1e-6
        assert np.linalg.norm(pin.log3(ref.rotation.T @ data.oMf[fid].rotation)) < 1e-5


def test_suspension_update_is_its_rule_per_configuration():
    """Suspension.update (compiled) against the rule written with arrays, over random sequences
    of clearances, with and without obstacles and resumable configurations; and its reads
    without interpolation while everything is on equal the interpolated ones."""
    from estrip_core.params import StripParams

    p = StripParams()
    rng = np.random.default_rng(6)
    u = np.linspace(0.0, 1.0, 12)
    s = tasks.Suspension(u)
    w_prev, off_prev = np.ones(12), np.zeros(12, dtype=bool)
    went_off = came_back = 0
    for step in range(200):
        planned = rng.uniform(0.0, 2.0 * p.task_resume, 12)
        actual = None if step % 7 == 0 else rng.uniform(0.0, 2.0 * p.task_resume, 12)
        resumable = None if step % 3 else rng.random(12) < 0.5
        still = off_prev & (planned < p.task_resume)
        if actual is not None:
            still |= off_prev & (actual < p.task_resume)
        if resumable is not None:
            still &= ~resumable
        off = (planned < p.task_suspend) | still
        if actual is not None:
            off |= actual < p.task_yield
        want = np.where(off, 0.0, np.minimum(1.0, w_prev + p.task_ramp))
        got = s.update(u, planned, actual, p, resumable)
        np.testing.assert_array_equal(got, want)
        np.testing.assert_array_equal(s.suspended(u), off)
        went_off += int((off & ~off_prev).sum())
        came_back += int((~off & off_prev).sum())
        w_prev, off_prev = want, off
    assert went_off > 20 and came_back > 20
    s.update(u, np.full(12, 1.0), np.full(12, 1.0), p)  # everything clear: ramps back to 1
    for _ in range(int(np.ceil(1.0 / p.task_ramp)) + 1):
        s.update(u, np.full(12, 1.0), np.full(12, 1.0), p)
    v = np.linspace(0.0, 1.0, 31)
    assert s._on
    np.testing.assert_array_equal(s.weights(v), np.interp(v, s.u, s.weight))
    np.testing.assert_array_equal(s.suspended(v), np.interp(v, s.u, s.off.astype(float)) > 0.5)
