"""Self-collision certificates between consecutive configurations.

For each collision pair of the robot's model (as the model lists them: most exclude adjacent links,
z1's does not, so its always-touching stator/mover pair makes every z1 strip invalid) a lower
bound on the distance between the two bodies is needed at every configuration: the capsule
distance of their spines first (vectorised), and where that is too small to certify, the exact
distance between the convex hulls of the real collision geometry (a hull contains its mesh, so
its distance is a lower bound too): GJK's separating-plane bound, compiled, for two vertex sets
(meshes, boxes; :func:`estrip_core.gjk.body_pair_lower_bound`), coal's where a body is a
sphere, capsule or cylinder.

Between configurations q_i and q_j the two bodies move *relative to each other* only through the
joints below their deepest common ancestor; the chain-length bound of
:func:`kinematics.motion_bound_coefficients`, restricted to those joints, bounds that relative
motion by L_a + L_b. The distance along the straight joint-space motion then stays above
``(d_i + d_j - L_a - L_b) / 2``, so the pair is certified when ``d_i + d_j > L_a + L_b``.

The same bound makes every exact distance reusable: a pair's distance changes by at most
``rel . |q - q'|`` between any two configurations (``rel`` its relative-motion coefficients), so
``d(q') - rel . |q - q'|`` is a lower bound at q. Every (configuration, pair) entry keeps its
last exact distance and where it was computed (its *anchor*), and the next update's certificate
inherits the anchors of the configurations it keeps (a strip moves little per update), so most
entries are certified from their anchors without calling coal.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from .distance import segment_segment
from .exact import body_graph, body_vertices
from .gjk import body_pair_lower_bound
from .hulls import grown
from .jit import jit
from .kinematics import MotionBound, body_reach
from .robot import Robot
from .vec3 import at

#: Subtracted from coal's GJK distances [m]: they are accurate to about 1e-6 m, and a lower
#: bound must stay one.
GJK_TOLERANCE = 1e-5


def _hull_model(gm: pin.GeometryModel, pairs: np.ndarray) -> pin.GeometryModel:
    """A copy of ``gm`` whose meshes are replaced by their convex hulls (primitives kept),
    with the collision pairs ``pairs`` (P, 2) in that order."""
    out = pin.GeometryModel()
    for geom in gm.geometryObjects:
        g = geom.geometry
        if type(g).__name__.startswith("BVHModel"):
            g = g.clone()
            g.buildConvexHull(True, "Qt")
            g = g.convex
        out.addGeometryObject(pin.GeometryObject(geom.name, geom.parentJoint, geom.parentFrame, geom.placement, g))
    return _add_pairs(out, pairs)


def _with_pairs(gm: pin.GeometryModel, pairs: np.ndarray) -> pin.GeometryModel:
    """A model of ``gm``'s geometry objects (their geometries shared, not copied: a hull is
    computed once) with the collision pairs ``pairs`` (P, 2) alone, in that order."""
    out = pin.GeometryModel()
    for geom in gm.geometryObjects:
        out.addGeometryObject(
            pin.GeometryObject(geom.name, geom.parentJoint, geom.parentFrame, geom.placement, geom.geometry)
        )
    return _add_pairs(out, pairs)


def _add_pairs(gm: pin.GeometryModel, pairs: np.ndarray) -> pin.GeometryModel:
    """``gm`` (a model of no pairs) with the collision pairs ``pairs`` (P, 2), in that order."""
    for a, b in pairs:
        gm.addCollisionPair(pin.CollisionPair(int(a), int(b)))
    return gm


@jit
def _capsule_kernel(A, B, pairs, radius, d, pa, pb):
    """Capsule clearance of every pair in every configuration, and the closest spine points."""
    for c in range(A.shape[0]):
        for k in range(pairs.shape[0]):
            a, b = pairs[k, 0], pairs[k, 1]
            a0, a1, b0, b1 = at(A, c, a), at(B, c, a), at(A, c, b), at(B, c, b)
            s, t = segment_segment(a0, a1, b0, b1)
            dist2 = 0.0
            for x in range(3):
                pa[c, k, x] = a0[x] + s * (a1[x] - a0[x])
                pb[c, k, x] = b0[x] + t * (b1[x] - b0[x])
                dist2 += (pa[c, k, x] - pb[c, k, x]) ** 2
            d[c, k] = math.sqrt(dist2) - radius[a] - radius[b]


@jit
def _pair_exact_kernel(V, graph, offsets, body_joint, pairs, joint_pos, joint_rot, ci, pi, tol, out):
    """out[k] = a lower bound [m] on the distance of the convex hulls of pair pi[k]'s two bodies in
    configuration ci[k] (GJK, less ``tol``), NaN where a body has no vertex set (a sphere, a
    capsule or a cylinder: coal computes those)."""
    for k in range(ci.shape[0]):
        c, p = ci[k], pi[k]
        a, b = pairs[p, 0], pairs[p, 1]
        a0, a1, b0, b1 = offsets[a], offsets[a + 1], offsets[b], offsets[b + 1]
        if a1 == a0 or b1 == b0:
            out[k] = np.nan
            continue
        ja, jb = body_joint[a], body_joint[b]
        ta = (joint_pos[c, ja, 0], joint_pos[c, ja, 1], joint_pos[c, ja, 2])
        tb = (joint_pos[c, jb, 0], joint_pos[c, jb, 1], joint_pos[c, jb, 2])
        out[k] = body_pair_lower_bound(V, graph, a0, a1, joint_rot[c, ja], ta, b0, b1, joint_rot[c, jb], tb, tol) - tol


@jit
def _first_order_kernel(Q, i, j, rel, d, margin, L, ok):
    """The chain-length test of :meth:`SelfDistances.connected` in one pass: ``L[p, k] =
    sum_v |Q[j[p], v] - Q[i[p], v]| rel[k, v]`` (:meth:`SelfCollision.relative_motion`) and
    ``ok[p, k] = d[i[p], k] + d[j[p], k] - 2 margin > L[p, k]``, for motions p and pairs k.
    Returns how many entries failed."""
    failed = 0
    for p in range(i.shape[0]):
        a, b = i[p], j[p]
        for k in range(rel.shape[0]):
            s = 0.0
            for v in range(rel.shape[1]):
                s += abs(Q[b, v] - Q[a, v]) * rel[k, v]
            L[p, k] = s
            good = d[a, k] + d[b, k] - 2.0 * margin > s
            ok[p, k] = good
            if not good:
                failed += 1
    return failed


@jit
def _anchored_bound(Q, rel_joint, rel, anchor_q, anchor_d, out):
    """``out = max(out, anchor_d - rel . |q - anchor_q|)`` over the relative joints of each pair,
    for every configuration and pair (anchor_d = -inf: no anchor)."""
    for c in range(Q.shape[0]):
        for p in range(rel_joint.shape[0]):
            bound = anchor_d[c, p]
            if bound <= out[c, p]:
                continue
            for r in range(rel_joint.shape[1]):
                v = rel_joint[p, r]
                if v < 0:
                    break
                bound -= rel[p, v] * abs(Q[c, v] - anchor_q[c, p, r])
            if bound > out[c, p]:
                out[c, p] = bound


@jit
def _relative_kernel(C, J, Q, X, pairs, own, revolute, radius, ci, cj, pk, out):
    """See :meth:`SelfCollision.relative_motion_at`."""
    S = radius.shape[0]
    nv = C.shape[1]
    for e in range(ci.shape[0]):
        a, b, k = ci[e], cj[e], pk[e]
        total = 0.0
        for side in range(2):
            body = pairs[k, side]
            farthest = 0.0
            for end in (body, S + body):
                L, downstream = 0.0, 0.0
                for v in range(nv - 1, -1, -1):
                    c = C[end, v]
                    if not own[k, side, v] or c == 0.0:
                        continue
                    dq = abs(Q[b, v] - Q[a, v])
                    lever = c
                    if dq > 0.0 and revolute[v]:
                        ends = 0.0
                        for g in (a, b):
                            w0, w1, w2 = J[g, 3, v], J[g, 4, v], J[g, 5, v]
                            p0, p1, p2 = X[g, end, 0], X[g, end, 1], X[g, end, 2]
                            u0 = J[g, 0, v] + w1 * p2 - w2 * p1
                            u1 = J[g, 1, v] + w2 * p0 - w0 * p2
                            u2 = J[g, 2, v] + w0 * p1 - w1 * p0
                            ends += math.sqrt(u0 * u0 + u1 * u1 + u2 * u2)
                        lever = min(c, 0.5 * (ends + downstream))
                    L += lever * dq
                    downstream += c * dq
                farthest = max(farthest, L)
            turn = 0.0
            for v in range(nv):
                if own[k, side, v] and revolute[v]:
                    turn += abs(Q[b, v] - Q[a, v])
            total += farthest + radius[body] * turn
        out[e] = total


class SelfCollision:
    """Self-collision distances and certificates for one robot."""

    def __init__(self, robot: Robot):
        model, gm, sp = robot.model, robot.collision_model, robot.spines
        pairs = np.array([(p.first, p.second) for p in gm.collisionPairs], dtype=int).reshape(-1, 2)
        self.pairs = pairs
        self.count = len(pairs)
        self._sp = sp
        self._model = model
        self._hulls = _hull_model(gm, pairs)
        self._geom_data: pin.GeometryData | None = None  # placed for one configuration at a time
        # Relative-motion coefficients of each body of each pair, shape (P, nv) each: the
        # bound for any point of the capsule (ends' bound plus the radius for revolute joints).
        C_body, revolute = body_reach(robot)  # by velocity index
        rel = np.zeros((self.count, model.nv))
        for k, (a, b) in enumerate(pairs):
            ja, jb = int(sp.joint[a]), int(sp.joint[b])
            sa = set(model.supports[ja]) if ja else {0}
            sb = set(model.supports[jb]) if jb else {0}
            common = sa & sb
            for body, joints in ((a, sa), (b, sb)):
                for j in joints - common - {0}:
                    v = model.joints[j].idx_v
                    rel[k, v] += C_body[body, v]
        self._rel = rel
        self._rel_joints = [np.flatnonzero(r > 0) for r in rel]
        # For the tight bound (see relative_motion_at): which joints move each body of each pair
        # and not the other, (P, 2, nv), and which joints are revolute.
        own = np.zeros((self.count, 2, model.nv), dtype=bool)
        for k, (a, b) in enumerate(pairs):
            sa = set(model.supports[int(sp.joint[a])]) if sp.joint[a] else {0}
            sb = set(model.supports[int(sp.joint[b])]) if sp.joint[b] else {0}
            for side, joints in ((0, sa - sb), (1, sb - sa)):
                for j in joints - {0}:
                    own[k, side, model.joints[j].idx_v] = True
        self._own = own
        self._revolute = revolute
        ends = MotionBound(robot, np.concatenate([sp.joint, sp.joint]), np.concatenate([sp.a, sp.b]))
        self._C_ends = ends.C  # (2S, nv) chain lengths of the spine ends (root prismatic joints are common)
        # Pairs that move relative to each other through one joint only and are certified free
        # over its whole range can never collide: they are dropped (soundly, see _never_collide).
        keep = [k for k in range(self.count) if not self._never_collide(robot, k)]
        dropped = sorted(set(range(self.count)) - set(keep))
        self.pruned = [(gm.geometryObjects[int(a)].name, gm.geometryObjects[int(b)].name) for a, b in pairs[dropped]]
        self.pairs, self._rel, self._own = pairs[keep], rel[keep], own[keep]
        self._rel_joints = [self._rel_joints[k] for k in keep]
        self.count = len(keep)
        self._hulls = _with_pairs(self._hulls, self.pairs)  # the hulls above, the kept pairs
        #: The collision model with every mesh replaced by its convex hull (primitives kept).
        self.hull_model = self._hulls
        # Each body's hull vertices in its joint's frame (none for a sphere, capsule or cylinder)
        # and their graph, for the compiled exact distances (see exact()).
        self._V, self._offsets = body_vertices(robot, self._hulls)
        self._graph = body_graph(self._hulls, self._V, self._offsets)
        #: (V, offsets, graph) of the hull model's bodies, shared with :class:`~estrip_core.exact.ExactClearance`.
        self.hull_bodies = (self._V, self._offsets, self._graph)
        self._body_joint = np.ascontiguousarray(sp.joint, dtype=np.int64)
        # The joints each pair's distance depends on (rel_joint, padded with -1): an anchor keeps
        # their values where its exact distance was computed.
        width = max((len(r) for r in self._rel_joints), default=0)
        self._rel_joint = np.full((self.count, max(width, 1)), -1, dtype=np.int64)
        for k, r in enumerate(self._rel_joints):
            self._rel_joint[k, : len(r)] = r
        self._data = model.createData()

    def _never_collide(self, robot: Robot, k: int, max_samples: int = 5000) -> bool:
        """Certify pair k free over the whole range of its single relative joint, if it has one.

        Sweeping that joint from its lower to its upper limit, each sample's convex-hull distance
        d covers the next step w with ``d_i + d_{i+1} > C w`` (C the pair's relative-motion
        coefficient), the same certificate as between strip configurations. Any other joint
        moves both bodies rigidly together, so the pair's distance depends on this joint alone.
        """
        joints = self._rel_joints[k]
        if len(joints) != 1:
            return False
        v = int(joints[0])
        C = float(self._rel[k, v])
        model = self._model
        lo, hi = float(model.lowerPositionLimit[v]), float(model.upperPositionLimit[v])
        data, gd = model.createData(), pin.GeometryData(self._hulls)
        q = robot.q_nominal.copy()

        def distance(x: float) -> float:
            q[v] = x
            pin.forwardKinematics(model, data, q)
            pin.updateGeometryPlacements(model, data, self._hulls, gd)
            return pin.computeDistance(self._hulls, gd, k).min_distance - GJK_TOLERANCE

        x, d = lo, distance(lo)
        for _ in range(max_samples):
            if d <= 0.0:
                return False
            if x >= hi:
                return True
            w = min(0.9 * d / C, hi - x)
            x_next = x + w
            d_next = distance(x_next)
            if d + d_next <= C * w:
                return False
            x, d = x_next, d_next
        return False

    def capsule_distances(self, A: np.ndarray, B: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Capsule clearance of every pair in every configuration and the closest spine points.

        Args:
            A, B: spine ends in the world, shape (n, S, 3) each.

        Returns:
            (d (n, P) [m], pa (n, P, 3), pb (n, P, 3)): clearance (negative when the capsules
            overlap) and the closest points on the two spines.
        """
        n, P = len(A), self.count
        d, pa, pb = np.empty((n, P)), np.empty((n, P, 3)), np.empty((n, P, 3))
        A = np.ascontiguousarray(A, dtype=np.float64)
        B = np.ascontiguousarray(B, dtype=np.float64)
        _capsule_kernel(A, B, self.pairs, self._sp.radius, d, pa, pb)
        return d, pa, pb

    def distances(self, Q: np.ndarray, A: np.ndarray, B: np.ndarray, anchors: Anchors | None = None) -> SelfDistances:
        """Lower bounds on the distance of every collision pair in every configuration.

        Capsule distances and, where given, the Lipschitz bounds of the configurations' anchors
        (exact distances from an earlier certificate); the certificate refines them to
        convex-hull distances only where it needs to.
        """
        capsule = self.capsule_distances(A, B)
        if anchors is None:
            anchors = Anchors.none(len(Q), self.count, self._rel_joint.shape[1])
        d = capsule[0].copy()
        if self.count:
            _anchored_bound(Q, self._rel_joint, self._rel, anchors.q, anchors.d, d)
        return SelfDistances(self, Q, d, capsule, anchors)

    def relative_motion(self, dQ: np.ndarray) -> np.ndarray:
        """Bound on how far the two bodies of each pair move relative to each other, (P', P) [m]."""
        return np.abs(dQ) @ self._rel.T

    def first_order(
        self, Q: np.ndarray, i: np.ndarray, j: np.ndarray, d: np.ndarray, margin: float
    ) -> tuple[np.ndarray, np.ndarray, int]:
        """The chain-length test of the motions Q[i] -> Q[j] with the pairs' distances d (n, P)
        [m]: the bounds L (:meth:`relative_motion`), shape (len(i), P) [m], whether
        ``d_i + d_j - 2 margin > L`` for each, (len(i), P) bool, and how many did not; one
        compiled pass."""
        i = np.ascontiguousarray(i, dtype=np.int64)
        j = np.ascontiguousarray(j, dtype=np.int64)
        L = np.empty((len(i), len(self.pairs)))
        ok = np.empty((len(i), len(self.pairs)), dtype=np.bool_)
        f64 = np.float64
        failed = _first_order_kernel(
            np.ascontiguousarray(Q, dtype=f64),
            i,
            j,
            self._rel,
            np.ascontiguousarray(d, dtype=f64),
            float(margin),
            L,
            ok,
        )
        return L, ok, int(failed)

    def relative_motion_at(
        self, Q: np.ndarray, J: np.ndarray, X: np.ndarray, ci: np.ndarray, cj: np.ndarray, pk: np.ndarray
    ) -> np.ndarray:
        """A tighter bound of the same for the motions Q[ci] -> Q[cj] of pairs pk, shape (k,) [m].

        Each body moves relative to the other only through its own joints (below their common
        ancestor); a point of it moves at most ``sum_v lever_v |dq_v|``, with each revolute
        joint's lever the point's distance from the axis at the motion's ends (from the WORLD
        Jacobians J (n, 6, nv)) widened by what the joints after it can change it, as
        :class:`~estrip_core.kinematics.MotionBound` bounds the spine ends X (n, 2S, 3); any
        point of the body is within r of its spine (speed affine along it, so at most the
        ends'), plus r times its angular speed.
        """
        out = np.empty(len(ci))
        _relative_kernel(
            self._C_ends,
            np.ascontiguousarray(J, dtype=np.float64),
            np.ascontiguousarray(Q, dtype=np.float64),
            np.ascontiguousarray(X, dtype=np.float64),
            self.pairs,
            self._own,
            self._revolute,
            self._sp.radius,
            np.ascontiguousarray(ci, dtype=np.int64),
            np.ascontiguousarray(cj, dtype=np.int64),
            np.ascontiguousarray(pk, dtype=np.int64),
            out,
        )
        return out

    def exact(
        self, Q: np.ndarray, ci: np.ndarray, pi: np.ndarray, placements: tuple[np.ndarray, np.ndarray] | None = None
    ) -> np.ndarray:
        """Convex-hull distances [m] (lower bounds of the real meshes' distance) of pairs pi in
        configurations Q[ci], shape (len(ci),); the entries should be grouped by configuration.

        With the configurations' joint placements (``placements``: joint_pos (n, nj, 3) and
        joint_rot (n, nj, 3, 3), a :class:`~estrip_core.kinematics.KinematicsBatch`'s), the pairs
        of two vertex sets get GJK's separating-plane bound in one compiled call (a lower bound
        within ``GJK_TOLERANCE`` of the distance; 0 less that where they touch); the others,
        and all without placements, get coal's distance, one Python call each (5 us an entry).
        """
        out = np.full(len(ci), np.nan)
        if placements is not None and len(ci):
            joint_pos, joint_rot = placements
            _pair_exact_kernel(
                self._V,
                self._graph,
                self._offsets,
                self._body_joint,
                self.pairs,
                np.ascontiguousarray(joint_pos, dtype=np.float64),
                np.ascontiguousarray(joint_rot, dtype=np.float64),
                np.ascontiguousarray(ci, dtype=np.int64),
                np.ascontiguousarray(pi, dtype=np.int64),
                GJK_TOLERANCE,
                out,
            )
        rest = np.flatnonzero(np.isnan(out))
        if len(rest):
            out[rest] = self._coal_exact(Q, ci[rest], pi[rest])
        return out

    def _coal_exact(self, Q: np.ndarray, ci: np.ndarray, pi: np.ndarray) -> np.ndarray:
        """coal's convex-hull distances of pairs pi in configurations Q[ci] (grouped by configuration)."""
        out = np.empty(len(ci))
        placed = -1
        if self._geom_data is None:  # made on first use: the hull model's pairs are complete by then
            self._geom_data = pin.GeometryData(self._hulls)
        gd, data = self._geom_data, self._data
        for k, (c, p) in enumerate(zip(ci.tolist(), pi.tolist(), strict=True)):
            if placed != c:
                pin.forwardKinematics(self._model, data, Q[c])
                pin.updateGeometryPlacements(self._model, data, self._hulls, gd)
                placed = c
            out[k] = pin.computeDistance(self._hulls, gd, p).min_distance - GJK_TOLERANCE
        return out

    def anchor_joints(self, Q: np.ndarray, ci: np.ndarray, pi: np.ndarray) -> np.ndarray:
        """The values of each entry's relative joints at Q[ci] (padded), shape (len(ci), R)."""
        idx = self._rel_joint[pi]  # (k, R), -1 padded
        return np.where(idx >= 0, Q[ci[:, None], np.maximum(idx, 0)], 0.0)


