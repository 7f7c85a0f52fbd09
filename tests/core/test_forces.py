"""Each force law of §2.5, and the joint-space mapping of Eq. (3), against independent references."""

import numpy as np
import pinocchio as pin
import pytest

from estrip_core import Obstacle, ObstacleSet
from estrip_core import forces as F
from estrip_core.distance import point_distances
from estrip_core.kinematics import BatchKinematics, support_matrix


def test_contraction_force_vanishes_on_the_planned_straight_line():
    rng = np.random.default_rng(0)
    # Unequal spacing along a line: the force keeps the planned ratios, so the plan is at rest.
    s = np.sort(rng.uniform(0, 1, 10))
    P = s[:, None, None] * np.array([[[1.0, 2.0, 0.5]]])
    d = F.plan_spacing(P)
    np.testing.assert_allclose(F.contraction_force(P, d, k_c=3.0), 0.0, atol=1e-12)


def test_contraction_force_formula_and_held_ends():
    P = np.array([[[0.0, 0, 0]], [[1.0, 0.5, 0]], [[3.0, 0, 0]]])  # (n=3, J=1, 3)
    d = np.array([[1.0], [2.0]])  # planned spacing: ratio 1/3
    Fi = F.contraction_force(P, d, k_c=2.0)
    expected = 2.0 * ((1 / 3) * (P[2, 0] - P[0, 0]) - (P[1, 0] - P[0, 0]))
    np.testing.assert_allclose(Fi[1, 0], expected)
    np.testing.assert_array_equal(Fi[0], 0.0)
    np.testing.assert_array_equal(Fi[2], 0.0)


def test_contraction_force_is_independent_of_elongation():
    # "The force depends only on the local curvature, not on the elongation" (§2.5).
    P = np.array([[[0.0, 0, 0]], [[1.0, 0, 0]], [[2.0, 0, 0]]])
    d = np.array([[1.0], [1.0]])
    np.testing.assert_allclose(F.contraction_force(3 * P, d, 1.0), 0.0, atol=1e-12)


def test_chord_points_leave_a_straight_strip_and_its_ends_where_they_are():
    rng = np.random.default_rng(1)
    s = np.sort(rng.uniform(0, 1, 9))  # unequal spacing along a line in a 7-joint space
    Q = s[:, None] * rng.normal(size=7)
    np.testing.assert_allclose(F.chord_points(Q), Q, atol=1e-12)
    kinked = Q.copy()
    kinked[4] += 0.3
    C = F.chord_points(kinked)
    np.testing.assert_array_equal(C[[0, -1]], kinked[[0, -1]])  # the ends are held


def test_chord_points_are_on_the_chord_at_the_configurations_share_of_the_spacing():
    Q = np.array([[0.0, 0.0], [1.0, 1.0], [3.0, 0.0]])
    d1, d2 = np.sqrt(2.0), np.sqrt(5.0)
    expected = Q[0] + d1 / (d1 + d2) * (Q[2] - Q[0])  # computed here from the definition
    np.testing.assert_allclose(F.chord_points(Q)[1], expected)
    # The tension shortens: a step toward the chord point never lengthens the strip.
    Q2 = Q.copy()
    Q2[1] += 0.5 * (F.chord_points(Q)[1] - Q[1])
    assert np.linalg.norm(np.diff(Q2, axis=0), axis=1).sum() < d1 + d2


def test_repulsive_force_is_minus_the_potential_gradient():
    world = ObstacleSet.from_obstacles(
        [Obstacle(name="b", shape="box", size=np.array([0.4, 0.3, 0.2]), position=np.zeros(3))]
    )
    k_r, d0 = 2.0, 0.3
    rng = np.random.default_rng(1)
    P = rng.uniform(-0.45, 0.45, (200, 3))

    def V(p):
        d = point_distances(p, world).distance[:, 0]
        return np.where(d < d0, 0.5 * k_r * (d0 - d) ** 2, 0.0)

    D = point_distances(P, world)
    force = F.repulsive_force(D.distance[:, 0], D.normal[:, 0], k_r, d0)
    h = 1e-6
    grad = np.stack([(V(P + h * e) - V(P - h * e)) / (2 * h) for e in np.eye(3)], axis=1)
    ok = np.abs(D.distance[:, 0] - d0) > 1e-3  # away from the kink at d0
    np.testing.assert_allclose(force[ok], -grad[ok], atol=1e-5)
    assert np.all(force[D.distance[:, 0] >= d0] == 0.0)


