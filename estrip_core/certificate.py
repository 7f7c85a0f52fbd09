"""The certificate of a sequence of configurations (paper §2.4, §2.6): connected protective hulls.

A sequence ``Q`` (n, nq) is certified when every consecutive pair (q_i, q_{i+1}) is
*connected*: the straight joint-space motion between them keeps every body inside the union of
its two protective hulls (:mod:`estrip_core.hulls`, rotation bounded by
:class:`~estrip_core.kinematics.MotionBound`) and every self-collision pair apart
(:mod:`estrip_core.selfcollision`). Where a pair is not connected, its joint-space midpoint is
inserted (it lies on that straight motion, so the trajectory is unchanged) and the finer pairs
are checked, for a few rounds (§2.6).

The strip certifies every update with a :class:`Certifier`; anything else that must hand the
strip a certified sequence (a candidate route, a planner's path) uses the same one.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .distance import nearest_clearance
from .exact import ExactClearance
from .hulls import MAX_LEVEL, ProtectiveHulls, grown
from .jit import jit
from .kinematics import BatchKinematics, KinematicsBatch, MotionBound, joint_kinds, support_matrix
from .obstacles import ObstacleSet
from .params import StripParams
from .robot import Robot
from .selfcollision import Anchors, SelfCollision, SelfDistances
from .spines import world_ends
from .swept import SweptClearance

#: Configurations the certifier's kinematics compute in one chunk at least (a larger batch, a
#: long candidate or planner path, is computed in chunks: the ``Data`` never grow). Each
#: ``Data`` is ~140 kB for a 9-DOF arm on a base; at 128 the two pools of one strip's certifier
#: held 35 MB, most of an idle strip's memory, for chunks a planner's batch of 24 never filled.
PREPARED = 32

#: Moves inserted midpoints (k, nq) at parameters (k,) onto the task before they are certified.
OntoTask = Callable[[np.ndarray, np.ndarray], np.ndarray]


@dataclass
class Certificate:
    """Hulls and connectivity of one sequence of configurations in one world.

    Attributes:
        Q: the configurations (midpoints inserted), shape (n, nq).
        u: their path parameters, shape (n,).
        kin: their kinematics, with Jacobians.
        A, B: spine ends in the world [m], shape (n, S, 3) each.
        hulls: the protective hulls, with every bubble computed so far.
        connected: whether pair (i, i+1) is connected, shape (n-1,).
        insertions: midpoints inserted.
        self_distance: lower bounds of the self-collision pairs' distances, shape (n, P).
        edges: which consecutive pairs are motions (see :meth:`Certifier.certify`), shape (n-1,).
        first: connectedness of the given pairs before any insertion, shape (n0 - 1,).
        colliding: a configuration of the motion was found in collision (by the insertion's
            check; False where it did not look), so no refinement can certify it.
        given: rows of ``Q`` that hold the configurations given to certify, shape (n0,), when
            midpoints were inserted among them (None: none were).
    """

    Q: np.ndarray
    u: np.ndarray
    kin: KinematicsBatch
    A: np.ndarray
    B: np.ndarray
    hulls: ProtectiveHulls
    connected: np.ndarray
    insertions: int
    self_distance: SelfDistances
    edges: np.ndarray | None = None
    first: np.ndarray | None = None  # (n0 - 1,) connectedness of the given pairs, before any insertion
    colliding: bool = False
    given: np.ndarray | None = None

    @property
    def valid(self) -> bool:
        """Every consecutive pair connected: the whole motion is certified free."""
        return bool(self.connected.all())

    def before_insertions(self) -> Certificate:
        """The certificate of the given configurations alone, as if no midpoint had been inserted
        (its pairs' answers are ``first``): this one when none was."""
        if self.insertions == 0:
            return self
        assert self.given is not None and self.first is not None
        alone = self.take(self.given, self.first.copy())
        alone.insertions = 0
        return alone

    def take(self, idx: np.ndarray, connected: np.ndarray) -> Certificate:
        """The certificate of the configurations ``idx`` (increasing) only.

        Args:
            connected: connectedness of the new consecutive pairs, shape (len(idx) - 1,); the
                caller certified every pair that was not consecutive before.
        """
        return Certificate(
            self.Q[idx],
            self.u[idx],
            self.kin.take(idx),
            self.A[idx],
            self.B[idx],
            self.hulls.take(idx),
            connected,
            self.insertions,
            self.self_distance.take(idx),
            colliding=self.colliding,
        )


class Certifier:
    """Certifies sequences of configurations of one robot (see the module docstring).

    Args:
        robot: the robot.
        capacity: configurations its kinematics hold without growing.
        swept: whether the swept hulls (:mod:`estrip_core.swept`) certify motions the first-order
            test refuses (:meth:`_pairs`).
    """

    def __init__(self, robot: Robot, capacity: int = 64, swept: bool = False):
        self.use_swept = bool(swept)
        sp = robot.spines
        self.robot = robot
        # Room for what a planner's batch or a candidate asks at once, made now rather than
        # mid-update (a Data takes a while to create).
        self.kin = BatchKinematics(robot, capacity=max(capacity, PREPARED))
        self._mid_kin = BatchKinematics(robot, capacity=PREPARED)  # inserted midpoints
        self.radius = np.ascontiguousarray(sp.radius, dtype=np.float64)
        self._length = np.linalg.norm(sp.b - sp.a, axis=1)  # (S,) [m], each spine's length
        self.motion = MotionBound(robot, np.concatenate([sp.joint, sp.joint]), np.concatenate([sp.a, sp.b]))
        self.self_collision = SelfCollision(robot)
        self.exact = ExactClearance(robot, self.self_collision.hull_model, self.self_collision.hull_bodies)
        self.swept = SweptClearance(robot, self.exact)
        # Revolute joints (velocity index) moving each body: their rates bound its angular speed.
        revolute = np.array([kind == "revolute" for kind in joint_kinds(robot.model)])
        self._turns = np.ascontiguousarray((support_matrix(robot.model)[sp.joint] > 0) & revolute[None, :])  # (S, nv)

    def spine_ends(self, kin: KinematicsBatch) -> tuple[np.ndarray, np.ndarray]:
        """Spine ends in the world, shape (n, S, 3) each [m]."""
        return world_ends(self.robot.spines, kin.joint_pos, kin.joint_rot)

    def clearance(self, Q: np.ndarray, world: ObstacleSet, margin: float) -> np.ndarray:
        """Each configuration's smallest spine-capsule clearance in ``world`` [m], shape (n,),
        for ``Q`` (n, nq): exact up to ``margin``, a value above it where it is larger; +inf
        without obstacles. The cheap test before a certificate (no hulls, no insertion)."""
        if world.count == 0:
            return np.full(len(Q), np.inf)
        A, B = self.spine_ends(self.kin.compute(Q, jacobians=False))
        return nearest_clearance(A, B, self.radius, world, margin)

    def configurations_free(self, Q: np.ndarray, world: ObstacleSet, margin: float = 0.0) -> tuple[np.ndarray, Anchors]:
        """Is each configuration of Q (n, nq) free by itself, its bodies ``margin`` [m] or more
        from every obstacle and clear of self-collision? Shape (n,); and the configurations'
        self-collision anchors (exact distances where coal was asked).

        The same answer as :meth:`free` on a certificate of Q, for less: a configuration whose
        spine capsules clear every obstacle by the margin is settled by them (they cover the
        bodies); only the others get the bubbles and the bodies' exact distances, so a
        configuration is not refused for the capsules' conservatism."""
        Q = np.asarray(Q, dtype=float)
        kin = self.kin.compute(Q, jacobians=False)
        A, B = self.spine_ends(kin)
        self_d = self.self_collision.distances(Q, A, B)
        free = np.ones(len(Q), dtype=bool)
        if world.count:
            free = nearest_clearance(A, B, self.radius, world, margin) > margin
            rest = np.flatnonzero(~free)
            if len(rest):
                hulls = ProtectiveHulls(A[rest], B[rest], self.radius, world, MAX_LEVEL, length=self._length)
                sub = KinematicsBatch(kin.joint_pos[rest], kin.joint_rot[rest], None, None)
                free[rest] = self._obstacle_free(sub, hulls, np.arange(len(rest)), margin)
        k = np.flatnonzero(free)  # self-collision only where the obstacles leave the configuration free
        if len(k):
            free[k] = self_d.free(k, (kin.joint_pos, kin.joint_rot))
        return free, self_d.anchors

    def _pairs(
        self,
        Q: np.ndarray,
        kin: KinematicsBatch,
        hulls: ProtectiveHulls,
        self_d: SelfDistances,
        i: np.ndarray,
        j: np.ndarray,
        margin: float = 0.0,
    ) -> np.ndarray:
        """Connectedness of the motions Q[i] -> Q[j] (hulls and self-collision), shape (P,).

        Each spine's motion is certified by the cheapest test that can: where the hulls keep
        capsule distances (a world with a mesh or point cloud, see :meth:`certify`), the
        first-order test of :mod:`estrip_core.exact`, ``d_i + d_j - 2 margin > L``, with its
        capsule's clearances (computed for the forces anyway, and a lower bound on the body's);
        then its bubbles, coarsest level first; then the swept hull of :mod:`estrip_core.swept` (when
        the certifier uses it); then the first-order test with the body's exact clearances.
        The capsule test passes only where the exact one would (a capsule's clearance is at
        most its body's), so it decides no motion differently: it spares the bubbles (a
        mesh or point cloud's costliest queries) where the step is short for the clearance.
        """
        A, B = hulls.A, hulls.B
        S = A.shape[1]
        dev, arc = self.motion.bounds(Q, np.concatenate([A, B], axis=1), i, j, kin.J)
        L = None  # (P, S) path-length bounds, computed where a test needs them
        by_capsule = None
        if hulls.capsule_margin is not None:
            L = self._path_length(Q, arc, i, j)
            d = hulls.capsule_clearance(np.concatenate([i, j]))
            d_i, d_j = d[: len(i)], d[len(i) :]  # (np.split costs ~35 us a call)
            by_capsule = d_i + d_j - 2.0 * margin > L
        ok, level = hulls.connected(i, j, np.maximum(dev[:, :S], dev[:, S:]), margin, settled=by_capsule)
        if not ok.all():
            p, s = np.nonzero(level < 0)
            if L is None:
                L = self._path_length(Q, arc, i, j)
            # The swept hull first (second order: a body sliding past an obstacle, the usual
            # case near one; :mod:`estrip_core.swept`), then the first-order test with the
            # bodies' exact clearances (a turn the deviation bound overestimates).
            passed = np.zeros(len(p), dtype=bool)
            if self.use_swept:
                clear = self.swept.motion_clearance(
                    Q, kin.joint_pos, kin.joint_rot, A, B, i[p], j[p], s, L[p, s], hulls.obstacles, margin
                )
                passed = clear > margin
            rest = np.flatnonzero(~passed)
            if len(rest):
                pr, sr = p[rest], s[rest]
                d = self._exact(kin, hulls, np.concatenate([i[pr], j[pr]]), np.concatenate([sr, sr]))
                passed[rest] = d[: len(pr)] + d[len(pr) :] - 2.0 * margin > L[pr, sr]
            level[p[passed], s[passed]] = hulls.max_level + 1  # certified by the exact distances
            ok = np.all(level >= 0, axis=1)
        # Self-collision only where the obstacles let the motion pass: its bounds may need coal
        # (the costliest test), and a motion already disconnected gains nothing from it.
        k = np.flatnonzero(ok)
        if len(k):
            X = np.concatenate([A, B], axis=1)
            ok[k] = self_d.connected(i[k], j[k], margin, kin.J, X, (kin.joint_pos, kin.joint_rot))
        return ok

    def _path_length(self, Q: np.ndarray, arc: np.ndarray, i: np.ndarray, j: np.ndarray) -> np.ndarray:
        """L of :mod:`estrip_core.exact` for every spine's body over each motion Q[i] -> Q[j],
        shape (P, S) [m]: its spine ends' path-length bound ``arc`` (P, 2 S), the larger one,
        plus its radius times its angular speed bound (the rates of the revolute joints moving it)."""
        out = np.empty((len(i), len(self.radius)))
        _path_length_kernel(
            np.ascontiguousarray(Q, dtype=np.float64),
            np.ascontiguousarray(arc, dtype=np.float64),
            np.ascontiguousarray(i, dtype=np.int64),
            np.ascontiguousarray(j, dtype=np.int64),
            self._turns,
            self.radius,
            out,
        )
        return out

    def _exact(self, kin: KinematicsBatch, hulls: ProtectiveHulls, ci: np.ndarray, si: np.ndarray) -> np.ndarray:
        """The bodies' exact clearances (:mod:`estrip_core.exact`), computed once per entry."""
        todo = np.isnan(hulls.exact[ci, si])
        if todo.any():
            key = np.unique(ci[todo] * hulls.exact.shape[1] + si[todo])
            c, s = np.divmod(key, hulls.exact.shape[1])
            hulls.exact[c, s] = self.exact.distances(
                kin.joint_pos, kin.joint_rot, hulls.A, hulls.B, c, s, hulls.obstacles
            )
        return hulls.exact[ci, si]

    def _obstacle_free(
        self, kin: KinematicsBatch, hulls: ProtectiveHulls, rows: np.ndarray, margin: float
    ) -> np.ndarray:
        """Are the bodies of each configuration of ``rows`` ``margin`` [m] or more from every
        obstacle (capsules, bubbles, then the bodies' exact distances)? shape (len(rows),)."""
        by_capsule = hulls.capsule_clearance(rows) > margin if hulls.capsule_margin is not None else None
        free, level = hulls.connected(rows, rows, np.zeros((len(rows), hulls.A.shape[1])), margin, settled=by_capsule)
        if not free.all():
            p, s = np.nonzero(level < 0)
            level[p, s] = np.where(self._exact(kin, hulls, rows[p], s) > margin, hulls.max_level + 1, -1)
            free = np.all(level >= 0, axis=1)
        return free

    def _free(
        self,
        kin: KinematicsBatch,
        hulls: ProtectiveHulls,
        self_d: SelfDistances,
        rows: np.ndarray,
        margin: float = 0.0,
    ) -> np.ndarray:
        """Is each configuration of ``rows`` free by itself (hulls and self-collision), its
        bodies ``margin`` [m] or more from every obstacle? shape (len(rows),)."""
        free = self._obstacle_free(kin, hulls, rows, margin)
        k = np.flatnonzero(free)  # self-collision only where the obstacles leave the configuration free
        if len(k):
            free[k] = self_d.free(rows[k], (kin.joint_pos, kin.joint_rot))
        return free

    def certify(
        self,
        Q: np.ndarray,
        u: np.ndarray,
        world: ObstacleSet,
        params: StripParams,
        onto_task: OntoTask | None = None,
        prior: Certificate | None = None,
        anchors: Anchors | None = None,
        edges: np.ndarray | None = None,
        margin: float = 0.0,
        capsules: bool = True,
    ) -> Certificate:
        """Hulls and connectivity of ``Q`` in ``world``, inserting midpoints where hulls are
        disconnected (``params.insert_rounds`` rounds, up to ``params.max_configs``).

        Each round computes only what is new: the inserted midpoints' kinematics, hulls and
        self-collision bounds, and the two pairs that replace each split one.

        Args:
            prior: an earlier certificate of (mostly) the same configurations, matched by path
                parameter, whose exact self-collision distances anchor this one's bounds (so coal
                is rarely called); or ``anchors``, one row per configuration.
            edges: which consecutive pairs are motions to certify, shape (n-1,) bool (None: all).
                The others (between independent motions laid end to end, as a planner checks
                many edges at once) are reported connected and never split.
            margin: extra clearance [m] every certified motion keeps.
            capsules: whether the capsules' first-order test may come first (:meth:`_pairs`; only
                in a world with a mesh or point cloud), its distances exact up to ``params.d0``
                (the forces' own, when the strip adopts this certificate); a planner's long
                edges gain nothing from it.
        """
        Q = np.asarray(Q, dtype=float)
        kin = self.kin.compute(Q, jacobians=True)  # Jacobians too: the strip's evaluation reuses them
        A, B = self.spine_ends(kin)
        # The capsule distances exact up to d0 (the forces' own, when this strip is adopted),
        # where bubbles are dear: against a mesh or point cloud a bubble radius is a hierarchy
        # query (~0.6 us); against primitives it costs tens of ns, and the capsule distances of
        # the certificates an update discards would cost more than the bubbles they spare
        # (clutter_panda 1.2-1.4 -> 1.4-1.6 ms an update with them, point_cloud 1.6 -> 1.2).
        caps = params.d0 if capsules and world.has_geometry else None
        known = _carried(prior, u, A, B, world) if caps is not None else None
        hulls = ProtectiveHulls(A, B, self.radius, world, MAX_LEVEL, caps, known, self._length)
        self_d = self.self_collision.distances(Q, A, B, anchors if anchors is not None else _inherit(prior, Q, u))
        is_edge = np.ones(len(Q) - 1, dtype=bool) if edges is None else np.asarray(edges, dtype=bool).copy()
        i = np.flatnonzero(is_edge)
        connected = np.ones(len(Q) - 1, dtype=bool)
        rows = _Rows(Q, u, kin)
        connected[i] = self._pairs(rows.Q, rows.kin, hulls, self_d, i, i + 1, margin)
        first = connected.copy()
        # Midpoints are appended (physical rows in the order they came); ``seq`` is the strip's
        # order of the rows, so a round copies nothing that is already there.
        seq = np.arange(len(Q))
        inserted = 0
        colliding = False
        for _ in range(params.insert_rounds):
            room = params.max_configs - len(seq)
            if connected.all() or room <= 0:
                break
            bad = np.flatnonzero(~connected)
            # Insertion refines a certificate; it cannot help where a configuration itself
            # collides, so only pairs of individually free configurations are split, and one
            # motion (a strip, ``edges`` None) through a colliding configuration is not refined
            # at all: it stays uncertified whatever is inserted elsewhere (a blocked strip
            # used to grow to max_configs this way, each update slower than the last).
            ends = np.unique(np.concatenate([bad, bad + 1]))
            free = np.zeros(len(seq), dtype=bool)
            free[ends] = self._free(rows.kin, hulls, self_d, seq[ends])
            if edges is None and not free[ends].all():
                colliding = True
                break  # one motion through a colliding configuration: no refinement certifies it
            bad = bad[free[bad] & free[bad + 1]][:room]
            if len(bad) == 0:
                break
            # The joint-space midpoint lies on the straight motion between its neighbours, so
            # inserting it refines the certificate without changing the trajectory. With a task,
            # it is moved onto the task (one servo step); it is certified afresh below.
            a_row, b_row = seq[bad], seq[bad + 1]
            Qa, Qb = rows.Q[a_row], rows.Q[b_row]
            u_mid = 0.5 * (rows.u[a_row] + rows.u[b_row])
            mid = 0.5 * (Qa + Qb)
            if onto_task is not None:
                mid = onto_task(mid, u_mid)
            kin_mid = self._mid_kin.compute(mid, jacobians=True)
            A_mid, B_mid = self.spine_ends(kin_mid)
            near = np.where(np.linalg.norm(mid - Qa, axis=1) <= np.linalg.norm(mid - Qb, axis=1), a_row, b_row)
            new = rows.append(mid, u_mid, kin_mid)
            hulls.append(A_mid, B_mid)
            self_d.append(self.self_collision.distances(mid, A_mid, B_mid, self_d.anchors.take(near)))
            # Pair k of the old sequence is pair k + (splits before k) of the new one; a split
            # pair becomes two, both checked now; every other pair keeps its answer.
            split = bad + np.arange(len(bad))
            seq = np.insert(seq, bad + 1, new)
            connected = np.insert(connected, bad + 1, False)
            is_edge = np.insert(is_edge, bad + 1, True)
            check = np.concatenate([split, split + 1])
            connected[check] = self._pairs(rows.Q, rows.kin, hulls, self_d, seq[check], seq[check + 1], margin)
            inserted += len(bad)
        if inserted == 0:
            return Certificate(Q, u, kin, A, B, hulls, connected, 0, self_d, is_edge, first, colliding)
        hulls = hulls.take(seq)
        return Certificate(
            rows.Q[seq], rows.u[seq], rows.kin.take(seq), hulls.A, hulls.B, hulls, connected, inserted,
            self_d.take(seq), is_edge, first, colliding, np.flatnonzero(seq < len(Q)),
        )  # fmt: skip

    def recertify(
        self,
        base: Certificate,
        Q: np.ndarray,
        changed: np.ndarray,
        world: ObstacleSet,
        prior: Certificate | None = None,
    ) -> Certificate:
        """The certificate, without insertions, of ``Q`` (n, nq), which differs from ``base.Q``
        (a certificate without insertions, in ``world``) only in the rows ``changed`` (k,).

        The same answers as ``certify(Q, base.u, world, params without insertion rounds,
        prior=prior)``, for less: only the changed configurations' kinematics and bubbles are
        computed, and only the pairs they belong to are tested; every other pair keeps its
        answer (it depends on its two configurations alone). The self-collision bounds are
        computed afresh from ``prior``'s anchors, as ``certify`` has them: ``base``'s may have been
        refined by its own tests, and bounds tighter than a fresh certificate's would change
        answers. (Only the display's bubble levels may differ: unchanged configurations keep the
        levels their earlier pairs asked for.)"""
        Q = np.asarray(Q, dtype=float)
        changed = np.asarray(changed, dtype=np.int64)
        n = len(Q)
        assert base.insertions == 0 and len(base.Q) == n and base.hulls.obstacles is world
        u = base.u
        kin_k = self.kin.compute(Q[changed], jacobians=True)
        assert base.kin.J is not None and kin_k.J is not None
        joint_pos, joint_rot, J = base.kin.joint_pos.copy(), base.kin.joint_rot.copy(), base.kin.J.copy()
        joint_pos[changed], joint_rot[changed], J[changed] = kin_k.joint_pos, kin_k.joint_rot, kin_k.J
        kin = KinematicsBatch(joint_pos, joint_rot, J, None)
        A_k, B_k = self.spine_ends(kin_k)
        hulls = base.hulls.moved(changed, A_k, B_k)
        A, B = hulls.A.copy(), hulls.B.copy()
        self_d = self.self_collision.distances(Q, A, B, _inherit(prior, Q, u))
        connected = base.connected.copy()
        pairs = np.unique(np.concatenate([changed - 1, changed]))
        pairs = pairs[(pairs >= 0) & (pairs < n - 1)]
        if len(pairs):
            connected[pairs] = self._pairs(Q, kin, hulls, self_d, pairs, pairs + 1)
        edges = np.ones(n - 1, dtype=bool)
        return Certificate(Q, u.copy(), kin, A, B, hulls, connected, 0, self_d, edges, connected.copy())

    def free(self, cert: Certificate, rows: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """Is each configuration ``rows`` of ``cert`` free by itself, ``margin`` [m] or more
        from every obstacle? shape (len(rows),)."""
        return self._free(cert.kin, cert.hulls, cert.self_distance, rows, margin)

    def connected(self, cert: Certificate, i: np.ndarray, j: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """Are configurations i[p] and j[p] of ``cert`` connected, with ``margin`` [m] to spare?
        Shape (P,). For pairs that are not consecutive (a removal, a shortcut)."""
        return self._pairs(cert.Q, cert.kin, cert.hulls, cert.self_distance, i, j, margin)


@jit
def _path_length_kernel(Q, arc, i, j, turns, radius, out):
    """out[p, s] = max(arc[p, s], arc[p, S + s]) + radius[s] * (sum of |Q[j[p]] - Q[i[p]]| over
    the revolute joints turning body s), NaN where either end's bound is: the (P, S) bound of
    :meth:`Certifier._path_length` in one pass (numpy's gather, product and maximum took ~8 us
    a call for 24 pairs of the Panda's 17 bodies, up to three calls an update)."""
    S = radius.shape[0]
    for p in range(i.shape[0]):
        a, b = i[p], j[p]
        for s in range(S):
            turn = 0.0
            for k in range(Q.shape[1]):
                if turns[s, k]:
                    turn += abs(Q[b, k] - Q[a, k])
            x, y = arc[p, s], arc[p, S + s]
            out[p, s] = (math.nan if math.isnan(x) or math.isnan(y) else max(x, y)) + radius[s] * turn


class _Rows:
    """The configurations of a certificate under construction, their parameters and kinematics,
    in physical rows that grow by appending (see :func:`hulls.grown`)."""

    def __init__(self, Q: np.ndarray, u: np.ndarray, kin: KinematicsBatch):
        self.n = len(Q)
        self._Q, self._u = Q.copy(), np.array(u, dtype=float)
        assert kin.J is not None  # certification needs the Jacobians (motion bounds)
        self._pos, self._rot, self._J = kin.joint_pos, kin.joint_rot, kin.J

    @property
    def Q(self) -> np.ndarray:
        return self._Q[: self.n]

    @property
    def u(self) -> np.ndarray:
        return self._u[: self.n]

    @property
    def kin(self) -> KinematicsBatch:
        n = self.n
        return KinematicsBatch(self._pos[:n], self._rot[:n], self._J[:n], None)

    def append(self, Q: np.ndarray, u: np.ndarray, kin: KinematicsBatch) -> np.ndarray:
        k, n = len(Q), self.n
        for name, value in (("_Q", Q), ("_u", u), ("_pos", kin.joint_pos), ("_rot", kin.joint_rot), ("_J", kin.J)):
            setattr(self, name, grown(getattr(self, name), n + k))
            getattr(self, name)[n : n + k] = value
        self.n = n + k
        return np.arange(n, n + k)


def _carried(
    prior: Certificate | None, u: np.ndarray, A: np.ndarray, B: np.ndarray, world: ObstacleSet
) -> np.ndarray | None:
    """Lower bounds on the capsule clearances of configurations at parameters ``u`` (n,) with
    spine ends ``A``, ``B`` (n, S, 3) in ``world``, carried over from ``prior``'s capsule
    distances (:meth:`hulls.ProtectiveHulls.carried_bound`), shape (n, S); NaN where ``prior``
    has no configuration of the same parameter. None when it keeps no capsule distances or its
    world holds other obstacles."""
    if prior is None or prior.hulls.capsule_margin is None or len(prior.u) == 0:
        return None
    drift = world.drift_from(prior.hulls.obstacles)
    if drift is None:
        return None
    return prior.hulls.carried_bound(prior.u, u, A, B, drift)


def _inherit(prior: Certificate | None, Q: np.ndarray, u: np.ndarray) -> Anchors | None:
    """The anchors of ``prior``'s configurations for the configurations ``Q`` at parameters ``u``:
    those of the same parameter, else the nearer (in joint space) of the two around it."""
    if prior is None or len(prior.u) == 0:
        return None
    if prior.u is u or (len(prior.u) == len(u) and np.array_equal(prior.u, u)):  # the same, moved a little
        a = prior.self_distance.anchors
        return Anchors(a.q.copy(), a.d.copy())
    pu = prior.u
    hi = np.searchsorted(pu, u).clip(0, len(pu) - 1)
    lo = (hi - 1).clip(0, len(pu) - 1)
    same = pu[hi] == u
    nearer_lo = np.linalg.norm(prior.Q[lo] - Q, axis=1) < np.linalg.norm(prior.Q[hi] - Q, axis=1)
    rows = np.where(same | ~nearer_lo, hi, lo)
    return prior.self_distance.anchors.take(rows)
