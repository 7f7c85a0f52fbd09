import subprocess
import sys

import numpy as np
import pytest

from estrip_core import RobotError, load_robot, robot_names


def test_names_default_first_and_required_ones():
    names = robot_names()
    assert names[0] == "mobile_ur5"
    for required in ("mobile_ur5", "mobile_panda", "ur5", "panda"):
        assert required in names


def test_mobile_ur5_is_nine_dof_holonomic_base_plus_ur5(mobile_ur5):
    assert mobile_ur5.nq == mobile_ur5.model.nv == 9
    assert mobile_ur5.joint_names[:3] == ["base_x", "base_y", "base_theta"]
    assert mobile_ur5.joint_names[3:] == load_robot("ur5").joint_names
    assert mobile_ur5.model.existFrame("tool0")
    assert mobile_ur5.collision_model.ngeoms == load_robot("ur5").collision_model.ngeoms + 1  # the base


@pytest.mark.parametrize("name", robot_names())
def test_every_robot_loads_with_finite_ordered_limits(name):
    robot = load_robot(name)
    assert robot.model.nq == robot.model.nv
    assert np.all(np.isfinite(robot.lower)) and np.all(np.isfinite(robot.upper))
    assert np.all(robot.lower < robot.upper)
    assert np.all((robot.q_nominal >= robot.lower) & (robot.q_nominal <= robot.upper))
    assert robot.spines.count == robot.collision_model.ngeoms > 0
    assert len(robot.joint_names) == robot.nq


def test_mobile_base_limits_are_sensible(mobile_ur5):
    assert mobile_ur5.lower[:2].tolist() == [-10.0, -10.0] and mobile_ur5.upper[:2].tolist() == [10.0, 10.0]
    assert mobile_ur5.upper[2] == pytest.approx(2 * np.pi)
    ur5 = load_robot("ur5")
    np.testing.assert_array_equal(mobile_ur5.lower[3:], ur5.lower)  # arm limits from the model


def test_mass_matrix_is_regular(mobile_ur5):
    import pinocchio as pin

    data = mobile_ur5.model.createData()
    pin.crba(mobile_ur5.model, data, mobile_ur5.q_nominal)
    M = np.triu(data.M) + np.triu(data.M, 1).T
    assert np.linalg.eigvalsh(M).min() > 1e-6


def test_unknown_robot_lists_valid_names():
    with pytest.raises(RobotError) as err:
        load_robot("r2d2")
    assert "r2d2" in str(err.value) and "mobile_ur5" in str(err.value) and "panda" in str(err.value)


def test_cli_lists_robots():
    out = subprocess.run([sys.executable, "-m", "estrip_core", "robots"], capture_output=True, text=True, check=True)
    assert [line.split()[0] for line in out.stdout.strip().splitlines()] == robot_names()