def test_joint_limit_torque_pushes_away_inside_the_margin():
    lower, upper = np.array([-1.0, 0.0]), np.array([1.0, 2.0])
    Q = np.array([[-0.95, 1.0], [0.0, 1.97], [0.0, 1.0]])
    tau = F.joint_limit_torque(Q, lower, upper, k_l=2.0, margin=0.1)
    np.testing.assert_allclose(tau, [[2.0 * 0.05, 0.0], [0.0, -2.0 * 0.07], [0.0, 0.0]])
    K = F.joint_limit_stiffness(Q, lower, upper, 2.0, 0.1)
    np.testing.assert_allclose(K[0], np.diag([2.0, 0.0]))


@pytest.mark.parametrize("robot_name", ["mobile_ur5", "panda"])
def test_point_jacobian_rows_match_finite_differences(robot_name, request):
    robot = request.getfixturevalue(robot_name)
    model = robot.model
    rng = np.random.default_rng(2)
    kin = BatchKinematics(robot, 4)
    support = support_matrix(model)
    Q = np.stack([rng.uniform(np.maximum(robot.lower, -3), np.minimum(robot.upper, 3)) for _ in range(4)])
    batch = kin.compute(Q)
    joints = rng.integers(1, model.njoints, 12)
    local = rng.normal(size=(12, 3)) * 0.2
    points = np.einsum("nrij,rj->nri", batch.joint_rot[:, joints], local) + batch.joint_pos[:, joints]
    dirs = rng.normal(size=(4, 12, 3))
    dirs /= np.linalg.norm(dirs, axis=-1, keepdims=True)
    G = F.row_jacobians(batch.J, points, dirs, joints, support)
    data = model.createData()

    def world_points(q):
        pin.forwardKinematics(model, data, q)
        return np.array([data.oMi[int(j)].act(x) for j, x in zip(joints, local, strict=True)])

    h = 1e-6
    for c in range(4):
        for k in range(model.nv):
            e = np.zeros(model.nv)
            e[k] = h
            fd = (world_points(Q[c] + e) - world_points(Q[c] - e)) / (2 * h)  # (12, 3)
            np.testing.assert_allclose(G[c, :, k], np.einsum("ri,ri->r", fd, dirs[c]), atol=1e-6)


def test_torque_is_jacobian_transpose_force(mobile_ur5):
    # Eq. (3), against Pinocchio's own frame Jacobian at the tool (LOCAL_WORLD_ALIGNED).
    model = mobile_ur5.model
    q = mobile_ur5.q_nominal + 0.3
    data = model.createData()
    fid = model.getFrameId("tool0")
    pin.computeJointJacobians(model, data, q)
    pin.updateFramePlacements(model, data)
    Jf = pin.getFrameJacobian(model, data, fid, pin.LOCAL_WORLD_ALIGNED)[:3]
    force = np.array([0.3, -1.0, 2.0])
    batch = BatchKinematics(mobile_ur5, 1).compute(q[None])
    joint = model.frames[fid].parentJoint
    p = data.oMf[fid].translation
    n = np.linalg.norm(force)
    G = F.row_jacobians(batch.J, p[None, None], (force / n)[None, None], np.array([joint]), support_matrix(model))
    np.testing.assert_allclose(n * G[0, 0], Jf.T @ force, atol=1e-10)


