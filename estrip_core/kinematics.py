"""Batched kinematics: one Pinocchio ``Data`` per configuration, results read through views.

Reading Pinocchio results element by element costs more than computing them (NOTES.md), so
each ``Data`` is created once and its ``oMi`` placements, ``J`` and ``M`` are kept as live numpy
views; one ``np.array`` over the views gathers a whole batch. ``oMi`` is a contiguous
``std::vector<SE3>``, so one strided view per ``Data`` covers every joint's placement
(:func:`placement_view`): gathering 32 configurations then costs ~5 us instead of the ~85 us of
one view per joint (measured, mobile_ur5).
"""

from __future__ import annotations

import ctypes
import math
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from .errors import RobotError
from .jit import jit
from .robot import Robot


@dataclass(frozen=True)
class KinematicsBatch:
    """Kinematics of n configurations.

    Attributes:
        joint_pos: joint frame origins in the world [m], shape (n, njoints, 3); index 0 is the universe.
        joint_rot: joint frame rotations, shape (n, njoints, 3, 3).
        J: joint Jacobians in the WORLD convention (spatial velocity at the world origin),
            shape (n, 6, nv); rows are (linear, angular).
        M: joint-space inertia A(q) [kg, kg m^2], shape (n, nv, nv), or None when not asked for.
    """

    joint_pos: np.ndarray
    joint_rot: np.ndarray
    J: np.ndarray | None
    M: np.ndarray | None

    def take(self, idx: np.ndarray) -> KinematicsBatch:
        """The configurations ``idx`` only."""
        return KinematicsBatch(
            self.joint_pos[idx],
            self.joint_rot[idx],
            None if self.J is None else self.J[idx],
            None if self.M is None else self.M[idx],
        )


def support_matrix(model: pin.Model) -> np.ndarray:
    """``S[j, k]`` is 1 when velocity index k moves joint j's frame, shape (njoints, nv)."""
    S = np.zeros((model.njoints, model.nv))
    for j in range(1, model.njoints):
        for k in model.supports[j][1:]:
            idx = model.joints[k].idx_v
            S[j, idx : idx + model.joints[k].nv] = 1.0
    return S


def joint_kinds(model: pin.Model) -> list[str]:
    """``'prismatic'`` or ``'revolute'`` for each joint in velocity order (1-DOF joints only)."""
    kinds = []
    for j in range(1, model.njoints):
        sn = model.joints[j].shortname()
        if model.joints[j].nv != 1:
            raise RobotError(
                f"joint {model.names[j]!r} ({sn}) has {model.joints[j].nv} DOF; only 1-DOF joints are supported"
            )
        if sn.startswith("JointModelP"):  # PX, PY, PZ, PrismaticUnaligned
            kinds.append("prismatic")
        elif sn.startswith("JointModelR"):  # RX, RY, RZ, RevoluteUnaligned
            kinds.append("revolute")
        else:
            raise RobotError(f"joint {model.names[j]!r} has unsupported type {sn}")
    return kinds


def motion_bound_coefficients(robot: Robot, joint: np.ndarray, local: np.ndarray) -> np.ndarray:
    """Arc-length coefficients of points attached to the robot, shape (n_pts, nv).

    For the straight joint-space motion q(s) = q0 + s dq, a point attached to joint ``joint[p]``
    at ``local[p]`` (joint frame) moves along a curve of length at most ``C[p] @ |dq|``:
    a revolute joint k moves it at speed ``|w_k x (p - o_k)| <= |p - o_k|`` per unit joint speed,
    and ``|p - o_k|`` is bounded by the chain length from joint k to the point (sum of the joint
    placement offsets in between, the travel of prismatic joints in between, and ``|local|``);
    a prismatic joint moves it at unit speed. This is the bound that accounts for rotation
    between consecutive configurations (paper §2.4). :class:`MotionBound` tightens it for the
    prismatic joints at the root (a holonomic base).
    """
    model = robot.model
    kinds = joint_kinds(model)
    lower = np.asarray(model.lowerPositionLimit)
    upper = np.asarray(model.upperPositionLimit)
    C = np.zeros((len(joint), model.nv))
    for p, (j, x) in enumerate(zip(joint, local, strict=True)):
        if j == 0:
            continue
        chain = list(model.supports[int(j)])[1:]  # joints from the root to j
        reach = float(np.linalg.norm(x))
        # Walk from j back to the root, accumulating the chain length beyond each joint.
        for k in reversed(chain):
            v = model.joints[k].idx_v
            if kinds[k - 1] == "prismatic":
                C[p, v] = 1.0
            else:
                C[p, v] = reach
            reach += float(np.linalg.norm(model.jointPlacements[k].translation))
            if kinds[k - 1] == "prismatic":
                q = model.joints[k].idx_q
                reach += float(max(abs(lower[q]), abs(upper[q])))
    return C


