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
        batch = BatchKinematics(robot, 2)  # grows to 5 on demand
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