@dataclass
class Anchors:
    """Where the exact distances of n configurations' self-collision pairs were last computed.

    Attributes:
        q: the relative joints' values there, shape (n, P, R) (R: the most relative joints of a pair).
        d: the exact distance there [m] (-inf: none), shape (n, P).
    """

    q: np.ndarray
    d: np.ndarray

    @staticmethod
    def none(n: int, P: int, R: int) -> Anchors:
        return Anchors(np.zeros((n, P, R)), np.full((n, P), -np.inf))

    def take(self, idx: np.ndarray) -> Anchors:
        """The anchors of rows ``idx`` (any order, repeats allowed)."""
        return Anchors(self.q[idx], self.d[idx])


class SelfDistances:
    """Distance lower bounds of the self-collision pairs for n configurations, shape (n, P).

    Starts from capsule distances and the anchors' Lipschitz bounds and is refined, entry by
    entry, to the exact distance of the convex hulls (also a lower bound, and a much tighter one)
    where a certificate fails; each refined entry becomes that configuration's new anchor.
    """

    def __init__(
        self,
        owner: SelfCollision,
        Q: np.ndarray,
        d: np.ndarray,
        capsule: tuple[np.ndarray, np.ndarray, np.ndarray],
        anchors: Anchors,
    ):
        self._owner = owner
        self.n = len(Q)
        self._Q, self._d = np.array(Q, dtype=float), d
        self._exact = np.zeros(d.shape, dtype=bool)
        self._capsule = [np.asarray(x) for x in capsule]
        self._aq, self._ad = anchors.q, anchors.d

    # Rows can be appended (inserted midpoints), so the arrays have spare capacity: read them
    # through these views of the first n rows (writes go through).
    @property
    def Q(self) -> np.ndarray:
        return self._Q[: self.n]

    @property
    def d(self) -> np.ndarray:
        """The distance lower bounds [m], shape (n, P)."""
        return self._d[: self.n]

    @property
    def exact(self) -> np.ndarray:
        """Where ``d`` is coal's distance of the convex hulls, shape (n, P)."""
        return self._exact[: self.n]

    @property
    def capsule(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The unrefined capsule terms (d (n, P), pa, pb (n, P, 3)), for link-link repulsion."""
        return (self._capsule[0][: self.n], self._capsule[1][: self.n], self._capsule[2][: self.n])

    @property
    def anchors(self) -> Anchors:
        return Anchors(self._aq[: self.n], self._ad[: self.n])

    def take(self, idx: np.ndarray) -> SelfDistances:
        """The rows of configurations ``idx``."""
        out = SelfDistances(
            self._owner, self.Q[idx], self.d[idx], tuple(x[idx] for x in self.capsule), self.anchors.take(idx)
        )
        out._exact = self.exact[idx]
        return out

    def append(self, other: SelfDistances) -> np.ndarray:
        """Add ``other``'s rows (k more configurations); returns their rows (k,)."""
        k, n = other.n, self.n
        names = ("_Q", "_d", "_exact", "_aq", "_ad")
        for name in names:
            setattr(self, name, grown(getattr(self, name), n + k))
            getattr(self, name)[n : n + k] = getattr(other, name)[:k]
        for x in range(3):
            self._capsule[x] = grown(self._capsule[x], n + k)
            self._capsule[x][n : n + k] = other._capsule[x][:k]
        self.n = n + k
        return np.arange(n, n + k)

    def _refine(self, ci: np.ndarray, pi: np.ndarray, placements: tuple[np.ndarray, np.ndarray] | None) -> None:
        """Entries (ci, pi) to the exact convex-hull distance (:meth:`SelfCollision.exact`, with
        the configurations' joint placements where given), each computed once; they become
        their configurations' anchors."""
        todo = ~self.exact[ci, pi]
        if not todo.any():
            return
        key = np.unique(ci[todo] * self.d.shape[1] + pi[todo])
        c, p = np.divmod(key, self.d.shape[1])
        exact = self._owner.exact(self.Q, c, p, placements)
        self.d[c, p] = np.maximum(self.d[c, p], exact)
        self.exact[c, p] = True
        self.anchors.q[c, p] = self._owner.anchor_joints(self.Q, c, p)
        self.anchors.d[c, p] = exact

    def free(
        self, rows: np.ndarray | None = None, placements: tuple[np.ndarray, np.ndarray] | None = None
    ) -> np.ndarray:
        """Is each configuration (of ``rows``; all by default) free of self-collision? shape
        (len(rows),). ``placements``: the configurations' joint placements (see :meth:`connected`)."""
        d = self.d if rows is None else self.d[rows]
        ci, pi = np.nonzero(d <= 0.0)
        if len(ci):
            self._refine(ci if rows is None else rows[ci], pi, placements)
            d = self.d if rows is None else self.d[rows]
        return np.all(d > 0.0, axis=1)

    def connected(
        self,
        i: np.ndarray,
        j: np.ndarray,
        margin: float = 0.0,
        J: np.ndarray | None = None,
        X: np.ndarray | None = None,
        placements: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> np.ndarray:
        """Is the straight motion from Q[i] to Q[j] free of self-collision? shape (len(i),).

        Certified when ``d_i + d_j > L_a + L_b`` for every pair (module docstring), with
        ``margin`` [m] of extra clearance demanded on each side. Where the chain-length bound of
        L does not certify, the tighter one from the configurations' Jacobians ``J`` and spine
        ends ``X`` is tried (when given), then the distances are refined to the convex hulls'
        (compiled where the configurations' joint placements, joint_pos and joint_rot, are
        given; coal otherwise: :meth:`SelfCollision.exact`).
        """
        if self.d.shape[1] == 0:
            return np.ones(len(i), dtype=bool)
        L, ok, failed = self._owner.first_order(self.Q, i, j, self.d, margin)
        if failed == 0:
            return np.ones(len(i), dtype=bool)
        bad_k, bad_p = np.nonzero(~ok)
        if len(bad_k) and J is not None and X is not None:
            L[bad_k, bad_p] = self._owner.relative_motion_at(self.Q, J, X, i[bad_k], j[bad_k], bad_p)
            ok[bad_k, bad_p] = self.d[i[bad_k], bad_p] + self.d[j[bad_k], bad_p] - 2.0 * margin > L[bad_k, bad_p]
            bad_k, bad_p = np.nonzero(~ok)
        if len(bad_k):
            self._refine(np.concatenate([i[bad_k], j[bad_k]]), np.concatenate([bad_p, bad_p]), placements)
            ok[bad_k, bad_p] = self.d[i[bad_k], bad_p] + self.d[j[bad_k], bad_p] - 2.0 * margin > L[bad_k, bad_p]
        return np.all(ok, axis=1)
