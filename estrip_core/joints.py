"""Which joints the strip holds (never moves): the user's list, or by default the gripper's."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .errors import SceneError, shown
from .robot import Robot

#: Words in a joint's name that make it a gripper joint, held by default.
GRIPPER_WORDS = ("finger", "gripper")


def gripper_joints(robot: Robot) -> list[str]:
    """The robot's gripper joints (fingers): names containing one of :data:`GRIPPER_WORDS`."""
    return [name for name in robot.joint_names if any(w in name.lower() for w in GRIPPER_WORDS)]


def _still(path: np.ndarray, robot: Robot, name: str) -> bool:
    """Does joint ``name`` keep one value along the waypoints ``path`` (m, nq)?"""
    j = robot.model.joints[robot.model.getJointId(name)]
    values = path[:, j.idx_q : j.idx_q + j.nq]
    return bool(np.all(np.abs(values - values[0]) <= 1e-9))


def default_locked(robot: Robot, path: np.ndarray) -> list[str]:
    """The joints held when nobody says otherwise: the gripper joints the plan keeps still (a
    plan that opens or closes the gripper moves its fingers as planned)."""
    return [name for name in gripper_joints(robot) if _still(path, robot, name)]


def locked_mask(robot: Robot, path: np.ndarray, names: Sequence[str] | None = None) -> np.ndarray:
    """The joints held at their planned values, as a mask over q, shape (nq,) bool.

    A locked joint keeps one value: the strip, the task servo and the planner never move it, so
    the plan must not move it either.

    Args:
        path: the plan's joint-space waypoints, shape (m, nq).
        names: joint names (an empty list: none); None: :func:`default_locked`.

    Raises:
        SceneError: a name that is not a joint of the robot, or a joint the plan moves (naming
            ``locked_joints``).
    """
    path = np.asarray(path, dtype=float)
    names = default_locked(robot, path) if names is None else list(names)
    mask = np.zeros(robot.nq, dtype=bool)
    model = robot.model
    for name in names:
        if not isinstance(name, str) or name not in robot.joint_names:
            raise SceneError(
                f"locked_joints: {shown(name)} is not a joint of robot {robot.name!r} ({', '.join(robot.joint_names)})"
            )
        if not _still(path, robot, name):
            raise SceneError(f"locked_joints: the path moves joint {name!r}; a locked joint keeps one value")
        j = model.joints[model.getJointId(name)]
        mask[j.idx_q : j.idx_q + j.nq] = True
    return mask