def body_reach(robot: Robot) -> tuple[np.ndarray, np.ndarray]:
    """How far any point of each spine's body can be from each joint, and which joints move it.

    Returns:
        (reach (S, nv) [m], revolute (nv,) bool): ``reach[s, v]`` is 0 where joint v does not
        move body s, 1 for a prismatic joint (unit speed), and for a revolute one a bound on
        ``|p - o_v|`` for every point p of the body in every configuration: the larger of the
        spine ends' chain lengths (:func:`motion_bound_coefficients`; the distance to o_v is
        convex along the spine) plus the radius (every point is within r of the spine).
    """
    sp = robot.spines
    C_a = motion_bound_coefficients(robot, sp.joint, sp.a)
    C_b = motion_bound_coefficients(robot, sp.joint, sp.b)
    revolute = np.array([kind == "revolute" for kind in joint_kinds(robot.model)], dtype=bool)
    moved = support_matrix(robot.model)[sp.joint] > 0  # (S, nv): joint v moves body s
    reach = np.where(moved, np.where(revolute[None, :], np.maximum(C_a, C_b) + sp.radius[:, None], 1.0), 0.0)
    return reach, revolute


def root_prismatic(robot: Robot) -> tuple[np.ndarray, np.ndarray]:
    """Velocity indices and world axes (3, m) of the prismatic joints with no revolute ancestor.

    Their axes never rotate, so together they translate every point by exactly
    ``axes @ dq[idx]``: a Euclidean, not a summed, contribution to the arc length.
    """
    model = robot.model
    kinds = joint_kinds(model)
    idx = []
    for j in range(1, model.njoints):
        if kinds[j - 1] != "prismatic" or any(kinds[k - 1] != "prismatic" for k in model.supports[j][1:]):
            break
        idx.append(model.joints[j].idx_v)
    data = model.createData()
    J = np.asarray(pin.computeJointJacobians(model, data, pin.neutral(model))).reshape(6, model.nv)
    return np.asarray(idx, dtype=int), J[:3, idx].reshape(3, len(idx))


@jit
def _unpack_placements(blocks, pos, rot):
    """Split SE3 blocks (n, nj, 12), as :func:`placement_view` reads them (the rotation
    column-major, then the translation), into positions (n, nj, 3) and row-major rotations
    (n, nj, 3, 3): one pass instead of a transposed copy and a sliced one (~6 us a batch)."""
    for c in range(blocks.shape[0]):
        for j in range(blocks.shape[1]):
            for r in range(3):
                pos[c, j, r] = blocks[c, j, 9 + r]
                for k in range(3):
                    rot[c, j, r, k] = blocks[c, j, 3 * k + r]


@jit
def _mirror_upper(M):
    """Copy the upper triangle of each (nv, nv) matrix onto its lower one, in place."""
    for c in range(M.shape[0]):
        for i in range(M.shape[1]):
            for j in range(i):
                M[c, i, j] = M[c, j, i]


@jit
def _levers_kernel(C, J, X, i, j, out):
    """out[e, k, v] = |J_lin,v + J_ang,v x p_k|, point k's distance from joint v's axis in
    configuration e (WORLD Jacobian), for the configurations that start or end a motion (i, j)
    and the joints that move the point (``C[k, v] > 0``): once per configuration, not once per
    motion end (most configurations end one motion and start the next)."""
    seen = np.zeros(X.shape[0], dtype=np.bool_)
    for m in range(2 * i.shape[0]):
        e = i[m] if m < i.shape[0] else j[m - i.shape[0]]
        if seen[e]:
            continue
        seen[e] = True
        for k in range(X.shape[1]):
            p0, p1, p2 = X[e, k, 0], X[e, k, 1], X[e, k, 2]
            for v in range(C.shape[1]):
                if C[k, v] == 0.0:
                    continue
                w0, w1, w2 = J[e, 3, v], J[e, 4, v], J[e, 5, v]
                u0 = J[e, 0, v] + w1 * p2 - w2 * p1
                u1 = J[e, 1, v] + w2 * p0 - w0 * p2
                u2 = J[e, 2, v] + w0 * p1 - w1 * p0
                out[e, k, v] = math.sqrt(u0 * u0 + u1 * u1 + u2 * u2)


