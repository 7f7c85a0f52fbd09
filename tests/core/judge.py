"""An independent judge for tests: Pinocchio kinematics and coal collision checks on the robot's
real collision geometry (meshes, not spines), densely along joint-space segments.

It shares nothing with the library but the robot model (and the vertices of a mesh or a point
cloud, as read from its file), so a bug in the strip's certificate cannot hide itself here.
"""

from __future__ import annotations

import coal
import numpy as np
import pinocchio as pin

from estrip_core.obstacles import Obstacle, wxyz_to_matrix


def _icosahedron() -> tuple[np.ndarray, np.ndarray]:
    """A regular icosahedron whose faces are tangent to the unit sphere (it contains the ball),
    as the shared judge (tools/check_result.py) builds it for each point of a cloud."""
    t = (1.0 + 5.0**0.5) / 2.0
    v = np.array(
        [[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t],
         [0, -1, -t], [0, 1, -t], [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]], float
    )  # fmt: skip
    f = np.array(
        [[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4], [11, 10, 2], [10, 7, 6],
         [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10],
         [8, 6, 7], [9, 8, 1]]
    )  # fmt: skip
    v /= np.linalg.norm(v[0])
    return v / np.linalg.norm(v[f].mean(axis=1), axis=1).min(), f


def bvh(vertices: np.ndarray, faces: np.ndarray) -> coal.BVHModelOBBRSS:
    """coal's triangle surface (a body wholly inside a closed one is not a contact)."""
    m = coal.BVHModelOBBRSS()
    m.beginModel(len(faces), len(vertices))
    m.addVertices(np.ascontiguousarray(vertices, float))
    m.addTriangles(np.ascontiguousarray(faces, np.int64))
    m.endModel()
    return m


def coal_shape(o: Obstacle) -> coal.CollisionGeometry:
    """coal's geometry of an obstacle: a mesh is its triangle surface; each point of a cloud the
    icosahedron containing its ball (as the shared judge reads them)."""
    if o.shape == "mesh":
        return bvh(o.geometry.vertices, o.geometry.faces)
    if o.shape == "points":
        iv, jf = _icosahedron()
        pts = o.geometry.vertices
        verts = (pts[:, None, :] + o.radius * iv[None]).reshape(-1, 3)
        faces = (jf[None] + 12 * np.arange(len(pts))[:, None, None]).reshape(-1, 3)
        return bvh(verts, faces)
    if o.shape == "sphere":
        return coal.Sphere(o.radius)
    if o.shape == "box":
        return coal.Box(*o.size)
    if o.shape == "capsule":
        return coal.Capsule(o.radius, o.length)
    return coal.Cylinder(o.radius, o.length)


class Judge:
    """Collision checks of a robot among obstacles, with the robot's own collision pairs, or with
    ``self_pairs="all"`` every pair of bodies on different, non-adjacent joints that does not
    touch at ``q_ref`` (the shared judge's ``--self-pairs all``), whatever the model lists."""

    def __init__(
        self,
        robot,
        obstacles: list[Obstacle],
        t: float = 0.0,
        self_collision: bool = True,
        self_pairs: str = "model",
        q_ref: np.ndarray | None = None,
    ):
        self.model = robot.model
        self.data = self.model.createData()
        gm = robot.collision_model.copy()
        if not self_collision:
            gm.removeAllCollisionPairs()
        elif self_pairs == "all":
            self._all_self_pairs(gm, robot.q_nominal if q_ref is None else q_ref)
        n_robot = gm.ngeoms
        self._obstacles = []  # (obstacle, geometry id)
        for o in obstacles:
            placement = pin.SE3(wxyz_to_matrix(o.wxyz), o.position_at(t))
            gid = gm.addGeometryObject(pin.GeometryObject("obstacle_" + o.name, 0, placement, coal_shape(o)))
            self._obstacles.append((o, gid))
            for i in range(n_robot):
                gm.addCollisionPair(pin.CollisionPair(i, gid))
        self.gm = gm
        self.gd = pin.GeometryData(gm)
        self._body_pairs: dict[int, list[int]] = {}  # joint -> its bodies' pairs with obstacles

    def _all_self_pairs(self, gm: pin.GeometryModel, q_ref: np.ndarray) -> None:
        gm.removeAllCollisionPairs()
        parent = self.model.parents
        for i in range(gm.ngeoms):
            for j in range(i + 1, gm.ngeoms):
                ji, jj = gm.geometryObjects[i].parentJoint, gm.geometryObjects[j].parentJoint
                if ji != jj and parent[ji] != jj and parent[jj] != ji:
                    gm.addCollisionPair(pin.CollisionPair(i, j))
        gd = pin.GeometryData(gm)
        pin.computeCollisions(self.model, self.data, gm, gd, np.asarray(q_ref, float), False)
        touching = [k for k, r in enumerate(gd.collisionResults) if r.isCollision()]
        for k in sorted(touching, reverse=True):
            gm.removeCollisionPair(gm.collisionPairs[k])
        self.self_pairs = len(gm.collisionPairs)

    def at_time(self, t: float) -> None:
        """Move the obstacles to their keyframed positions at time t [s] (the geometry is kept)."""
        for o, gid in self._obstacles:
            self.gm.geometryObjects[gid].placement = pin.SE3(wxyz_to_matrix(o.wxyz), o.position_at(t))

    def collides(self, q: np.ndarray) -> bool:
        return bool(pin.computeCollisions(self.model, self.data, self.gm, self.gd, np.asarray(q, float), True))

    def obstacle_distance(self, q: np.ndarray) -> float:
        """The smallest distance [m] between the robot's collision geometry and an obstacle at q."""
        pin.computeDistances(self.model, self.data, self.gm, self.gd, np.asarray(q, float))
        ids = {gid for _, gid in self._obstacles}
        return min(
            r.min_distance
            for pair, r in zip(self.gm.collisionPairs, self.gd.distanceResults, strict=True)
            if pair.second in ids
        )

    def bodies_collide(self, q: np.ndarray, joint: int) -> bool:
        """Does a body attached to ``joint`` touch an obstacle at q? (Its other bodies are not asked.)"""
        if joint not in self._body_pairs:
            ids = {gid for _, gid in self._obstacles}
            self._body_pairs[joint] = [
                k
                for k, pair in enumerate(self.gm.collisionPairs)
                if pair.second in ids and self.gm.geometryObjects[pair.first].parentJoint == joint
            ]
        pin.updateGeometryPlacements(self.model, self.data, self.gm, self.gd, np.asarray(q, float))
        return any(pin.computeCollision(self.gm, self.gd, k) for k in self._body_pairs[joint])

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
