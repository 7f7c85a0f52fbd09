"""The elastic strip (paper §2.4–2.6): a sequence of configurations deformed by forces and
kept certified by connected protective hulls.

Only the owner of an :class:`ElasticStrip` calls :meth:`ElasticStrip.step`; what it returns, a
frozen :class:`StripState` with read-only arrays, is the only thing that should cross a thread.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from . import forces
from .distance import segment_distances
from .errors import SceneError
from .hulls import MAX_LEVEL, Bubbles, ProtectiveHulls, rotation_bound
from .kinematics import BatchKinematics, KinematicsBatch, MotionBound, support_matrix
from .obstacles import ObstacleSet
from .params import StripParams
from .robot import Robot
from .selfcollision import SelfCollision, SelfDistances

VALID, INVALID = "valid", "invalid"


def _frozen(a: np.ndarray) -> np.ndarray:
    a = np.array(a)  # a copy the strip will never touch again
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class StripState:
    """A snapshot of the strip after one update.

    Attributes:
        configurations: the strip q_1..q_n, shape (n, nq).
        path_parameter: where each configuration sits on the planned path, in [0, 1], shape (n,).
        connected: whether the hulls of configurations i and i+1 are connected, shape (n-1,).
        valid: True only when every consecutive pair is connected: the whole motion is certified.
        status: ``"valid"`` or ``"invalid"``.
        min_clearance: smallest distance between a spine capsule and an obstacle [m]
            (+inf without obstacles). Exact when below the influence distance d0; beyond it,
            a lower bound (farther pairs are not resolved, as no force acts there).
        joint_positions: joint frame origins (control points) [m], shape (n, J, 3).
        spine_a, spine_b: spine ends in the world [m], shape (n, S, 3).
        bubbles: the protective hulls' bubbles.
        insertions, removals: configurations inserted and removed by this update.
        held: True when the update's deformation could not be certified and the previous,
            still certified strip was kept instead.
        update_ms: wall time of the update [ms].
    """

    configurations: np.ndarray
    path_parameter: np.ndarray
    connected: np.ndarray
    valid: bool
    status: str
    min_clearance: float
    joint_positions: np.ndarray
    spine_a: np.ndarray
    spine_b: np.ndarray
    bubbles: Bubbles
    insertions: int
    removals: int
    held: bool
    update_ms: float

    @property
    def n_configs(self) -> int:
        return len(self.configurations)


def check_path(robot: Robot, path) -> np.ndarray:
    """The planned path as a float array (K, nq), checked: finite, K >= 2, inside the joint limits.

    Raises:
        SceneError: naming the first offending waypoint and joint.
    """
    path = np.asarray(path, dtype=float)
    if path.ndim != 2 or path.shape[0] < 2 or path.shape[1] != robot.nq:
        raise SceneError(f"path must have shape (K >= 2, {robot.nq}) for robot {robot.name!r}, got {path.shape}")
    if not np.all(np.isfinite(path)):
        raise SceneError("path must be finite")
    lo, hi = robot.lower, robot.upper
    outside = np.argwhere((path < lo - 1e-9) | (path > hi + 1e-9))
    if len(outside):
        k, j = outside[0]
        raise SceneError(
            f"path[{k}][{j}] ({robot.joint_names[j]}) = {path[k, j]:.4g} "
            f"is outside the joint limits [{lo[j]:.4g}, {hi[j]:.4g}]"
        )
    return path


#: Distance of a rotation witness from its joint's axis [m].
WITNESS_OFFSET = 0.1


def _rotation_witnesses(robot: Robot) -> tuple[np.ndarray, np.ndarray]:
    """Extra control points for revolute joints whose rotation moves no joint frame origin.

    The paper's control points are the joint frame origins. A joint whose rotation leaves every
    origin in place (a UR5's last wrist joint spins the tool about its own axis) would feel no
    internal force at all and drift freely; one point off its axis, on its own body, restores the
    contraction for it. Returns (joint (E,), local position (E, 3) [m]).
    """
    model = robot.model
    data = model.createData()
    q = robot.q_nominal
    J = np.asarray(pin.computeJointJacobians(model, data, q)).reshape(6, model.nv)  # 1-DOF: a vector
    joints, local = [], []
    for j in range(1, model.njoints):
        v = model.joints[j].idx_v
        moved = False
        for k in range(j + 1, model.njoints):
            if j in model.supports[k]:
                p = data.oMi[k].translation
                col = data.J[:3, v] + np.cross(data.J[3:, v], p)
                moved |= bool(np.linalg.norm(col) > 1e-6)
        axis_world = J[3:, v]
        if moved or np.linalg.norm(axis_world) < 1e-9:  # prismatic joints move their own origin
            continue
        axis = data.oMi[j].rotation.T @ axis_world
        perp = np.cross(axis, [1.0, 0.0, 0.0] if abs(axis[0]) < 0.9 else [0.0, 1.0, 0.0])
        joints.append(j)
        local.append(WITNESS_OFFSET * perp / np.linalg.norm(perp))
    return np.asarray(joints, dtype=int), np.asarray(local, dtype=float).reshape(-1, 3)


def _finite_world(world: ObstacleSet) -> bool:
    arrays = (world.centre, world.rot, world.radius, world.half, world.half_length)
    return all(bool(np.all(np.isfinite(a))) for a in arrays)


@dataclass
class _Certificate:
    """Hulls and connectivity of one strip against one world (internal)."""

    Q: np.ndarray
    u: np.ndarray
    kin: KinematicsBatch
    A: np.ndarray
    B: np.ndarray
    hulls: ProtectiveHulls
    connected: np.ndarray
    insertions: int
    self_distance: SelfDistances  # lower bounds of the self-collision pairs' distances

    @property
    def valid(self) -> bool:
        return bool(self.connected.all())


@dataclass
class _Evaluation:
    """Kinematics, Jacobians, inertia and spine distances of one strip in one world (internal)."""

    Q: np.ndarray
    world: ObstacleSet
    d0: float  # distances are exact below this clearance [m]; beyond, lower bounds
    kin: KinematicsBatch
    clearance: np.ndarray | None  # (n, S, M) capsule clearance [m]
    normal: np.ndarray | None  # (n, S, M, 3)
    point: np.ndarray | None  # (n, S, M, 3) closest points on the spines
    self_d: np.ndarray  # (n, P) capsule clearance of the self-collision pairs [m]
    self_pa: np.ndarray  # (n, P, 3) closest points on the first spine of each pair
    self_pb: np.ndarray  # (n, P, 3) ... and on the second

    @property
    def min_clearance(self) -> float:
        return float(self.clearance.min()) if self.clearance is not None and self.clearance.size else float("inf")


class ElasticStrip:
    """An elastic strip for a robot along a planned joint-space path.

    Args:
        robot: the robot (``load_robot``).
        path: joint-space waypoints of the planned, collision-free path, shape (K, nq), K >= 2.
        n_configs: number of configurations sampled on the path initially.
        params: gains and limits; by default ``StripParams(min_configs=n_configs)``.
    """

    def __init__(self, robot: Robot, path: np.ndarray, n_configs: int = 24, params: StripParams | None = None):
        path = check_path(robot, path)
        if n_configs < 2:
            raise SceneError(f"n_configs must be >= 2, got {n_configs}")
        self.robot = robot
        self.path = path
        self.params = params if params is not None else StripParams(min_configs=n_configs)
        self.n_initial = int(n_configs)
        seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
        cum = np.concatenate([[0.0], np.cumsum(seg)])
        self._knots = cum / cum[-1] if cum[-1] > 0 else np.linspace(0.0, 1.0, len(path))
        model = robot.model
        self._kin = BatchKinematics(robot, capacity=max(2 * n_configs, 16))
        self._plan_kin = BatchKinematics(robot, capacity=max(2 * n_configs, 16))
        self._support = support_matrix(model)
        sp = robot.spines
        self._spine_joint = sp.joint
        self._radius = sp.radius
        self._extra_joint, self._extra_local = _rotation_witnesses(robot)
        control_joint = np.concatenate([np.arange(1, model.njoints), self._extra_joint])
        self._control_row_joint = np.repeat(control_joint, 3)  # 3 axis rows per control point
        self._motion = MotionBound(robot, np.concatenate([sp.joint, sp.joint]), np.concatenate([sp.a, sp.b]))
        self._lower, self._upper = robot.lower, robot.upper
        self._self = SelfCollision(robot)
        plan = self.plan_at(np.linspace(0.0, 1.0, 64))
        A_plan, B_plan = self._spine_ends(self._plan_kin.compute(plan, jacobians=False))
        # Link-link repulsion acts on pairs whose capsules are apart along the whole plan, and
        # only once they come closer than they are there: the plan itself feels no force.
        plan_clear = self._self.capsule_distances(A_plan, B_plan)[0].min(axis=0) if self._self.count else np.zeros(0)
        self._repel = plan_clear > 0.0
        self._self_d0_cap = np.where(self._repel, plan_clear, 0.0)
        self._plan_cache: tuple[bytes, np.ndarray] | None = None
        self._eval: _Evaluation | None = None
        self.reset()

    # -- the planned path -------------------------------------------------------------------
    def plan_at(self, u: np.ndarray) -> np.ndarray:
        """Configurations of the planned path at parameters ``u`` in [0, 1], shape (len(u), nq)."""
        u = np.clip(np.asarray(u, dtype=float), 0.0, 1.0)
        return np.stack([np.interp(u, self._knots, self.path[:, k]) for k in range(self.path.shape[1])], axis=1)

    def _plan_spacing(self, u: np.ndarray) -> np.ndarray:
        """d_j^i of the unmodified trajectory for the current configurations (§2.5), (n-1, J)."""
        key = u.tobytes()
        if self._plan_cache is None or self._plan_cache[0] != key:
            kin = self._plan_kin.compute(self.plan_at(u), jacobians=False)
            self._plan_cache = (key, forces.plan_spacing(self._control_points(kin)))
        return self._plan_cache[1]

    def reset(self) -> None:
        """Back to the planned path, sampled with the initial number of configurations."""
        self._u = np.linspace(0.0, 1.0, self.n_initial)
        self._born = np.full(self.n_initial, -(10**9))  # update count at each configuration's insertion
        self._updates = 0
        self._Q = self.plan_at(self._u)
        self._eval = None

    def spine_ends(self) -> tuple[np.ndarray, np.ndarray]:
        """Spine ends of the current strip in the world [m], shape (n, S, 3) each."""
        return self._spine_ends(self._kin.compute(self._Q, jacobians=False))

    @property
    def configurations(self) -> np.ndarray:
        """The current strip, shape (n, nq) (a copy)."""
        return self._Q.copy()

    # -- batched geometry -------------------------------------------------------------------
    def _spine_ends(self, kin: KinematicsBatch) -> tuple[np.ndarray, np.ndarray]:
        """Spine ends in the world, shape (n, S, 3) each."""
        sp = self.robot.spines
        R = kin.joint_rot[:, sp.joint]  # (n, S, 3, 3)
        t = kin.joint_pos[:, sp.joint]
        A = np.einsum("nsij,sj->nsi", R, sp.a) + t
        B = np.einsum("nsij,sj->nsi", R, sp.b) + t
        return A, B

    def _control_points(self, kin: KinematicsBatch) -> np.ndarray:
        """Control points of §2.5: joint frame origins, plus witnesses of rotations that move
        no origin (see :func:`_rotation_witnesses`), shape (n, njoints - 1 + E, 3)."""
        extra = np.einsum("neij,ej->nei", kin.joint_rot[:, self._extra_joint], self._extra_local)
        return np.concatenate([kin.joint_pos[:, 1:], extra + kin.joint_pos[:, self._extra_joint]], axis=1)

    def _delta(self, Q: np.ndarray, A: np.ndarray, B: np.ndarray, i: np.ndarray, j: np.ndarray) -> np.ndarray:
        """Rotation bound of each spine for each pair (i, j), shape (P, S) [m]."""
        S = A.shape[1]
        L = self._motion.arc_length(Q[j] - Q[i])  # (P, 2S) path-length bounds of the spine ends
        chord_a = np.linalg.norm(A[j] - A[i], axis=-1)
        chord_b = np.linalg.norm(B[j] - B[i], axis=-1)
        return np.maximum(rotation_bound(L[:, :S], chord_a), rotation_bound(L[:, S:], chord_b))

    def _evaluate(self, Q: np.ndarray, world: ObstacleSet, p: StripParams) -> _Evaluation:
        kin = self._kin.compute(Q, jacobians=True, inertia=True)
        A, B = self._spine_ends(kin)
        self_d, self_pa, self_pb = self._self.capsule_distances(A, B)
        if world.count == 0:
            return _Evaluation(Q, world, p.d0, kin, None, None, None, self_d, self_pa, self_pb)
        n, S = A.shape[:2]
        # Forces need exact distances only inside d0; farther pairs get a cheap lower bound.
        cutoff = p.d0 + float(self._radius.max())
        seg = segment_distances(A.reshape(-1, 3), B.reshape(-1, 3), world, cutoff=cutoff)
        M = world.count
        clearance = seg.distance.reshape(n, S, M) - self._radius[None, :, None]
        return _Evaluation(
            Q,
            world,
            p.d0,
            kin,
            clearance,
            seg.normal.reshape(n, S, M, 3),
            seg.point.reshape(n, S, M, 3),
            self_d,
            self_pa,
            self_pb,
        )

    def _certify(self, Q: np.ndarray, u: np.ndarray, world: ObstacleSet, p: StripParams) -> _Certificate:
        """Hulls and connectivity of strip Q, inserting midpoints where hulls are disconnected."""
        inserted = 0
        for round_ in range(p.insert_rounds + 1):
            kin = self._kin.compute(Q, jacobians=False)
            A, B = self._spine_ends(kin)
            hulls = ProtectiveHulls(A, B, self._radius, world, MAX_LEVEL)
            i = np.arange(len(Q) - 1)
            connected, _ = hulls.connected(i, i + 1, self._delta(Q, A, B, i, i + 1))
            self_d = self._self.distances(Q, self._kin, A, B)
            connected &= self_d.connected(i, i + 1)
            room = p.max_configs - len(Q)
            if connected.all() or round_ == p.insert_rounds or room <= 0:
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
            # inserting it refines the certificate without changing the trajectory.
            Q = np.insert(Q, bad + 1, 0.5 * (Q[bad] + Q[bad + 1]), axis=0)
            u = np.insert(u, bad + 1, 0.5 * (u[bad] + u[bad + 1]))
            inserted += len(bad)
        self_d.freeze()  # the next kinematics call overwrites what refinement reads
        return _Certificate(Q, u, kin, A, B, hulls, connected, inserted, self_d)

    def _remove_redundant(self, cert: _Certificate, born: np.ndarray, p: StripParams) -> np.ndarray:
        """Drop configurations whose neighbours' hulls are connected (§2.6).

        Configurations inserted less than ``p.removal_delay`` updates ago stay, so that a pair
        at the edge of connectedness does not make the strip insert and remove every update.
        Returns the indices kept.
        """
        n = len(cert.Q)
        keep_all = np.arange(n)
        floor = max(p.min_configs, 2)
        if n <= floor:
            return keep_all
        mid = np.flatnonzero(born[1:-1] <= self._updates - p.removal_delay) + 1
        if len(mid) == 0:
            return keep_all
        ok, _ = cert.hulls.connected(
            mid - 1, mid + 1, self._delta(cert.Q, cert.A, cert.B, mid - 1, mid + 1), p.removal_margin
        )
        ok &= cert.self_distance.connected(mid - 1, mid + 1, p.removal_margin)
        chosen: list[int] = []
        for k in mid[ok]:  # a greedy non-adjacent set: each new pair (k-1, k+1) was certified
            if len(chosen) >= n - floor:
                break
            if not chosen or k - chosen[-1] >= 2:
                chosen.append(int(k))
        if not chosen:
            return keep_all
        keep = np.ones(n, dtype=bool)
        keep[chosen] = False
        idx = np.flatnonzero(keep)
        cert.Q, cert.u, cert.A, cert.B = cert.Q[idx], cert.u[idx], cert.A[idx], cert.B[idx]
        cert.self_distance = cert.self_distance.take(idx)
        # A new pair (k-1, k+1) was certified above; every other pair keeps its answer.
        adjacent = np.diff(idx) == 1
        cert.connected = np.where(adjacent, cert.connected[idx[:-1]], True)
        cert.hulls = cert.hulls.take(idx)
        return idx

    def _uncertified_state(self, world: ObstacleSet, t0: float) -> StripState:
        """The strip unchanged and reported invalid: a world with NaN or inf cannot certify it."""
        kin = self._kin.compute(self._Q, jacobians=False)
        A, B = self._spine_ends(kin)
        n = len(self._Q)
        self._eval = None
        empty = Bubbles(np.zeros((0, 3)), np.zeros(0), np.zeros(0, int), np.zeros(0, int))
        return StripState(
            configurations=_frozen(self._Q),
            path_parameter=_frozen(self._u),
            connected=_frozen(np.zeros(n - 1, dtype=bool)),
            valid=False,
            status=INVALID,
            min_clearance=float("nan"),
            joint_positions=_frozen(kin.joint_pos[:, 1:]),
            spine_a=_frozen(A),
            spine_b=_frozen(B),
            bubbles=empty,
            insertions=0,
            removals=0,
            held=True,
            update_ms=(time.perf_counter() - t0) * 1e3,
        )

    def certify(self, world: ObstacleSet) -> np.ndarray:
        """Connectedness of each consecutive pair of the current strip in ``world``, (n-1,) bool.

        Nothing is inserted or moved: this is the certificate of the strip as it stands.
        """
        p = self.params.replace(insert_rounds=0)
        return self._certify(self._Q, self._u, world, p).connected.copy()

    def _displacement(self, ev: _Evaluation, u: np.ndarray, p: StripParams) -> np.ndarray:
        """Joint displacement of every configuration under all forces (§2.5-2.6), (n, nq).

        Every force is a row: an application point, a unit direction, a magnitude and a
        stiffness; one batched product maps them all to torques (Eq. (3)) and stiffness.
        """
        Q, kin = ev.Q, ev.kin
        n = len(Q)
        # Internal contraction forces at the joint frame origins (§2.5), one row per axis.
        P = self._control_points(kin)
        F_int = forces.contraction_force(P, self._plan_spacing(u), p.k_c)
        Jc = P.shape[1]
        points = [np.repeat(P, 3, axis=1)]
        dirs = [np.broadcast_to(np.tile(np.eye(3), (Jc, 1)), (n, 3 * Jc, 3))]
        mags = [F_int.reshape(n, 3 * Jc)]
        stiff = [np.full((n, 3 * Jc), p.k_c)]
        joints = [self._control_row_joint]
        # External repulsive forces at each spine's closest point to each obstacle (§2.5).
        if ev.clearance is not None:
            M = ev.clearance.shape[2]
            near = ev.clearance < p.d0
            points.append(ev.point.reshape(n, -1, 3))
            dirs.append(ev.normal.reshape(n, -1, 3))
            mags.append(forces.repulsion_magnitude(ev.clearance, p.k_r, p.d0).reshape(n, -1))
            stiff.append(np.where(near, p.k_r, 0.0).reshape(n, -1))
            joints.append(np.repeat(self._spine_joint, M))
        # Link-link repulsion between the robot's own collision pairs, for the pairs whose
        # capsules are apart along the whole plan (the others touch by construction).
        if self._repel.any():
            rp = self._repel
            d_s = ev.self_d[:, rp]
            diff = ev.self_pa[:, rp] - ev.self_pb[:, rp]
            n_s = diff / np.maximum(np.linalg.norm(diff, axis=-1, keepdims=True), 1e-12)
            d0 = np.minimum(p.d0_self, self._self_d0_cap[rp])
            mag = np.where(d_s < d0, p.k_r * (d0 - d_s), 0.0)
            a, b = self._self.pairs[rp, 0], self._self.pairs[rp, 1]
            points += [ev.self_pa[:, rp], ev.self_pb[:, rp]]
            dirs += [n_s, -n_s]
            mags += [mag, mag]
            stiff += [np.where(d_s < d0, p.k_r, 0.0)] * 2
            joints += [self._spine_joint[a], self._spine_joint[b]]
        G = forces.row_jacobians(
            kin.J, np.concatenate(points, 1), np.concatenate(dirs, 1), np.concatenate(joints), self._support
        )
        f = np.concatenate(mags, 1)
        w = np.concatenate(stiff, 1)
        w[[0, -1]] = 0.0
        torque = np.einsum("nrk,nr->nk", G, f)
        torque += forces.joint_limit_torque(Q, self._lower, self._upper, p.k_limit, p.limit_margin)
        K = np.einsum("nrk,nr,nrl->nkl", G, w, G)
        K += forces.joint_limit_stiffness(Q, self._lower, self._upper, p.k_limit, p.limit_margin)
        dQ = forces.joint_displacement(kin.M, K, torque, p.step, p.max_step)
        dQ[0] = dQ[-1] = 0.0  # start and goal are held
        return dQ

    # -- one update -------------------------------------------------------------------------
    def step(self, world: ObstacleSet, params: StripParams | None = None) -> StripState:
        """One strip update against ``world``: forces, deformation, certification (§2.6).

        Start and goal are held. The deformed strip is adopted when its hulls are connected
        (after inserting configurations where needed); otherwise the previous strip is kept
        if it is still certified in this world, and if neither is, the deformed strip is
        adopted and reported ``invalid``. Never raises for a bad world: an uncertifiable strip
        is a status, not an exception.
        """
        t0 = time.perf_counter()
        p = params if params is not None else self.params
        Q, u = self._Q, self._u
        if not _finite_world(world):
            return self._uncertified_state(world, t0)
        ev = self._eval
        if ev is None or ev.Q is not Q or ev.d0 < p.d0 or not ev.world.same_as(world):
            ev = self._evaluate(Q, world, p)
        dQ = self._displacement(ev, u, p)
        Q_new = np.clip(Q + dQ, self._lower, self._upper)

        cert = self._certify(Q_new, u, world, p)
        held = False
        if not cert.valid:
            previous = self._certify(Q, u, world, p)
            if previous.valid:
                cert, held = previous, True
        # Removal is local (the merged pair is certified), so it runs on invalid strips too and
        # keeps the configurations inserted around a blocked spot from piling up.
        self._updates += 1
        born = np.where(
            np.isin(cert.u, self._u),
            self._born[np.searchsorted(self._u, cert.u).clip(0, len(self._u) - 1)],
            self._updates,
        )
        kept = self._remove_redundant(cert, born, p)
        removals = len(born) - len(kept)
        self._born = born[kept]

        self._Q, self._u = cert.Q, cert.u
        self._eval = self._evaluate(self._Q, world, p)
        bubbles = cert.hulls.bubbles()
        valid = cert.valid
        return StripState(
            configurations=_frozen(self._Q),
            path_parameter=_frozen(self._u),
            connected=_frozen(cert.connected),
            valid=valid,
            status=VALID if valid else INVALID,
            min_clearance=self._eval.min_clearance,
            joint_positions=_frozen(self._eval.kin.joint_pos[:, 1:]),
            spine_a=_frozen(cert.A),
            spine_b=_frozen(cert.B),
            bubbles=Bubbles(*(_frozen(x) for x in (bubbles.centre, bubbles.radius, bubbles.config, bubbles.spine))),
            insertions=cert.insertions,
            removals=removals,
            held=held,
            update_ms=(time.perf_counter() - t0) * 1e3,
        )
