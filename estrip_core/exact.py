"""Exact body clearances: the finest level of detail of the certificate (paper §2.2, Fig. 3).

A spine's capsule encloses its body, and its bubbles are checked at points of the spine, so a
body whose real shape is much thinner than its capsule (a mobile base's box, a wrist, a hand)
can fail the bubble test while it is clearly free. The paper answers with more detail near
obstacles (Fig. 3); the most detail there is, is the body's own convex geometry. Where the
bubbles of a spine do not certify it, the certificate asks for the exact distance between that
body's convex hull (which contains its collision mesh) and every obstacle, with coal's GJK:

- a configuration is free when that distance is positive;
- a straight motion q_i -> q_j is free for the body when ``d_i + d_j > L`` with L a bound on the
  path length of every point of the body over the motion: at parameter s every point is within
  ``s L`` of where it was at q_i and within ``(1 - s) L`` of where it will be at q_j, so its
  distance to the obstacles stays above ``max(d_i - s L, d_j - (1 - s) L) >= (d_i + d_j - L) / 2``.

L comes from the spine ends' bounds (:class:`~estrip_core.kinematics.MotionBound`, which bound
the speed over the whole motion): a point of the body is within r of a point of its spine, whose
speed is at most the larger of the ends' (speed is affine along a rigid segment), plus r times
the body's angular speed, at most the sum of its revolute joints' rates.
"""

from __future__ import annotations

import coal
import numpy as np
import pinocchio as pin

from .distance import segment_distances
from .obstacles import ObstacleSet
from .robot import Robot

#: Subtracted from coal's GJK distances [m] (accurate to about 1e-6 m): a lower bound stays one.
GJK_TOLERANCE = 1e-5


class ExactClearance:
    """Convex-hull distances from the robot's bodies to the obstacles of a world.

    Args:
        robot: the robot; body s is its collision geometry s (the body of spine s).
        hulls: the robot's collision model with every mesh replaced by its convex hull
            (:class:`~estrip_core.selfcollision.SelfCollision` builds it).
    """

    def __init__(self, robot: Robot, hulls: pin.GeometryModel):
        self.model, self.hulls = robot.model, hulls
        self.spines = robot.spines
        self._data = robot.model.createData()
        self._gd = pin.GeometryData(hulls)
        self._request = coal.DistanceRequest()
        self._result = coal.DistanceResult()
        self._world: ObstacleSet | None = None
        self._shapes: list[tuple[coal.CollisionGeometry, pin.SE3] | None] = []

    def _obstacles(self, world: ObstacleSet) -> list[tuple[coal.CollisionGeometry, pin.SE3] | None]:
        if world is not self._world:
            shapes: list[tuple[coal.CollisionGeometry, pin.SE3] | None] = []
            for m in range(world.count):
                g = world.coal_geometry(m)
                shapes.append(None if g is None else (g, pin.SE3(np.array(world.rot[m]), np.array(world.centre[m]))))
            self._world, self._shapes = world, shapes
        return self._shapes

    def distances(
        self, Q: np.ndarray, A: np.ndarray, B: np.ndarray, ci: np.ndarray, si: np.ndarray, world: ObstacleSet
    ) -> np.ndarray:
        """Lower bounds [m] on the distance of body si[k] in configuration Q[ci[k]] to every
        obstacle, shape (k,): coal's convex-hull distance for obstacles it has a shape for, the
        capsule clearance (spine ends ``A``, ``B`` (n, S, 3)) for the others.

        Entries should be grouped by configuration (each new one places the bodies once).
        """
        out = np.full(len(ci), np.inf)
        if world.count == 0 or len(ci) == 0:
            return out
        shapes = self._obstacles(world)
        # The capsule encloses the body: its clearance to each obstacle is a lower bound of the
        # body's, the answer for obstacles with no exact shape and the order in which to ask coal
        # (an obstacle whose capsule bound is no nearer than the best distance so far is skipped).
        capsule = segment_distances(A[ci, si], B[ci, si], world).distance - self.spines.radius[si][:, None]
        exact = np.array([s is not None for s in shapes])
        if not exact.all():
            out = capsule[:, ~exact].min(axis=1)
        req, res = self._request, self._result
        placed = -1
        for k, (c, s) in enumerate(zip(ci.tolist(), si.tolist(), strict=True)):
            if c != placed:
                pin.forwardKinematics(self.model, self._data, Q[c])
                pin.updateGeometryPlacements(self.model, self._data, self.hulls, self._gd)
                placed = c
            body = self.hulls.geometryObjects[s].geometry
            place = self._gd.oMg[s]
            best = out[k]
            for m in np.argsort(capsule[k]).tolist():
                if capsule[k, m] >= best or best <= 0.0:
                    break
                shape = shapes[m]
                if shape is None:
                    continue
                res.clear()
                best = min(best, coal.distance(body, place, shape[0], shape[1], req, res) - GJK_TOLERANCE)
            out[k] = best
        return out