def test_joint_displacement_is_bounded_and_dynamic_for_small_steps():
    rng = np.random.default_rng(3)
    X = rng.normal(size=(5, 4, 4))
    M = X @ X.transpose(0, 2, 1) + 4 * np.eye(4)
    tau = rng.normal(size=(5, 4))
    K = np.zeros_like(M)
    small = F.joint_displacement(M, K, tau, step=1e-4, max_step=1.0)
    np.testing.assert_allclose(small, 1e-4 * np.linalg.solve(M, tau[..., None])[..., 0], rtol=1e-10)
    big = F.joint_displacement(M, K, 1e3 * tau, step=1.0, max_step=0.02)
    assert np.abs(big).max() <= 0.02 + 1e-15
    direction = np.linalg.solve(M, tau[..., None])[..., 0]
    cos = np.einsum("ij,ij->i", big, direction) / np.linalg.norm(big, axis=1) / np.linalg.norm(direction, axis=1)
    np.testing.assert_allclose(cos, 1.0)  # scaled, not clipped per joint
    stiff = F.joint_displacement(M, 1e6 * np.eye(4)[None].repeat(5, 0), tau, step=1.0, max_step=1.0)
    assert np.abs(stiff).max() < 1e-5  # a stiff spring resists, without oscillation


def test_compiled_forces_are_the_sums_over_their_rows(mobile_ur5):
    """Contraction, repulsion and link-link repulsion add sum_r f_r G_r to the torque and
    sum_r w_r G_r^T G_r to the stiffness, G_r the (independently tested) point-Jacobian rows."""
    robot = mobile_ur5
    model = robot.model
    rng = np.random.default_rng(5)
    n, R = 6, 40
    Q = np.stack([rng.uniform(np.maximum(robot.lower, -3), np.minimum(robot.upper, 3)) for _ in range(n)])
    J = BatchKinematics(robot, n).compute(Q).J
    support = support_matrix(model)
    joints, joints_b = rng.integers(1, model.njoints, R), rng.integers(1, model.njoints, R)
    points, points_b = rng.normal(size=(n, R, 3)), rng.normal(size=(n, R, 3))
    units = rng.normal(size=(n, R, 3))
    units /= np.linalg.norm(units, axis=-1, keepdims=True)
    distance = rng.uniform(-0.05, 0.3, (n, R))
    held = np.ones((n, 1))
    held[[0, -1]] = 0.0  # the held ends get forces but no stiffness

    def expected(rows):
        torque, K = 0.0, 0.0
        for pts, dirs, f, w, jnt in rows:
            G = F.row_jacobians(J, pts, dirs, jnt, support)
            torque = torque + np.einsum("nr,nrk->nk", f, G)
            K = K + np.einsum("nr,nrk,nrl->nkl", w * held, G, G)
        return torque, K

    def compiled(add, *args):
        torque, K = np.zeros((n, model.nv)), np.zeros((n, model.nv, model.nv))
        add(torque, K, J, support, *args)
        return torque, K

    # Contraction: three axis rows per control point, stiffness k_c.
    Fc = rng.normal(size=(n, R, 3))
    axes = [np.broadcast_to(np.eye(3)[x], (n, R, 3)) for x in range(3)]
    want = expected([(points, axes[x], Fc[..., x], np.full((n, R), 2.0), joints) for x in range(3)])
    for got, ref in zip(compiled(F.add_contraction, points, joints, Fc, 2.0), want, strict=True):
        np.testing.assert_allclose(got, ref, atol=1e-12)
    # Repulsion from obstacles: rows inside d0 only.
    k_r, d0 = 3.0, 0.1
    active = distance < d0
    want = expected([(points, units, F.repulsion_magnitude(distance, k_r, d0), k_r * active, joints)])
    for got, ref in zip(compiled(F.add_repulsion, points, units, distance, joints, k_r, d0), want, strict=True):
        np.testing.assert_allclose(got, ref, atol=1e-12)
    # Link-link: both bodies pushed apart along the line between their closest points.
    pair_d0 = np.where(rng.random(R) < 0.8, rng.uniform(0.05, 0.2, R), -np.inf)
    apart = points - points_b
    apart /= np.linalg.norm(apart, axis=-1, keepdims=True)
    active = distance < pair_d0
    mag = np.where(active, k_r * (pair_d0 - distance), 0.0)
    want = expected([(points, apart, mag, k_r * active, joints), (points_b, -apart, mag, k_r * active, joints_b)])
    args = (points, points_b, distance, joints, joints_b, k_r, pair_d0)
    for got, ref in zip(compiled(F.add_self_repulsion, *args), want, strict=True):
        np.testing.assert_allclose(got, ref, atol=1e-12)


