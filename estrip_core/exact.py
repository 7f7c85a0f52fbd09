"""Exact body clearances: the finest level of detail of the certificate (paper §2.2, Fig. 3).

A spine's capsule encloses its body, and its bubbles are checked at points of the spine, so a
body whose real shape is much thinner than its capsule (a mobile base's box, a wrist, a hand)
can fail the bubble test while it is clearly free. The paper answers with more detail near
obstacles (Fig. 3); the most detail there is, is the body's own convex geometry. Where the
bubbles of a spine do not certify it, the certificate asks for the distance between that body's
convex hull (which contains its collision mesh; a box is its corners) and every obstacle, a
lower bound from GJK (:mod:`estrip_core.gjk`) for the primitive obstacles and the capsule's
clearance for meshes and point clouds (and for bodies that are spheres, capsules or cylinders,
which their capsule fits already):

- a configuration is free when that distance is positive;
- a straight motion q_i -> q_j is free for the body when ``d_i + d_j > L`` with L a bound on the
  path length of every point of the body over the motion: at parameter s every point is within
  ``s L`` of where it was at q_i and within ``(1 - s) L`` of where it will be at q_j, so its
  distance to the obstacles stays above ``max(d_i - s L, d_j - (1 - s) L) >= (d_i + d_j - L) / 2``.

L comes from the spine ends' bounds (:class:`~estrip_core.kinematics.MotionBound`, which bound
the speed over the whole motion): a point of the body is within r of a point of its spine, whose
speed is at most the larger of the ends' (speed is affine along a rigid segment), plus r times
the body's angular speed, at most the sum of its revolute joints' rates.

That motion test is first order (the clearance may fall by the whole path length); where it
refuses, the swept hull of :mod:`estrip_core.swept` (second order in the step) is tried.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from .distance import SEGMENT_ITERATIONS, _obstacle, segment_pair
from .gjk import _farthest, body_obstacle_lower_bound
from .jit import jit
from .obstacles import _KIND, CYLINDER, ObstacleSet
from .robot import Robot
from .spines import geometry_points
from .vec3 import at, sub

#: GJK's tolerance [m]: a distance is reported at most this much below the true one; also what is
#: subtracted from every result, so that rounding never turns it into more than a lower bound.
GJK_TOLERANCE = 1e-5


def body_vertices(robot: Robot, hulls: pin.GeometryModel) -> tuple[np.ndarray, np.ndarray]:
    """Every body's convex-hull vertices in its joint's frame, stacked: (V (N, 3) [m], offsets
    (S + 1,)); body s owns ``V[offsets[s]:offsets[s + 1]]``, none for a sphere, capsule or
    cylinder (its capsule is as good)."""
    parts, offsets = [], [0]
    for geom in hulls.geometryObjects:
        try:
            pts = geometry_points(geom)
        except Exception:  # noqa: BLE001 - a primitive without a vertex set: the capsule stands in
            pts = np.zeros((0, 3))
        M = geom.placement
        parts.append(pts @ np.asarray(M.rotation).T + np.asarray(M.translation))
        offsets.append(offsets[-1] + len(pts))
    V = np.ascontiguousarray(np.concatenate(parts) if parts else np.zeros((0, 3)))
    return V, np.asarray(offsets, dtype=np.int64)


#: Directions on which each body's vertex graph is checked against a scan of its vertices.
_CHECK_DIRECTIONS = 512


def body_graph(
    hulls: pin.GeometryModel, V: np.ndarray, offsets: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every body's hull vertex graph, for GJK's support search by hill climbing
    (:func:`estrip_core.gjk._farthest`): (adj_off (N + 1,), adj (E,), axes (N, 6)), CSR over the
    rows of :func:`body_vertices`' V (global indices): vertex k's neighbours are
    ``adj[adj_off[k]:adj_off[k + 1]]``; row ``offsets[s]`` of ``axes`` holds body s's vertices
    farthest along +x, -x, +y, -y, +z, -z (where a search starts: a few steps from the answer).

    The edges are coal's, which keeps each convex hull's vertex neighbours. The climb is exact
    only on a graph of the hull's edges over hull vertices alone, so each body's graph is checked
    against a scan of its vertices on ``_CHECK_DIRECTIONS`` directions and dropped if any answer
    differs; a body without one (a box, a primitive, a dropped graph) is scanned, as before.
    """
    edges: list[np.ndarray] = [np.zeros(0, dtype=np.int64) for _ in range(len(V))]
    axes = np.zeros((len(V), 6), dtype=np.int64)
    dirs = _fibonacci_sphere(_CHECK_DIRECTIONS)
    for s, geom in enumerate(hulls.geometryObjects):
        first, last = int(offsets[s]), int(offsets[s + 1])
        local = _coal_neighbours(geom.geometry, last - first)
        if local is None:
            continue
        body = [np.asarray(nb, dtype=np.int64) for nb in local]
        local_axes = _axis_extremes(V[first:last])
        if _graph_agrees(np.ascontiguousarray(V[first:last]), *_csr(body), local_axes[None], dirs):
            edges[first:last] = [first + nb for nb in body]
            axes[first] = first + local_axes
    return (*_csr(edges), axes)


