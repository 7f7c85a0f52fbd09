"""Swept-hull certificates of straight motions, on the bodies' real convex geometry (paper §2.4).

The exact level of the certificate (:mod:`estrip_core.exact`) certifies a motion q_i -> q_j for
a body when ``d_i + d_j > L``: its clearance may fall by the path length L of its points. That
bound is first order: a body sliding past an obstacle 5 mm away, clear all along, is refused
as soon as its points travel more than 1 cm, so a strip hugging an obstacle needs a
configuration every centimetre (in clutter: 100 and more).

The swept hull is second order. Along the motion every point p of the body follows a curve
p(s), s in [0, 1], whose distance from the chord between its two ends is at most
``max |p''| / 8``; and ``|p''|`` is quadratic in the step ``dq = q_j - q_i`` (the body's
kinematics differentiated twice along it, below). The vertices of the body's convex hull stay
within that deviation ``delta`` of their chords, the chords lie in the convex hull H of the
body's hull vertices at q_i and at q_j, and the body at any s is the convex hull of its
vertices then, so the whole swept body lies in ``H`` grown by ``delta``. The motion is free of
an obstacle when GJK's lower bound on the distance of H to it exceeds ``delta``
(:func:`~estrip_core.gjk.swept_obstacle_lower_bound`): for the sliding body above, 5 mm of
clearance certify chords of several centimetres.

The deviation bound. With ``u_v`` the velocity of p per unit rate of joint v (``w_v x (p - o_v)``
for a revolute joint of axis w_v at o_v, the axis a_v for a prismatic one), ``p' = sum_v dq_v
u_v`` and ``p'' = sum_v dq_v u_v'``. Joints earlier in the chain turn w_v at a rate of at most
``R_v = sum_{w < v revolute} |dq_w|`` and move o_v, so for a revolute v
``|u_v'| <= |w_v'| |p - o_v| + |p' - o_v'| <= 2 R_v l_v + sum_{w >= v} |dq_w| l_w``, and for a
prismatic v ``|u_v'| = |a_v'| <= R_v``; ``l_v`` bounds ``|p - o_v|`` over the body and every
configuration (:func:`~estrip_core.kinematics.body_reach`; 1 for a prismatic joint). Only the
joints that move the body count; the root prismatic joints of a holonomic base add nothing.
"""

from __future__ import annotations

import numpy as np

from .distance import SEGMENT_ITERATIONS, _obstacle, segment_pair
from .exact import GJK_TOLERANCE, ExactClearance
from .gjk import swept_obstacle_lower_bound
from .jit import jit
from .kinematics import body_reach
from .obstacles import _KIND, CYLINDER, ObstacleSet
from .robot import Robot
from .vec3 import at, sub


@jit
def _deviation(Q, a, b, reach, revolute, s):
    """Bound [m] on how far any point of body s strays from its chord over Q[a] -> Q[b]:
    ``max |p''| / 8`` (module docstring); joints in velocity order, ancestors first."""
    total = 0.0  # sum over the joints moving the body of |dq_w| l_w
    for v in range(reach.shape[1]):
        total += abs(Q[b, v] - Q[a, v]) * reach[s, v]
    turned = 0.0  # R_v: the revolute rates before v
    before = 0.0  # sum over w < v of |dq_w| l_w
    acc = 0.0
    for v in range(reach.shape[1]):
        lv = reach[s, v]
        if lv == 0.0:
            continue  # joint v does not move the body
        dq = abs(Q[b, v] - Q[a, v])
        if revolute[v]:
            acc += dq * (2.0 * turned * lv + (total - before))
            turned += dq
        else:
            acc += dq * turned
        before += dq * lv
    return 0.125 * acc