@jit
def _arc_length(C, root_idx, root_axes, moved_by_root, levers, Q, a, b, k):
    """Path-length bound [m] of point k under the straight motion Q[a] -> Q[b] (see MotionBound).

    With levers (``levers.shape[0] > 0``, :func:`_levers_kernel`) each revolute joint's lever
    is the point's distance from the joint's axis at the two ends, widened by what the joints
    between that axis and the point can change it along the motion; without, the chain length
    ``C``.
    """
    shift2 = 0.0  # the root prismatic joints translate every point they move by exactly this
    if moved_by_root[k]:
        for x in range(3):
            s = 0.0
            for r in range(root_idx.shape[0]):
                s += root_axes[x, r] * (Q[b, root_idx[r]] - Q[a, root_idx[r]])
            shift2 += s * s
    L = math.sqrt(shift2)
    tight = levers.shape[0] > 0
    downstream = 0.0  # sum over the joints after v (towards the point) of C |dq|
    for v in range(C.shape[1] - 1, -1, -1):
        c = C[k, v]
        if c == 0.0:
            continue
        dq = abs(Q[b, v] - Q[a, v])
        lever = c
        if tight and dq > 0.0:
            lever = min(c, 0.5 * (levers[a, k, v] + levers[b, k, v] + downstream))
        L += lever * dq
        downstream += c * dq
    return L


@jit
def _deviation_kernel(C, root_idx, root_axes, moved_by_root, levers, Q, X, i, j, out, arc):
    for p in range(i.shape[0]):
        a, b = i[p], j[p]
        for k in range(X.shape[1]):
            L = _arc_length(C, root_idx, root_axes, moved_by_root, levers, Q, a, b, k)
            c2 = (X[b, k, 0] - X[a, k, 0]) ** 2 + (X[b, k, 1] - X[a, k, 1]) ** 2 + (X[b, k, 2] - X[a, k, 2]) ** 2
            out[p, k] = 0.5 * math.sqrt(max(L * L - c2, 0.0))
            arc[p, k] = L


