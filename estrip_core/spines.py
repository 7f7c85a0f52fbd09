"""Spines (paper §2.2): one capsule per collision body that *encloses* its collision geometry.

A spine is a segment ``[a, b]`` in the frame of the body's parent joint plus a radius ``r``:
every point of the body lies within ``r`` of the segment. The fit is conservative by
construction (the radius is the largest distance of any vertex to the segment), so the
capsule contains the convex hull of the vertices and hence the mesh or primitive itself.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from .errors import RobotError
from .jit import jit

#: Added to every fitted radius [m], so rounding in the kinematics never uncovers a vertex.
ENCLOSURE_PADDING = 1e-6


@dataclass(frozen=True)
class Spines:
    """The spines of a robot, as arrays (n_s spines).

    Attributes:
        names: name of the collision geometry each spine encloses, length n_s.
        joint: index of the Pinocchio joint each spine is attached to, shape (n_s,).
        a: first segment end in the joint frame [m], shape (n_s, 3).
        b: second segment end in the joint frame [m], shape (n_s, 3).
        radius: capsule radius [m], shape (n_s,).
    """

    names: tuple[str, ...]
    joint: np.ndarray
    a: np.ndarray
    b: np.ndarray
    radius: np.ndarray

    @property
    def count(self) -> int:
        return len(self.names)

    @property
    def length(self) -> np.ndarray:
        """Segment length [m], shape (n_s,)."""
        return np.linalg.norm(self.b - self.a, axis=1)


def geometry_points(geom: pin.GeometryObject) -> np.ndarray:
    """Points whose convex hull is the geometry (or encloses it), in the geometry frame, (N, 3).

    Meshes give their vertices; boxes their corners; spheres, cylinders and capsules are
    handled by :func:`fit_capsule` analytically and give their defining points here.
    """
    g = geom.geometry
    kind = type(g).__name__
    if kind.startswith("BVHModel"):
        return np.asarray(g.vertices(), dtype=float)
    if kind == "Convex" or kind.startswith("ConvexBase"):  # coal's convex polytopes keep ``points()``
        v = np.asarray(g.points() if callable(getattr(g, "points", None)) else g.vertices(), dtype=float)
        return v * np.asarray(geom.meshScale, dtype=float)
    if kind == "Box":
        h = np.asarray(g.halfSide, dtype=float)
        signs = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1], indexing="ij")).reshape(3, -1).T
        return signs * h
    raise RobotError(f"geometry {geom.name!r} of type {kind} has no vertex set")


def _capsule_around_axis(points: np.ndarray, axis: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Smallest-ish capsule with the given axis direction enclosing ``points`` (N, 3)."""
    axis = axis / np.linalg.norm(axis)
    # Orthonormal basis (axis, u, v) for the cross-section.
    helper = np.array([1.0, 0.0, 0.0]) if abs(axis[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(axis, helper)
    u /= np.linalg.norm(u)
    v = np.cross(axis, u)
    along = points @ axis
    cross = np.stack([points @ u, points @ v], axis=1)
    centre2 = 0.5 * (cross.min(axis=0) + cross.max(axis=0))
    perp = np.linalg.norm(cross - centre2, axis=1)
    r = float(perp.max())
    # Each point must lie within r of [t0, t1]: t0 <= along + reach, t1 >= along - reach.
    reach = np.sqrt(np.maximum(r * r - perp * perp, 0.0))
    t0 = float(np.min(along + reach))
    t1 = float(np.max(along - reach))
    origin = centre2[0] * u + centre2[1] * v
    if t0 > t1:  # sphere-like: one centre, radius grows to cover everything
        t0 = t1 = 0.5 * (t0 + t1)
    a = origin + t0 * axis
    b = origin + t1 * axis
    return a, b, _enclosing_radius(points, a, b)


def _enclosing_radius(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    """Largest distance of ``points`` (N, 3) to the segment [a, b]: the exact enclosing radius."""
    ab = b - a
    denom = float(ab @ ab)
    t = np.zeros(len(points)) if denom < 1e-18 else np.clip((points - a) @ ab / denom, 0.0, 1.0)
    return float(np.max(np.linalg.norm(points - (a + t[:, None] * ab), axis=1)))


def fit_capsule(geom: pin.GeometryObject) -> tuple[np.ndarray, np.ndarray, float]:
    """Capsule enclosing one collision geometry, in its *parent joint* frame.

    Returns:
        (a, b, radius): segment ends (3,), (3,) [m] and radius [m].
    """
    g = geom.geometry
    kind = type(g).__name__
    M = geom.placement
    if kind == "Sphere":
        a = b = np.zeros(3)
        r = float(g.radius)
    elif kind in ("Capsule", "Cylinder"):
        half = float(g.halfLength)
        a, b, r = np.array([0.0, 0.0, -half]), np.array([0.0, 0.0, half]), float(g.radius)
    else:
        pts = geometry_points(geom)
        centred = pts - pts.mean(axis=0)
        _, _, vt = np.linalg.svd(centred, full_matrices=False)
        candidates = [_capsule_around_axis(pts, ax) for ax in (*vt, *np.eye(3))]
        # Smallest volume wins: pi r^2 l + 4/3 pi r^3.
        a, b, r = min(candidates, key=lambda c: c[2] ** 2 * np.linalg.norm(c[1] - c[0]) + 4.0 / 3.0 * c[2] ** 3)
    a_j = M.rotation @ a + M.translation
    b_j = M.rotation @ b + M.translation
    return a_j, b_j, r + ENCLOSURE_PADDING


def build_spines(collision_model: pin.GeometryModel) -> Spines:
    """One spine per collision geometry object of ``collision_model``."""
    names, joints, a_list, b_list, radii = [], [], [], [], []
    for geom in collision_model.geometryObjects:
        a, b, r = fit_capsule(geom)
        names.append(geom.name)
        joints.append(geom.parentJoint)
        a_list.append(a)
        b_list.append(b)
        radii.append(r)
    if not names:
        raise RobotError("the robot has no collision geometry, so it has no spines")
    return Spines(
        names=tuple(names),
        joint=np.asarray(joints, dtype=int),
        a=np.asarray(a_list),
        b=np.asarray(b_list),
        radius=np.asarray(radii),
    )


@jit
def _world_points_kernel(joint_pos, joint_rot, joint, local, P):
    for c in range(joint_pos.shape[0]):
        for k in range(joint.shape[0]):
            j = joint[k]
            for x in range(3):
                P[c, k, x] = joint_pos[c, j, x]
                for y in range(3):
                    P[c, k, x] += joint_rot[c, j, x, y] * local[k, y]


def world_points(joint_pos: np.ndarray, joint_rot: np.ndarray, joint: np.ndarray, local: np.ndarray) -> np.ndarray:
    """Points fixed to joint frames, in the world for n configurations, shape (n, K, 3) [m].

    Args:
        joint_pos, joint_rot: joint frame origins (n, njoints, 3) and rotations (n, njoints, 3, 3).
        joint: each point's joint, shape (K,) int64; local: its position in that frame [m], (K, 3).
    """
    P = np.empty((len(joint_pos), len(joint), 3))
    _world_points_kernel(
        np.ascontiguousarray(joint_pos, dtype=np.float64), np.ascontiguousarray(joint_rot, dtype=np.float64),
        joint, local, P,
    )  # fmt: skip
    return P


def world_ends(spines: Spines, joint_pos: np.ndarray, joint_rot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Spine ends in the world for n configurations, shape (n, S, 3) each [m].

    Args:
        joint_pos: joint frame origins, shape (n, njoints, 3); joint_rot: their rotations,
            shape (n, njoints, 3, 3) (a :class:`~estrip_core.kinematics.KinematicsBatch`'s).
    """
    n, S = len(joint_pos), spines.count
    pos = np.ascontiguousarray(joint_pos, dtype=np.float64)
    rot = np.ascontiguousarray(joint_rot, dtype=np.float64)
    joint = np.ascontiguousarray(spines.joint, dtype=np.int64)
    A, B = np.empty((n, S, 3)), np.empty((n, S, 3))
    _world_points_kernel(pos, rot, joint, np.ascontiguousarray(spines.a, dtype=np.float64), A)
    _world_points_kernel(pos, rot, joint, np.ascontiguousarray(spines.b, dtype=np.float64), B)
    return A, B
