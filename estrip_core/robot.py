"""Robots: Pinocchio models from example-robot-data, and the 9-DOF mobile manipulator.

``load_robot(name)`` is the one entry point (DESIGN.md). A mobile robot is a holonomic base
(prismatic x, prismatic y, revolute z) carrying an example-robot-data arm, built with
``pin.appendModel`` so that the arm's collision and visual geometry come along unchanged.
"""

from __future__ import annotations

import functools
import warnings
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from .errors import RobotError, shown
from .spines import Spines, build_spines

#: Fixed-base arms of example-robot-data that have collision geometry and nq == nv
#: (no continuous joints), mapped to their default tool frame. ``ur3`` is left out on
#: purpose: example-robot-data's ``load("ur3")`` returns the UR5.
ARMS: dict[str, str] = {
    "ur5": "tool0",
    "ur5_limited": "tool0",
    "ur5_gripper": "tool0",
    "ur3_gripper": "tool0",
    "ur10": "tool0",
    "ur10_limited": "tool0",
    "panda": "panda_hand_tcp",
    "panda_collision": "panda_hand_tcp",
    "xarm7": "link_eef",
    "z1": "gripperMover",
}

#: Mobile manipulators: name -> the arm on the base.
MOBILE: dict[str, str] = {"mobile_ur5": "ur5", "mobile_panda": "panda"}

DEFAULT_ROBOT = "mobile_ur5"

#: Comfortable arm postures (elbow up, tool forward) where example-robot-data's q0 is a
#: stretched-out singular pose; other arms use their q0.
_POSTURES: dict[str, list[float]] = {name: [0.0, -1.2, 1.5, -0.3, 1.57, 0.0] for name in ARMS if name.startswith("ur")}

# Holonomic base dimensions, the analogue of the Stanford Mobile Platform.
BASE_SIZE = (0.6, 0.5, 0.3)  # platform box, full extents [m]
BASE_MASS = 40.0  # [kg]
BASE_XY_LIMIT = 10.0  # [m], |x|, |y| of the base
BASE_YAW_LIMIT = 2.0 * np.pi  # [rad]
BASE_JOINT_NAMES = ("base_x", "base_y", "base_theta")


def robot_names() -> list[str]:
    """All names ``load_robot`` accepts, the default first."""
    return [*MOBILE, *ARMS]


@dataclass(frozen=True)
class Robot:
    """A robot ready for the elastic strip.

    Attributes:
        name: the name it was loaded by.
        model: kinematic and inertial model (nq == nv).
        collision_model: the robot's real collision geometry; collision-freeness is promised for it.
        visual_model: the visual geometry, for display only.
        spines: one enclosing capsule per collision geometry (§2.2).
        tool_frame: name of the default task frame (the arm's tool).
        q_nominal: a comfortable configuration inside the limits, shape (nq,).
    """

    name: str
    model: pin.Model
    collision_model: pin.GeometryModel
    visual_model: pin.GeometryModel
    spines: Spines
    tool_frame: str
    q_nominal: np.ndarray = field(repr=False)

    @property
    def nq(self) -> int:
        return self.model.nq

    @property
    def joint_names(self) -> list[str]:
        """Names of the actuated joints, in q order (the universe joint excluded)."""
        return [self.model.names[j] for j in range(1, self.model.njoints)]

    @property
    def lower(self) -> np.ndarray:
        """Lower joint limits [m or rad], shape (nq,)."""
        return np.asarray(self.model.lowerPositionLimit, dtype=float).copy()

    @property
    def upper(self) -> np.ndarray:
        """Upper joint limits [m or rad], shape (nq,)."""
        return np.asarray(self.model.upperPositionLimit, dtype=float).copy()

    @property
    def mobile(self) -> bool:
        """True when the robot stands on the holonomic base (its first joints are the base's)."""
        return tuple(self.joint_names[: len(BASE_JOINT_NAMES)]) == BASE_JOINT_NAMES


def default_plan(robot: Robot, drive: float = 3.0, sweep: float = 1.0) -> np.ndarray:
    """A plan for a robot that has no scene, shape (2, nq): a mobile base drives ``drive`` [m]
    along x with the arm at its nominal posture; a fixed arm sweeps its first joint through
    ``2 sweep`` [rad] around it (inside its limits)."""
    q0 = robot.q_nominal.copy()
    q1 = q0.copy()
    if robot.mobile:
        q1[0] += drive
    else:
        q0[0] = max(robot.lower[0] + 0.05, q0[0] - sweep)
        q1[0] = min(robot.upper[0] - 0.05, q1[0] + sweep)
    return np.stack([q0, q1])


def _load_erd(name: str):
    try:
        import example_robot_data as erd
    except ImportError as exc:  # pragma: no cover - an install problem, not user input
        raise RobotError("example-robot-data-loaders is not installed") from exc
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return erd.load(name)