def _axis_extremes(P: np.ndarray) -> np.ndarray:
    """The rows of P (n, 3) farthest along +x, -x, +y, -y, +z, -z, shape (6,)."""
    return np.stack([P.argmax(0), P.argmin(0)], axis=1).reshape(6).astype(np.int64)


def _coal_neighbours(g: object, count: int) -> list[list[int]] | None:
    """coal's neighbour lists of a convex hull's ``count`` vertices (local indices), None where
    the geometry keeps none or they do not index its vertices."""
    if count < 2 or not callable(getattr(g, "neighbors", None)) or getattr(g, "num_points", -1) != count:
        return None
    try:
        local = [list(g.neighbors(i)) for i in range(count)]  # type: ignore[attr-defined]
    except Exception:  # noqa: BLE001 - a geometry without neighbour lists: scanned
        return None
    if any(not nb or min(nb) < 0 or max(nb) >= count for nb in local):
        return None
    return local


def _csr(lists: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Neighbour lists as CSR: (offsets (n + 1,), concatenated entries)."""
    adj_off = np.zeros(len(lists) + 1, dtype=np.int64)
    adj_off[1:] = np.cumsum([len(x) for x in lists])
    adj = np.concatenate(lists).astype(np.int64) if lists else np.zeros(0, dtype=np.int64)
    return adj_off, np.ascontiguousarray(adj)


def _fibonacci_sphere(n: int) -> np.ndarray:
    """n directions spread evenly over the unit sphere, (n, 3)."""
    k = np.arange(n) + 0.5
    z = 1.0 - 2.0 * k / n
    phi = np.pi * (1.0 + 5.0**0.5) * k
    r = np.sqrt(1.0 - z * z)
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


@jit
def _graph_agrees(V, adj_off, adj, axes, dirs):
    """Does climbing the graph (adj_off, adj over V's rows; axes: its start vertices), from
    vertex 0, from its start and from the last answer, reach a vertex as far along each
    direction as a scan of all of V does?"""
    graph = (adj_off, adj, axes)
    start = 0
    for i in range(dirs.shape[0]):
        l0, l1, l2 = dirs[i, 0], dirs[i, 1], dirs[i, 2]
        best = -np.inf
        for k in range(V.shape[0]):
            best = max(best, V[k, 0] * l0 + V[k, 1] * l1 + V[k, 2] * l2)
        for s in (0, -1, start):
            k = _farthest(V, graph, 0, V.shape[0], s, l0, l1, l2)
            if V[k, 0] * l0 + V[k, 1] * l1 + V[k, 2] * l2 < best:
                return False
            start = k
    return True


@jit
def _exact_kernel(V, graph, offsets, body_joint, joint_pos, joint_rot, A, B, radius, obs, ci, si, iterations, tol, out):
    """out[k] = min over obstacles of the lower bound for body si[k] in configuration ci[k]:
    each obstacle's capsule clearance (spine ends A, B (n, S, 3), radii (S,), each pair as
    :func:`~estrip_core.distance.segment_distances` resolves it without a cutoff) and, for a
    body with hull vertices, GJK's bound against each primitive obstacle that could be nearest.
    In one pass: the capsule clearances computed apart took a quarter of the exact level's time
    in clutter (their normals and points, never read, and five (k, M) arrays per call)."""
    rows, nodes, prims = obs
    M = rows.shape[0]
    capsule = np.empty(M)
    for k in range(ci.shape[0]):
        c, s = ci[k], si[k]
        a = at(A, c, s)
        ab = sub(at(B, c, s), a)
        for m in range(M):
            capsule[m] = segment_pair(rows, nodes, prims, m, a, ab, np.inf, iterations)[0] - radius[s]
        first, last = offsets[s], offsets[s + 1]
        j = body_joint[s]
        R, t = joint_rot[c, j], (joint_pos[c, j, 0], joint_pos[c, j, 1], joint_pos[c, j, 2])
        best = np.inf
        for m in range(M):
            if capsule[m] < best:
                best = capsule[m]
        if last > first:
            # Refine each primitive obstacle that could be the nearest, nearest capsule bound first.
            order = np.argsort(capsule)
            best = np.inf
            for idx in range(order.shape[0]):
                m = order[idx]
                if capsule[m] >= best:
                    break
                ob = _obstacle(rows, m)
                kind = int(ob[_KIND])
                if kind <= CYLINDER:
                    d = body_obstacle_lower_bound(V, graph, first, last, R, t, ob, tol) - tol
                    d = max(d, capsule[m])  # both are lower bounds
                else:
                    d = capsule[m]
                if d < best:
                    best = d
                if best <= 0.0:
                    break
        out[k] = best


class ExactClearance:
    """Exact (convex-hull) clearances of the robot's bodies (see the module docstring).

    Args:
        robot: the robot; body s is its collision geometry s (the body of spine s).
        hulls: the robot's collision model with every mesh replaced by its convex hull
            (:class:`~estrip_core.selfcollision.SelfCollision` builds it).
        bodies: its bodies' hull vertices, offsets and vertex graph (:func:`body_vertices`,
            :func:`body_graph`) where already computed (``SelfCollision.hull_bodies``).
    """

    def __init__(
        self,
        robot: Robot,
        hulls: pin.GeometryModel,
        bodies: tuple[np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray, np.ndarray]] | None = None,
    ):
        self.spines = robot.spines
        if bodies is None:
            V, offsets = body_vertices(robot, hulls)
            bodies = (V, offsets, body_graph(hulls, V, offsets))
        self.V, self.offsets, self.graph = bodies
        self.joint = np.ascontiguousarray(robot.spines.joint, dtype=np.int64)
        self._radius = np.ascontiguousarray(robot.spines.radius, dtype=np.float64)

    def distances(
        self,
        joint_pos: np.ndarray,
        joint_rot: np.ndarray,
        A: np.ndarray,
        B: np.ndarray,
        ci: np.ndarray,
        si: np.ndarray,
        world: ObstacleSet,
    ) -> np.ndarray:
        """Lower bounds [m] on the distance of body si[k] in configuration ci[k] to every
        obstacle, shape (k,).

        Args:
            joint_pos, joint_rot: the configurations' joint placements, (n, njoints, 3) and
                (n, njoints, 3, 3) (a :class:`~estrip_core.kinematics.KinematicsBatch`'s).
            A, B: their spine ends [m], shape (n, S, 3) each.
        """
        out = np.full(len(ci), np.inf)
        if world.count == 0 or len(ci) == 0:
            return out
        f64 = np.float64
        _exact_kernel(
            self.V,
            self.graph,
            self.offsets,
            self.joint,
            np.ascontiguousarray(joint_pos, dtype=f64),
            np.ascontiguousarray(joint_rot, dtype=f64),
            np.ascontiguousarray(A, dtype=f64),
            np.ascontiguousarray(B, dtype=f64),
            self._radius,
            world.packed,
            np.ascontiguousarray(ci, dtype=np.int64),
            np.ascontiguousarray(si, dtype=np.int64),
            SEGMENT_ITERATIONS,
            GJK_TOLERANCE,
            out,
        )
        return out
