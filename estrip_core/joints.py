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


def locked_mask(robot: Robot, names: Sequence[str] | None = None) -> np.ndarray:
    """The joints held at their planned values, as a mask over q, shape (nq,) bool.

    Args:
        names: joint names (an empty list: none); None: the gripper joints (:func:`gripper_joints`).

    Raises:
        SceneError: a name that is not a joint of the robot (naming ``locked_joints``).
    """
    names = gripper_joints(robot) if names is None else list(names)
    mask = np.zeros(robot.nq, dtype=bool)
    model = robot.model
    for name in names:
        if not isinstance(name, str) or name not in robot.joint_names:
            raise SceneError(
                f"locked_joints: {shown(name)} is not a joint of robot {robot.name!r} ({', '.join(robot.joint_names)})"
            )
        j = model.joints[model.getJointId(name)]
        mask[j.idx_q : j.idx_q + j.nq] = True
    return mask