def test_joint_displacement_solves_spd_systems_and_falls_back_otherwise():
    rng = np.random.default_rng(7)
    X = rng.normal(size=(8, 9, 9))
    M = X @ X.transpose(0, 2, 1) + 0.1 * np.eye(9)
    K = np.zeros((8, 9, 9))
    tau = rng.normal(size=(8, 9))
    got = F.joint_displacement(M, K, tau, step=0.01, max_step=np.inf)
    np.testing.assert_allclose(got, np.linalg.solve(M, 0.01 * tau[..., None])[..., 0], rtol=1e-9, atol=1e-12)
    indefinite = M.copy()
    indefinite[3] = np.diag(np.linspace(-1.0, 1.0, 9) + 0.05)  # not positive definite: LU instead
    got = F.joint_displacement(indefinite, K, tau, step=0.01, max_step=np.inf)
    np.testing.assert_allclose(got, np.linalg.solve(indefinite, 0.01 * tau[..., None])[..., 0], rtol=1e-9)


def test_the_fused_update_equals_its_reference_parts(mobile_ur5):
    """The compiled contraction rows and the compiled potentials-and-step give what the array
    forms (contraction_force + add_contraction; joint-limit and posture torques and
    stiffness + joint_displacement) give, on random strips, including configurations at their
    limits and an indefinite system that falls back to LU."""
    robot = mobile_ur5
    rng = np.random.default_rng(12)
    n, nv = 7, robot.model.nv
    lo, hi = robot.lower, robot.upper
    Q = np.clip(robot.q_nominal + rng.normal(size=(n, nv)) * 0.5, lo, hi)
    Q[2, 5] = lo[5] + 0.01  # inside the joint-limit margin
    kin = BatchKinematics(robot, n).compute(Q, jacobians=True, inertia=True)
    support = support_matrix(robot.model)
    P = kin.joint_pos[:, 1:]
    joint = np.arange(1, robot.model.njoints)
    d = rng.uniform(0.0, 0.3, (n - 1, P.shape[1]))
    d[0, 0] = d[1, 0] = 0.0  # a still control point
    want_t, want_K = np.zeros((n, nv)), np.zeros((n, nv, nv))
    F.add_contraction(want_t, want_K, kin.J, support, P, joint, F.contraction_force(P, d, 1.7), 1.7)
    got_t, got_K = np.zeros((n, nv)), np.zeros((n, nv, nv))
    F.add_contraction_forces(got_t, got_K, kin.J, support, P, joint, d, 1.7)
    np.testing.assert_allclose(got_t, want_t, atol=1e-12)
    np.testing.assert_allclose(got_K, want_K, atol=1e-12)
    Q_des = np.clip(Q + rng.normal(size=Q.shape) * 0.1, lo, hi)
    for M in (kin.M, -kin.M):  # the second is indefinite: LU
        tau = want_t + F.joint_limit_torque(Q, lo, hi, 1.3, 0.1) + F.posture_torque(Q, Q_des, 0.05)
        K = want_K + F.joint_limit_stiffness(Q, lo, hi, 1.3, 0.1) + 0.05 * np.eye(nv)[None]
        want = F.joint_displacement(M, K, tau, 10.0, 0.02)
        got = F.potentials_and_step(Q, lo, hi, 1.3, 0.1, Q_des, 0.05, M, want_K.copy(), want_t.copy(), 10.0, 0.02)
        np.testing.assert_allclose(got, want, atol=1e-12)
        # With the tension: the potential toward chord_points on the inner configurations.
        inner = np.zeros((n, 1, 1))
        inner[1:-1] = 1.0
        tau_t = tau + 2.5 * (F.chord_points(Q) - Q)
        want = F.joint_displacement(M, K + 2.5 * inner * np.eye(nv)[None], tau_t, 10.0, 0.02)
        got = F.potentials_and_step(
            Q, lo, hi, 1.3, 0.1, Q_des, 0.05, M, want_K.copy(), want_t.copy(), 10.0, 0.02, k_tension=2.5
        )
        np.testing.assert_allclose(got, want, atol=1e-12)
