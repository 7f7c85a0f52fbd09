"""An independent judge for tests: Pinocchio kinematics and coal collision checks on the robot's
real collision geometry (meshes, not spines), densely along joint-space segments.

It shares nothing with the library but the robot model, so a bug in the strip's certificate
cannot hide itself here.
"""

from __future__ import annotations

import coal
import numpy as np
import pinocchio as pin

from estrip_core.obstacles import Obstacle, wxyz_to_matrix


def coal_shape(o: Obstacle) -> coal.CollisionGeometry:
    if o.shape == "sphere":
        return coal.Sphere(o.radius)
    if o.shape == "box":
        return coal.Box(*o.size)
    if o.shape == "capsule":
        return coal.Capsule(o.radius, o.length)
    return coal.Cylinder(o.radius, o.length)


class Judge:
    """Collision checks of a robot among obstacles, with the robot's own collision pairs."""

    def __init__(self, robot, obstacles: list[Obstacle], t: float = 0.0, self_collision: bool = True):
        self.model = robot.model
        self.data = self.model.createData()
        gm = robot.collision_model.copy()
        if not self_collision:
            gm.removeAllCollisionPairs()
        n_robot = gm.ngeoms
        for o in obstacles:
            placement = pin.SE3(wxyz_to_matrix(o.wxyz), o.position_at(t))
            gid = gm.addGeometryObject(pin.GeometryObject("obstacle_" + o.name, 0, placement, coal_shape(o)))
            for i in range(n_robot):
                gm.addCollisionPair(pin.CollisionPair(i, gid))
        self.gm = gm
        self.gd = pin.GeometryData(gm)

    def collides(self, q: np.ndarray) -> bool:
        return bool(pin.computeCollisions(self.model, self.data, self.gm, self.gd, np.asarray(q, float), True))

    def segment_collides(self, qa: np.ndarray, qb: np.ndarray, samples: int = 20) -> bool:
        qa, qb = np.asarray(qa, float), np.asarray(qb, float)
        return any(self.collides(qa + s * (qb - qa)) for s in np.linspace(0.0, 1.0, samples + 2))

    def strip_collides(self, Q: np.ndarray, samples: int = 6) -> bool:
        return any(self.segment_collides(Q[k], Q[k + 1], samples) for k in range(len(Q) - 1))


def joint_points(robot, Q: np.ndarray) -> np.ndarray:
    """Joint frame origins of each configuration, shape (n, njoints-1, 3), computed afresh."""
    data = robot.model.createData()
    out = []
    for q in Q:
        pin.forwardKinematics(robot.model, data, np.asarray(q, float))
        out.append([data.oMi[j].translation.copy() for j in range(1, robot.model.njoints)])
    return np.array(out)