def _check_arm(name: str, model: pin.Model) -> None:
    if model.nq != model.nv:
        raise RobotError(f"robot {name!r} has continuous joints (nq != nv), which the strip does not support")


def _base_model() -> tuple[pin.Model, pin.GeometryModel, int]:
    """PX, PY, RZ joints with a box platform; returns (model, geometry, mount frame id)."""
    model = pin.Model()
    tiny = pin.Inertia(1e-3, np.zeros(3), 1e-6 * np.eye(3))  # keeps crba regular
    jx = model.addJoint(0, pin.JointModelPX(), pin.SE3.Identity(), BASE_JOINT_NAMES[0])
    model.appendBodyToJoint(jx, tiny, pin.SE3.Identity())
    jy = model.addJoint(jx, pin.JointModelPY(), pin.SE3.Identity(), BASE_JOINT_NAMES[1])
    model.appendBodyToJoint(jy, tiny, pin.SE3.Identity())
    jz = model.addJoint(jy, pin.JointModelRZ(), pin.SE3.Identity(), BASE_JOINT_NAMES[2])
    sx, sy, sz = BASE_SIZE
    box_inertia = pin.Inertia.FromBox(BASE_MASS, sx, sy, sz)
    centre = pin.SE3(np.eye(3), np.array([0.0, 0.0, sz / 2]))
    model.appendBodyToJoint(jz, box_inertia.se3Action(centre), pin.SE3.Identity())
    lim = np.array([BASE_XY_LIMIT, BASE_XY_LIMIT, BASE_YAW_LIMIT])
    model.lowerPositionLimit = -lim
    model.upperPositionLimit = lim
    model.addFrame(pin.Frame("mobile_base", jz, 0, pin.SE3.Identity(), pin.FrameType.BODY))
    mount = model.addFrame(
        pin.Frame("mobile_base_mount", jz, 0, pin.SE3(np.eye(3), np.array([0.0, 0.0, sz])), pin.FrameType.OP_FRAME)
    )
    geom = pin.GeometryModel()
    import coal

    geom.addGeometryObject(pin.GeometryObject("mobile_base_box", jz, centre, coal.Box(sx, sy, sz)))
    return model, geom, mount


def _visual_base() -> pin.GeometryModel:
    import coal

    sx, sy, sz = BASE_SIZE
    geom = pin.GeometryModel()
    obj = pin.GeometryObject(
        "mobile_base_box_visual", 3, pin.SE3(np.eye(3), np.array([0, 0, sz / 2])), coal.Box(sx, sy, sz)
    )
    obj.meshColor = np.array([0.35, 0.38, 0.42, 1.0])
    geom.addGeometryObject(obj)
    return geom


def _posture(name: str, arm) -> np.ndarray:
    q = np.asarray(_POSTURES.get(name, arm.q0), dtype=float)
    return np.clip(q, arm.model.lowerPositionLimit, arm.model.upperPositionLimit)


def _build(name: str) -> Robot:
    if name in ARMS:
        arm = _load_erd(name)
        _check_arm(name, arm.model)
        model, collision, visual = arm.model, arm.collision_model, arm.visual_model
        tool = ARMS[name]
        q_nominal = _posture(name, arm)
    elif name in MOBILE:
        arm_name = MOBILE[name]
        arm = _load_erd(arm_name)
        _check_arm(arm_name, arm.model)
        base, base_geom, mount = _base_model()
        model, collision = pin.appendModel(base, arm.model, base_geom, arm.collision_model, mount, pin.SE3.Identity())
        _, visual = pin.appendModel(base, arm.model, _visual_base(), arm.visual_model, mount, pin.SE3.Identity())
        tool = ARMS[arm_name]
        q_nominal = np.concatenate([np.zeros(3), _posture(arm_name, arm)])
    else:
        raise RobotError(f"unknown robot {shown(name)}; valid names: {', '.join(robot_names())}")
    if not model.existFrame(tool):
        raise RobotError(f"robot {name!r} has no tool frame {tool!r}")
    return Robot(
        name=name,
        model=model,
        collision_model=collision,
        visual_model=visual,
        spines=build_spines(collision),
        tool_frame=tool,
        q_nominal=q_nominal,
    )


@functools.lru_cache(maxsize=16)
def _cached(name: str) -> Robot:
    return _build(name)


def load_robot(name: str = DEFAULT_ROBOT) -> Robot:
    """Load a robot by name (see :func:`robot_names`).

    The model is built once per process and shared: treat ``model`` and the geometry models
    as read-only (create your own ``Data`` objects).

    Raises:
        RobotError: for an unknown name, listing the valid ones.
    """
    if not isinstance(name, str):
        raise RobotError(f"robot name must be a string, got {type(name).__name__}")
    return _cached(name)