@jit
def _swept_kernel(
    V, graph, offsets, joint, joint_pos, joint_rot, Q, reach, revolute, A, B, radius, obs, i, j, si, L, margin, tol, out
):
    """out[k] = a lower bound on body si[k]'s clearance over the motion Q[i[k]] -> Q[j[k]]:
    per obstacle the better of the capsules' first-order bound ``(d_i + d_j - L) / 2`` and the
    swept hull's GJK bound less the deviation, the smallest over the obstacles."""
    rows, nodes, prims = obs
    M = rows.shape[0]
    first_order = np.empty(M)
    for k in range(i.shape[0]):
        a, b, s = i[k], j[k], si[k]
        # Capsule distances exact up to L + 2 margin: an obstacle farther at both ends leaves
        # the motion more than margin of clearance (a lower bound beyond the cutoff).
        cutoff = L[k] + 2.0 * margin + radius[s]
        for m in range(M):
            a_i, a_j = at(A, a, s), at(A, b, s)
            d_i = segment_pair(rows, nodes, prims, m, a_i, sub(at(B, a, s), a_i), cutoff, SEGMENT_ITERATIONS)[0]
            d_j = segment_pair(rows, nodes, prims, m, a_j, sub(at(B, b, s), a_j), cutoff, SEGMENT_ITERATIONS)[0]
            first_order[m] = 0.5 * (d_i + d_j - 2.0 * radius[s] - L[k])
        first, last = offsets[s], offsets[s + 1]
        jt = joint[s]
        R1, t1 = joint_rot[a, jt], (joint_pos[a, jt, 0], joint_pos[a, jt, 1], joint_pos[a, jt, 2])
        R2, t2 = joint_rot[b, jt], (joint_pos[b, jt, 0], joint_pos[b, jt, 1], joint_pos[b, jt, 2])
        delta = _deviation(Q, a, b, reach, revolute, s) + tol
        order = np.argsort(first_order)
        best = np.inf
        for idx in range(M):
            m = order[idx]
            d = first_order[m]
            if d >= best:
                break  # every later obstacle's bound is at least this one's
            ob = _obstacle(rows, m)
            if last > first and int(ob[_KIND]) <= CYLINDER:
                d = max(d, swept_obstacle_lower_bound(V, graph, first, last, R1, t1, R2, t2, ob, tol) - delta)
            if d < best:
                best = d
        out[k] = best


class SweptClearance:
    """Second-order motion certificates of the robot's bodies (see the module docstring).

    Args:
        robot: the robot; body s is its collision geometry s (the body of spine s).
        exact: the robot's exact clearances, whose bodies' hull vertices (body frame) and
            joints the swept hulls share.
    """

    def __init__(self, robot: Robot, exact: ExactClearance):
        self.spines = robot.spines
        self.V, self.graph, self.offsets, self.joint = exact.V, exact.graph, exact.offsets, exact.joint
        self.radius = np.ascontiguousarray(robot.spines.radius, dtype=np.float64)
        reach, revolute = body_reach(robot)
        self.reach = np.ascontiguousarray(reach, dtype=np.float64)
        self.revolute = np.ascontiguousarray(revolute, dtype=np.bool_)

    def deviation(self, Q: np.ndarray, i: np.ndarray, j: np.ndarray, si: np.ndarray) -> np.ndarray:
        """The bound on how far any point of body si[k] strays from its chord over the motion
        Q[i[k]] -> Q[j[k]] [m], shape (k,)."""
        Q = np.ascontiguousarray(Q, dtype=np.float64)
        return np.array([_deviation(Q, a, b, self.reach, self.revolute, s) for a, b, s in zip(i, j, si, strict=True)])

    def motion_clearance(
        self,
        Q: np.ndarray,
        joint_pos: np.ndarray,
        joint_rot: np.ndarray,
        A: np.ndarray,
        B: np.ndarray,
        i: np.ndarray,
        j: np.ndarray,
        si: np.ndarray,
        L: np.ndarray,
        world: ObstacleSet,
        margin: float = 0.0,
    ) -> np.ndarray:
        """Lower bounds [m] on body si[k]'s clearance all along the straight motion
        Q[i[k]] -> Q[j[k]], shape (k,).

        Args:
            Q: configurations (n, nq); joint_pos, joint_rot: their joint placements (a
                :class:`~estrip_core.kinematics.KinematicsBatch`'s); A, B: their spine ends [m],
                (n, S, 3) each.
            L: a bound on the path length of every point of the body over each motion [m], (k,):
                where the swept hull does not apply (a mesh or point-cloud obstacle, a body that
                is a primitive) the capsules' ``(d_i + d_j - L) / 2`` stands in.
            margin: the clearance the caller asks for [m]: obstacles that leave more than it
                at both ends are not resolved exactly (their bound stays above it).
        """
        out = np.full(len(i), np.inf)
        if world.count == 0 or len(i) == 0:
            return out
        _swept_kernel(
            self.V,
            self.graph,
            self.offsets,
            self.joint,
            np.ascontiguousarray(joint_pos, dtype=np.float64),
            np.ascontiguousarray(joint_rot, dtype=np.float64),
            np.ascontiguousarray(Q, dtype=np.float64),
            self.reach,
            self.revolute,
            np.ascontiguousarray(A, dtype=np.float64),
            np.ascontiguousarray(B, dtype=np.float64),
            self.radius,
            world.packed,
            np.ascontiguousarray(i, dtype=np.int64),
            np.ascontiguousarray(j, dtype=np.int64),
            np.ascontiguousarray(si, dtype=np.int64),
            np.ascontiguousarray(L, dtype=np.float64),
            float(margin),
            GJK_TOLERANCE,
            out,
        )
        return out
