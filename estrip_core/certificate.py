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

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .hulls import MAX_LEVEL, ProtectiveHulls
from .kinematics import BatchKinematics, KinematicsBatch, MotionBound
from .obstacles import ObstacleSet
from .params import StripParams
from .robot import Robot
from .selfcollision import SelfCollision, SelfDistances
from .spines import world_ends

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

    @property
    def valid(self) -> bool:
        """Every consecutive pair connected: the whole motion is certified free."""
        return bool(self.connected.all())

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
        )


class Certifier:
    """Certifies sequences of configurations of one robot (see the module docstring).

    Args:
        robot: the robot.
        capacity: configurations its kinematics hold without growing.
    """

    def __init__(self, robot: Robot, capacity: int = 64):
        sp = robot.spines
        self.robot = robot
        self.kin = BatchKinematics(robot, capacity=capacity)
        self.radius = sp.radius
        self.motion = MotionBound(robot, np.concatenate([sp.joint, sp.joint]), np.concatenate([sp.a, sp.b]))
        self.self_collision = SelfCollision(robot)

    def spine_ends(self, kin: KinematicsBatch) -> tuple[np.ndarray, np.ndarray]:
        """Spine ends in the world, shape (n, S, 3) each [m]."""
        return world_ends(self.robot.spines, kin.joint_pos, kin.joint_rot)

    def delta(self, Q: np.ndarray, A: np.ndarray, B: np.ndarray, i: np.ndarray, j: np.ndarray) -> np.ndarray:
        """Rotation bound of each spine for each motion Q[i] -> Q[j], shape (P, S) [m]: how far
        the body strays from the straight interpolation of its spine (§2.4)."""
        S = A.shape[1]
        dev = self.motion.chord_deviation(Q, np.concatenate([A, B], axis=1), i, j)  # (P, 2S): both ends
        return np.maximum(dev[:, :S], dev[:, S:])

    def certify(
        self,
        Q: np.ndarray,
        u: np.ndarray,
        world: ObstacleSet,
        params: StripParams,
        onto_task: OntoTask | None = None,
    ) -> Certificate:
        """Hulls and connectivity of ``Q`` in ``world``, inserting midpoints where hulls are
        disconnected (``params.insert_rounds`` rounds, up to ``params.max_configs``).

        The kinematics of the result stay valid until the next call (they live in ``self.kin``).
        """
        inserted = 0
        for round_ in range(params.insert_rounds + 1):
            kin = self.kin.compute(Q, jacobians=True)  # Jacobians too: the strip's evaluation reuses them
            A, B = self.spine_ends(kin)
            hulls = ProtectiveHulls(A, B, self.radius, world, MAX_LEVEL)
            i = np.arange(len(Q) - 1)
            connected, _ = hulls.connected(i, i + 1, self.delta(Q, A, B, i, i + 1))
            self_d = self.self_collision.distances(Q, self.kin, A, B)
            connected &= self_d.connected(i, i + 1)
            room = params.max_configs - len(Q)
            if connected.all() or round_ == params.insert_rounds or room <= 0:
                break
            # Insertion refines a certificate; it cannot help where a configuration itself
            # collides, so only pairs of individually free configurations are split.
            every = np.arange(len(Q))
            free, _ = hulls.connected(every, every, np.zeros((len(Q), A.shape[1])))
            free &= self_d.free()
            bad = np.flatnonzero(~connected & free[:-1] & free[1:])[:room]
            if len(bad) == 0:
                break
            # The joint-space midpoint lies on the straight motion between its neighbours, so
            # inserting it refines the certificate without changing the trajectory. With a task,
            # it is moved onto the task (one servo step); the next round certifies it afresh.
            u_mid = 0.5 * (u[bad] + u[bad + 1])
            mid = 0.5 * (Q[bad] + Q[bad + 1])
            if onto_task is not None:
                mid = onto_task(mid, u_mid)
            Q = np.insert(Q, bad + 1, mid, axis=0)
            u = np.insert(u, bad + 1, u_mid)
            inserted += len(bad)
        self_d.freeze()  # the next kinematics call overwrites what refinement reads
        return Certificate(Q, u, kin, A, B, hulls, connected, inserted, self_d)

    def connected(self, cert: Certificate, i: np.ndarray, j: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """Are configurations i[p] and j[p] of ``cert`` connected, with ``margin`` [m] to spare?
        Shape (P,). For pairs that are not consecutive (a removal, a shortcut)."""
        ok, _ = cert.hulls.connected(i, j, self.delta(cert.Q, cert.A, cert.B, i, j), margin)
        return ok & cert.self_distance.connected(i, j, margin)
