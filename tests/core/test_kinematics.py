"""Batched kinematics read what Pinocchio computed."""

import numpy as np
import pinocchio as pin

from estrip_core import kinematics, load_robot, robot_names
from estrip_core.kinematics import BatchKinematics


def test_strided_placements_match_pinocchio_and_the_fallback(monkeypatch):
    """The one-view-per-Data gather of oMi reads what Pinocchio computed, for every robot, and
    the per-joint fallback (used when the memory layout check fails) gives the same arrays."""
    rng = np.random.default_rng(0)
    for name in robot_names():
        robot = load_robot(name)
        Q = rng.uniform(np.maximum(robot.lower, -3), np.minimum(robot.upper, 3), (5, robot.nq))
        batch = BatchKinematics(robot, 2)  # 5 configurations: in chunks of 2
        assert batch._strided, f"{name}: the layout check failed on this Pinocchio"
        kin = batch.compute(Q, jacobians=False)
        for i, q in enumerate(Q):
            data = robot.model.createData()
            pin.forwardKinematics(robot.model, data, q)
            for j in range(robot.model.njoints):
                np.testing.assert_array_equal(kin.joint_pos[i, j], data.oMi[j].translation)
                np.testing.assert_array_equal(kin.joint_rot[i, j], data.oMi[j].rotation)
        with monkeypatch.context() as m:
            m.setattr(kinematics, "placement_view", lambda data: None)
            slow = BatchKinematics(robot, 2)
            assert not slow._strided
            again = slow.compute(Q, jacobians=False)
        np.testing.assert_array_equal(again.joint_pos, kin.joint_pos)
        np.testing.assert_array_equal(again.joint_rot, kin.joint_rot)


def test_chord_deviation_and_spine_ends_match_their_array_formulas(mobile_ur5):
    from estrip_core.hulls import rotation_bound
    from estrip_core.kinematics import MotionBound
    from estrip_core.spines import world_ends

    robot = mobile_ur5
    sp = robot.spines
    rng = np.random.default_rng(4)
    Q = rng.uniform(np.maximum(robot.lower, -3), np.minimum(robot.upper, 3), (7, robot.nq))
    kin = BatchKinematics(robot, 7).compute(Q, jacobians=False)
    A, B = world_ends(sp, kin.joint_pos, kin.joint_rot)
    R, t = kin.joint_rot[:, sp.joint], kin.joint_pos[:, sp.joint]
    np.testing.assert_allclose(A, np.einsum("nsij,sj->nsi", R, sp.a) + t, atol=1e-14)
    np.testing.assert_allclose(B, np.einsum("nsij,sj->nsi", R, sp.b) + t, atol=1e-14)
    bound = MotionBound(robot, np.concatenate([sp.joint, sp.joint]), np.concatenate([sp.a, sp.b]))
    X = np.concatenate([A, B], axis=1)
    i, j = rng.integers(0, 7, 20), rng.integers(0, 7, 20)
    want = rotation_bound(bound.arc_length(Q[j] - Q[i]), np.linalg.norm(X[j] - X[i], axis=-1))
    np.testing.assert_allclose(bound.chord_deviation(Q, X, i, j), want, atol=1e-12)


def test_a_placement_view_keeps_its_data_alive(mobile_ur5):
    import gc

    model = mobile_ur5.model
    data = model.createData()
    q = mobile_ur5.q_nominal + 0.2
    pin.forwardKinematics(model, data, q)
    want = np.array(data.oMi[4].translation)
    view = kinematics.placement_view(data)
    del data
    gc.collect()
    for _ in range(50):  # reuse the freed memory if it were freed
        model.createData()
    np.testing.assert_array_equal(view[4, 9:], want)


def test_a_batch_larger_than_the_pool_is_computed_in_chunks_and_keeps_no_more_data(mobile_ur5):
    """A planner's batch of hundreds of configurations: the same kinematics, Jacobians and
    inertia as one Data per configuration, and the pool stays at its capacity (it used to grow
    to the largest batch ever asked for, ~150 kB per Data, kept for good)."""
    robot = mobile_ur5
    rng = np.random.default_rng(1)
    Q = rng.uniform(np.maximum(robot.lower, -3), np.minimum(robot.upper, 3), (23, robot.nq))
    small, whole = BatchKinematics(robot, 4), BatchKinematics(robot, 32)
    kin, ref = small.compute(Q, jacobians=True, inertia=True), whole.compute(Q, jacobians=True, inertia=True)
    assert len(small._datas) == 4 and small.capacity == 4
    for name in ("joint_pos", "joint_rot", "J", "M"):
        assert getattr(kin, name).shape == getattr(ref, name).shape
        np.testing.assert_array_equal(getattr(kin, name), getattr(ref, name))
    np.testing.assert_array_equal(small.inertia(Q), ref.M)
    assert small.compute(Q, jacobians=False).J is None
    data = robot.model.createData()
    pin.computeJointJacobians(robot.model, data, Q[-1])
    np.testing.assert_array_equal(kin.J[-1], data.J)