class MotionBound:
    """Upper bound on the path length of points under straight joint-space motions.

    ``L = |axes @ dq_root| + sum_v lever_v |dq_v|``: the root prismatic joints (a holonomic base)
    as one translation, every other prismatic joint at unit speed, and each revolute joint v by
    the point's *lever*, its distance from v's axis. The lever is bounded by the chain length
    from v to the point (:func:`motion_bound_coefficients`, the same for every configuration),
    and, given the Jacobians of the motion's two end configurations, more tightly: it depends only
    on the joints between v and the point (v's own rotation and everything before v move axis and
    point together), which change it by at most ``R_v = sum_{m after v} C_m |dq_m|`` over the
    motion, so along it the lever stays below ``min(l_a + s R_v, l_b + (1 - s) R_v) <=
    (l_a + l_b + R_v) / 2`` with l_a, l_b its values at the ends (``|J_lin,v + J_ang,v x p|``
    from the WORLD Jacobian). Between nearby configurations that is the real lever, not the arm's
    reach, and it decides how tight the rotation bound of the hulls (§2.4) is.

    Args:
        robot: the robot.
        joint: the joint each point is attached to, shape (n_pts,).
        local: the points in their joint frames [m], shape (n_pts, 3).
    """

    def __init__(self, robot: Robot, joint: np.ndarray, local: np.ndarray):
        self.C = motion_bound_coefficients(robot, joint, local)
        self.root_idx, self.root_axes = root_prismatic(robot)
        self._moved_by_root = support_matrix(robot.model)[np.asarray(joint)][:, self.root_idx].any(axis=1)
        self.C[:, self.root_idx] = 0.0
        self._nv = robot.model.nv

    def chord_deviation(
        self, Q: np.ndarray, X: np.ndarray, i: np.ndarray, j: np.ndarray, J: np.ndarray | None = None
    ) -> np.ndarray:
        """:meth:`bounds`' deviations only."""
        return self.bounds(Q, X, i, j, J)[0]

    def bounds(
        self, Q: np.ndarray, X: np.ndarray, i: np.ndarray, j: np.ndarray, J: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """How far each point's true path strays from its chord, for the motions Q[i] -> Q[j].

        ``sqrt(L^2 - c^2) / 2`` (:func:`hulls.rotation_bound`) with L the path-length bound and c
        the chord between the point's positions ``X[i]`` and ``X[j]``.

        Args:
            Q: configurations, shape (n, nq); X: the points in them [m], shape (n, n_pts, 3).
            i, j: the P motions' start and end configurations, shape (P,).
            J: the configurations' WORLD joint Jacobians, shape (n, 6, nv), for the tight levers
                (None: the chain lengths, :meth:`arc_length`).

        Returns:
            (deviation, L), both shape (P, n_pts) [m]: L is also a bound on the point's speed
            over the whole motion (per unit of the motion parameter).
        """
        out = np.empty((len(i), X.shape[1]))
        arc = np.empty((len(i), X.shape[1]))
        X = np.ascontiguousarray(X, dtype=np.float64)
        i = np.ascontiguousarray(i, dtype=np.int64)
        j = np.ascontiguousarray(j, dtype=np.int64)
        levers = np.zeros((0, 0, 0))
        if J is not None:
            levers = np.empty((len(X), X.shape[1], self._nv))  # rows outside i and j stay unread
            _levers_kernel(self.C, np.ascontiguousarray(J, dtype=np.float64), X, i, j, levers)
        _deviation_kernel(
            self.C,
            self.root_idx,
            np.ascontiguousarray(self.root_axes, dtype=np.float64),
            self._moved_by_root,
            levers,
            np.ascontiguousarray(Q, dtype=np.float64),
            X,
            i,
            j,
            out,
            arc,
        )
        return out, arc

    def arc_length(self, dQ: np.ndarray) -> np.ndarray:
        """Path-length bounds [m] for joint steps ``dQ`` (P, nv) from the chain lengths alone
        (valid from any configuration), shape (P, n_pts)."""
        L = np.abs(dQ) @ self.C.T
        if len(self.root_idx):
            shift = np.linalg.norm(dQ[:, self.root_idx] @ self.root_axes.T, axis=1)
            L += shift[:, None] * self._moved_by_root[None, :]
        return L


#: Doubles in one SE3 as Pinocchio stores it: the rotation (column-major), then the translation.
_SE3_DOUBLES = 12


def placement_view(data: pin.Data) -> np.ndarray | None:
    """A live view of every ``data.oMi[j]``, shape (njoints, 12): the rotation column-major
    (``R[r, c]`` at ``3 c + r``), then the translation.

    The layout is checked, not assumed: every joint's rotation and translation must sit at the
    offsets and with the strides this view reads; otherwise None (read one view per joint
    then). The view keeps ``data`` alive; ``data.oMi`` is never resized, so its memory stays put.
    """
    rots = [data.oMi[j].rotation for j in range(len(data.oMi))]
    trans = [data.oMi[j].translation for j in range(len(data.oMi))]
    base = rots[0].__array_interface__["data"][0]
    step = rots[1].__array_interface__["data"][0] - base if len(rots) > 1 else 8 * _SE3_DOUBLES
    for j, (R, t) in enumerate(zip(rots, trans, strict=True)):
        if (
            R.dtype != np.float64
            or R.strides != (8, 24)
            or t.strides != (8,)
            or R.__array_interface__["data"][0] != base + j * step
            or t.__array_interface__["data"][0] != base + j * step + 72
        ):
            return None
    if step < 8 * _SE3_DOUBLES or step % 8:
        return None
    count = (len(rots) - 1) * step // 8 + _SE3_DOUBLES
    buffer = (ctypes.c_double * count).from_address(base)
    buffer._owner = data  # type: ignore[attr-defined]  # the view keeps the buffer alive, and the buffer the Data
    flat = np.ctypeslib.as_array(buffer)
    return np.lib.stride_tricks.as_strided(flat, shape=(len(rots), _SE3_DOUBLES), strides=(step, 8))


class BatchKinematics:
    """Kinematics of configurations with one ``Data`` each, ``capacity`` of them at a time.

    The ``Data`` are made once: a larger batch (a planner's samples, a long candidate) is
    computed in chunks of ``capacity``. Grown on demand, the pool would keep the largest batch
    it was ever asked for (a Data is ~150 kB for a 9-DOF arm on a base): a live heap that
    rises with every record-sized search.
    """

    def __init__(self, robot: Robot, capacity: int = 64):
        if capacity < 1:
            raise ValueError(f"capacity must be at least 1, not {capacity}")
        self.model = robot.model
        self.nj = self.model.njoints
        self.capacity = capacity
        self._datas: list[pin.Data] = []
        self._placements: list[np.ndarray] = []  # (nj, 12) per Data, see placement_view
        self._strided = True  # False: the layout check failed, read one view per joint
        self._J_views: list[np.ndarray] = []
        self._M_views: list[np.ndarray] = []
        self._make(capacity)

    def _make(self, capacity: int) -> None:
        while len(self._datas) < capacity:
            d = self.model.createData()
            self._datas.append(d)
            view = placement_view(d) if self._strided else None
            if view is None:
                self._strided = False  # views are read only while every Data has one
            else:
                self._placements.append(view)
            self._J_views.append(d.J)
            self._M_views.append(d.M)

    def _gather_placements(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """(joint_pos (n, nj, 3), joint_rot (n, nj, 3, 3)) of the first n ``Data``."""
        if self._strided:
            blocks = np.array(self._placements[:n])  # (n, nj, 12)
        else:
            blocks = np.array(
                [[np.concatenate([m.rotation.T.ravel(), m.translation]) for m in d.oMi] for d in self._datas[:n]]
            ).reshape(n, self.nj, _SE3_DOUBLES)
        pos, rot = np.empty((n, self.nj, 3)), np.empty((n, self.nj, 3, 3))
        _unpack_placements(blocks, pos, rot)
        return pos, rot

    def inertia(self, Q: np.ndarray) -> np.ndarray:
        """Joint-space inertia A(q) of the configurations ``Q`` (n, nq), shape (n, nv, nv)."""
        n = len(Q)
        if n > self.capacity:
            return np.concatenate([self.inertia(Q[i : i + self.capacity]) for i in range(0, n, self.capacity)])
        model, datas = self.model, self._datas
        for i in range(n):
            pin.crba(model, datas[i], Q[i])
        M = np.array(self._M_views[:n]).reshape(n, model.nv, model.nv)
        _mirror_upper(M)  # crba fills the upper triangle only (Pinocchio 3; 4 fills both)
        return M

    def compute(self, Q: np.ndarray, jacobians: bool = True, inertia: bool = False) -> KinematicsBatch:
        """Kinematics of the configurations ``Q`` (n, nq)."""
        n = len(Q)
        if n > self.capacity:
            parts = [self.compute(Q[i : i + self.capacity], jacobians, inertia) for i in range(0, n, self.capacity)]
            return KinematicsBatch(
                joint_pos=np.concatenate([k.joint_pos for k in parts]),
                joint_rot=np.concatenate([k.joint_rot for k in parts]),
                J=np.concatenate([k.J for k in parts if k.J is not None]) if jacobians else None,
                M=np.concatenate([k.M for k in parts if k.M is not None]) if inertia else None,
            )
        model = self.model
        datas = self._datas
        if jacobians:
            for i in range(n):
                pin.computeJointJacobians(model, datas[i], Q[i])
        else:
            for i in range(n):
                pin.forwardKinematics(model, datas[i], Q[i])
        M = self.inertia(Q) if inertia else None
        joint_pos, joint_rot = self._gather_placements(n)
        return KinematicsBatch(
            joint_pos=joint_pos,
            joint_rot=joint_rot,
            J=np.array(self._J_views[:n]).reshape(n, 6, model.nv) if jacobians else None,  # 1-DOF: vectors
            M=M,
        )
