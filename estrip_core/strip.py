"""The elastic strip (paper §2.4–2.6): a sequence of configurations deformed by forces and
kept certified by connected protective hulls.

Only the owner of an :class:`ElasticStrip` calls :meth:`ElasticStrip.step`; what it returns, a
frozen :class:`StripState` with read-only arrays, is the only thing that should cross a thread.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from . import forces
from . import planner as planning
from . import task as tasks
from .distance import segment_distances
from .errors import SceneError
from .hulls import MAX_LEVEL, Bubbles, ProtectiveHulls
from .kinematics import BatchKinematics, KinematicsBatch, MotionBound, support_matrix
from .obstacles import ObstacleSet
from .params import StripParams
from .robot import BASE_JOINT_NAMES, Robot
from .selfcollision import SelfCollision, SelfDistances
from .spines import world_ends
from .task import Task

VALID, INVALID, REPLANNING, TASK_SUSPENDED = "valid", "invalid", "replanning", "task_suspended"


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
        status: ``"valid"``; ``"task_suspended"`` (valid, but the task of some configuration
            is suspended or not met within ``task_tolerance`` / ``task_tolerance_rot``);
            ``"invalid"`` (not certified: the robot holds); ``"replanning"`` (not certified, the
            global planner is running).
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
        task_error: end_effector mode: the largest position error of the task frame against its
            planned pose over the strip [m]; base mode: the largest base position error [m];
            None in free mode.
        task_error_rot: the largest orientation error of the task frame (base: heading) [rad], or None.
        task_suspended: per configuration, whether its task is suspended (it yields to an
            obstacle on the task path, or the task is blocked), shape (n,).
        robot_q: the robot's configuration (the strip's first one), shape (nq,).
        replans: re-initialisations of the strip from a global plan so far.
        planner: ``"idle"``, ``"planning"``, ``"failed"`` (no plan within the budget; the robot
            holds) or ``"replanned"`` (this update re-initialised the strip).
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
    task_error: float | None = None
    task_error_rot: float | None = None
    task_suspended: np.ndarray = field(default_factory=lambda: _frozen(np.zeros(0, dtype=bool)))
    robot_q: np.ndarray | None = None
    replans: int = 0
    planner: str = "idle"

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


#: Fraction of an uncertifiable deformation step tried before the previous strip is kept.
BACKTRACK = 0.1

#: Largest task-frame error [m] of an inserted midpoint that is corrected onto the task.
MIDPOINT_CORRECTION = 0.01

#: Joint-space spacing of the configurations of a strip re-initialised from a global plan.
REPLAN_SPACING = 0.1

#: After a failed replanning attempt, the next starts after this many times ``replan_after``.
REPLAN_BACKOFF = 10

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
    return bool(np.isfinite(world.packed).all())  # every pose and dimension, in one array


@dataclass(frozen=True)
class _Reference:
    """The planned path at the strip's parameters (internal)."""

    spacing: np.ndarray  # (n-1, J) d_j^i of the unmodified trajectory [m]
    q: np.ndarray  # (n, nq) planned configurations
    frame_pos: np.ndarray  # (n, 3) planned task-frame positions [m]
    frame_rot: np.ndarray  # (n, 3, 3) planned task-frame rotations
    task_a: np.ndarray  # (n, T, 3) planned spine ends of the task bodies [m]
    task_b: np.ndarray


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
    # (u, task Jacobian (n, m, nv), task error (n, m)) against the plan at the parameters u:
    # the report of one update computes them, the forces of the next one reuse them.
    task_terms: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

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

    def __init__(
        self,
        robot: Robot,
        path: np.ndarray,
        n_configs: int = 24,
        params: StripParams | None = None,
        task: Task | str | None = None,
    ):
        path = check_path(robot, path)
        if n_configs < 2:
            raise SceneError(f"n_configs must be >= 2, got {n_configs}")
        self.robot = robot
        self.params = params if params is not None else StripParams(min_configs=n_configs)
        self.task = task if isinstance(task, Task) else Task.build(robot, task or "free")
        self.n_initial = int(n_configs)
        model = robot.model
        self._kin = BatchKinematics(robot, capacity=max(2 * n_configs, 16))
        self._plan_kin = BatchKinematics(robot, capacity=max(2 * n_configs, 16))
        self._aux_kin = BatchKinematics(robot, capacity=16)  # midpoints moved onto the task
        self._support = support_matrix(model)
        sp = robot.spines
        self._spine_joint = sp.joint
        self._radius = sp.radius
        self._extra_joint, self._extra_local = _rotation_witnesses(robot)
        control_joint = np.concatenate([np.arange(1, model.njoints), self._extra_joint])
        self._control_joint = control_joint  # the joint each control point is attached to
        self._motion = MotionBound(robot, np.concatenate([sp.joint, sp.joint]), np.concatenate([sp.a, sp.b]))
        self._lower, self._upper = robot.lower, robot.upper
        self._self = SelfCollision(robot)
        # Spines rigidly attached to the task frame (or the base body): the null space cannot
        # move them, so an obstacle near their planned pose suspends the task.
        self._task_spines = (
            np.flatnonzero(sp.joint == self.task.joint) if self.task.mode != "free" else np.zeros(0, int)
        )
        self._arm = np.ones(robot.nq, dtype=bool)  # joints a posture vector applies to
        for b in BASE_JOINT_NAMES:
            if model.existJointName(b):
                self._arm[model.joints[model.getJointId(b)].idx_q] = False
        if self.task.mode == "base":
            S = np.zeros((self.task.dim, model.nv))
            S[np.arange(self.task.dim), self.task.base_dofs] = 1.0
            self._base_S = S
        self._original_path = path
        self._set_path(path)
        self.reset()

    def _set_path(self, path: np.ndarray) -> None:
        """Adopt ``path`` (K, nq) as the planned path: knots, link-link repulsion thresholds."""
        self.path = path
        seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
        cum = np.concatenate([[0.0], np.cumsum(seg)])
        self._knots = cum / cum[-1] if cum[-1] > 0 else np.linspace(0.0, 1.0, len(path))
        plan = self.plan_at(np.linspace(0.0, 1.0, 64))
        A_plan, B_plan = self._spine_ends(self._plan_kin.compute(plan, jacobians=False))
        # Link-link repulsion acts on pairs whose capsules are apart along the whole plan, and
        # only once they come closer than they are there: the plan itself feels no force.
        plan_clear = self._self.capsule_distances(A_plan, B_plan)[0].min(axis=0) if self._self.count else np.zeros(0)
        self._repel = plan_clear > 0.0
        self._self_d0_cap = np.where(self._repel, plan_clear, 0.0)
        self._plan_cache = None
        self._eval = None

    # -- the planned path -------------------------------------------------------------------
    def plan_at(self, u: np.ndarray) -> np.ndarray:
        """Configurations of the planned path at parameters ``u`` in [0, 1], shape (len(u), nq)."""
        u = np.clip(np.asarray(u, dtype=float), 0.0, 1.0)
        return np.stack([np.interp(u, self._knots, self.path[:, k]) for k in range(self.path.shape[1])], axis=1)

    def _reference(self, u: np.ndarray) -> _Reference:
        """The planned path at the strip's parameters ``u``: spacing, posture and task poses."""
        key = u.tobytes()
        if self._plan_cache is None or self._plan_cache[0] != key:
            self._plan_cache = (key, self._compute_reference(u, self._plan_kin))
        return self._plan_cache[1]

    def _compute_reference(self, u: np.ndarray, batch: BatchKinematics) -> _Reference:
        q = self.plan_at(u)
        kin = batch.compute(q, jacobians=False)
        pos, rot = tasks.frame_poses(kin.joint_pos, kin.joint_rot, self.task)
        A, B = self._spine_ends(kin)
        ts = self._task_spines
        spacing = forces.plan_spacing(self._control_points(kin))
        return _Reference(spacing, q, pos, rot, A[:, ts], B[:, ts])

    def _plan_spacing(self, u: np.ndarray) -> np.ndarray:
        """d_j^i of the unmodified trajectory for the current configurations (§2.5), (n-1, J)."""
        return self._reference(u).spacing

    def reset(self) -> None:
        """Back to the planned path, sampled with the initial number of configurations."""
        if self.path is not self._original_path:
            self._set_path(self._original_path)
        self._init_strip(self.n_initial)
        self.replans = 0  # strips re-initialised from a global plan
        self.replan_failures = 0  # planning attempts that found nothing within their budget
        self.last_plan: planning.RRTConnect | None = None  # the last finished planner
        self.plan_log: list[dict] = []  # one summary per finished planning attempt (timings)
        self._planner: planning.RRTConnect | None = None
        self._planner_status = "idle"
        self._planner_requested = False  # started by replan(), not by the fallback
        self._invalid_updates = 0

    def _init_strip(self, n: int) -> None:
        self._u = np.linspace(0.0, 1.0, n)
        self._born = np.full(n, -(10**9))  # update count at each configuration's insertion
        self._updates = 0
        self._Q = self.plan_at(self._u)
        self._eval = None
        self._valid = False  # whether the current strip was certified by the last update
        self._task_u = self._u.copy()  # where the servo weights below were last set
        self._task_w = np.ones(n)  # task servo weight per configuration, in [0, 1]
        self._task_off = np.zeros(n, dtype=bool)  # suspended (hysteresis state)

    # -- execution ---------------------------------------------------------------------------
    @property
    def robot_q(self) -> np.ndarray:
        """The robot's configuration: the strip's first one, shape (nq,) (a copy)."""
        return self._Q[0].copy()

    @property
    def at_goal(self) -> bool:
        """True when the robot has reached the end of the strip."""
        return len(self._Q) <= 2 and bool(np.allclose(self._Q[0], self._Q[-1], atol=1e-12))

    def advance(self, distance: float) -> np.ndarray:
        """Move the robot along the strip by up to ``distance`` of joint-space path length.

        The robot moves only when the last :meth:`step` certified the strip in the current world
        (it holds otherwise; each certificate allows one call), along the strip's straight
        segments, and never past the next configuration in one call: every motion it makes lies
        inside one certified segment. Configurations it has passed are dropped; the first
        configuration is then the robot's. It stops at the goal.

        Args:
            distance: path length to travel, the Euclidean norm over q [m and rad together].

        Returns:
            The robot's configuration afterwards, shape (nq,).
        """
        if not self._valid or distance <= 0 or len(self._Q) < 2:
            return self.robot_q
        self._valid = False  # the next move needs the next certificate
        Q, u = self._Q, self._u
        seg = np.linalg.norm(Q[1] - Q[0])
        if seg <= distance:  # reach the next configuration and drop the one left behind
            keep = np.arange(1, len(Q))
            if len(keep) < 2:  # the goal: the strip is [goal, goal]
                keep = np.array([1, 1])
            self._drop(keep)
        else:
            s = distance / seg
            self._Q = Q.copy()
            self._u = u.copy()
            self._Q[0] = Q[0] + s * (Q[1] - Q[0])
            self._u[0] = u[0] + s * (u[1] - u[0])
            self._eval = None
        return self.robot_q

    def _drop(self, keep: np.ndarray) -> None:
        """Keep only the configurations ``keep`` (increasing indices)."""
        self._Q, self._u, self._born = self._Q[keep], self._u[keep], self._born[keep]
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
        return world_ends(self.robot.spines, kin.joint_pos, kin.joint_rot)

    def _control_points(self, kin: KinematicsBatch) -> np.ndarray:
        """Control points of §2.5: joint frame origins, plus witnesses of rotations that move
        no origin (see :func:`_rotation_witnesses`), shape (n, njoints - 1 + E, 3)."""
        extra = (kin.joint_rot[:, self._extra_joint] @ self._extra_local[..., None])[..., 0]
        return np.concatenate([kin.joint_pos[:, 1:], extra + kin.joint_pos[:, self._extra_joint]], axis=1)

    def _delta(self, Q: np.ndarray, A: np.ndarray, B: np.ndarray, i: np.ndarray, j: np.ndarray) -> np.ndarray:
        """Rotation bound of each spine for each pair (i, j), shape (P, S) [m]."""
        S = A.shape[1]
        dev = self._motion.chord_deviation(Q, np.concatenate([A, B], axis=1), i, j)  # (P, 2S): both ends
        return np.maximum(dev[:, :S], dev[:, S:])

    def _evaluate(
        self,
        Q: np.ndarray,
        world: ObstacleSet,
        p: StripParams,
        kin: KinematicsBatch | None = None,
        reuse: _Evaluation | None = None,
        self_terms: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
    ) -> _Evaluation:
        """Kinematics, inertia, obstacle and self distances of strip Q in ``world``.

        ``kin``: Q's kinematics with Jacobians, already computed (by the certificate); ``reuse``:
        an evaluation of the same Q in another world, whose Q-only terms are kept. Either saves
        a kinematics pass per update. ``self_terms``: Q's capsule self-distances, likewise.
        """
        if reuse is not None:
            kin = reuse.kin
        elif kin is None or kin.J is None:
            kin = self._kin.compute(Q, jacobians=True, inertia=True)
        elif kin.M is None:
            kin = KinematicsBatch(kin.joint_pos, kin.joint_rot, kin.J, self._kin.inertia(Q))
        A, B = self._spine_ends(kin)
        if reuse is not None:
            self_d, self_pa, self_pb = reuse.self_d, reuse.self_pa, reuse.self_pb
        elif self_terms is not None:
            self_d, self_pa, self_pb = self_terms
        else:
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
            kin = self._kin.compute(Q, jacobians=True)  # Jacobians too: the evaluation reuses them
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
            # inserting it refines the certificate without changing the trajectory. With a task,
            # it is moved onto the task (one servo step); the next round certifies it afresh.
            u_mid = 0.5 * (u[bad] + u[bad + 1])
            mid = self._onto_task(0.5 * (Q[bad] + Q[bad + 1]), u_mid)
            Q = np.insert(Q, bad + 1, mid, axis=0)
            u = np.insert(u, bad + 1, u_mid)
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
        cert.kin = cert.kin.take(idx)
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
            task_suspended=_frozen(np.zeros(n, dtype=bool)),
            robot_q=_frozen(self._Q[0]),
            replans=self.replans,
            planner=self._planner_status,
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
        stiffness; compiled loops map them all to torques (Eq. (3)) and stiffness.
        """
        Q, kin = ev.Q, ev.kin
        n = len(Q)
        nv = kin.J.shape[2]
        torque, K = np.zeros((n, nv)), np.zeros((n, nv, nv))
        J, support = kin.J, self._support
        # Internal contraction forces at the joint frame origins (§2.5).
        P = self._control_points(kin)
        F_int = forces.contraction_force(P, self._plan_spacing(u), p.k_c)
        forces.add_contraction(torque, K, J, support, P, self._control_joint, F_int, p.k_c)
        # External repulsive forces at each spine's closest point to each obstacle (§2.5).
        if ev.clearance is not None:
            rows = (ev.point.reshape(n, -1, 3), ev.normal.reshape(n, -1, 3), ev.clearance.reshape(n, -1))
            joints = np.repeat(self._spine_joint, ev.clearance.shape[2])
            forces.add_repulsion(torque, K, J, support, *rows, joints, p.k_r, p.d0)
        # Link-link repulsion between the robot's own collision pairs, for the pairs whose
        # capsules are apart along the whole plan (the others touch by construction).
        if self._self.count:
            d0 = np.where(self._repel, np.minimum(p.d0_self, self._self_d0_cap), -np.inf)
            a, b = self._spine_joint[self._self.pairs[:, 0]], self._spine_joint[self._self.pairs[:, 1]]
            forces.add_self_repulsion(torque, K, J, support, ev.self_pa, ev.self_pb, ev.self_d, a, b, p.k_r, d0)
        torque += forces.joint_limit_torque(Q, self._lower, self._upper, p.k_limit, p.limit_margin)
        K += forces.joint_limit_stiffness(Q, self._lower, self._upper, p.k_limit, p.limit_margin)
        ref = self._reference(u)
        if p.k_posture > 0:  # the posture potential of §2.7, V = k/2 |q_des - q|^2
            torque += forces.posture_torque(Q, self._desired_posture(ref), p.k_posture)
            K += p.k_posture * np.eye(Q.shape[1])[None]
        dQ = forces.joint_displacement(kin.M, K, torque, p.step, p.max_step)
        if self.task.mode != "free":
            dQ = self._task_consistent(ev, u, ref, dQ, p)
        dQ[0] = dQ[-1] = 0.0  # start and goal are held
        return dQ

    def _onto_task(self, Q: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Configurations ``Q`` (k, nq) moved onto their planned task by one servo step (§3).

        Only the chord error of a midpoint between task-consistent neighbours is corrected
        (position error below ``MIDPOINT_CORRECTION``), weighted by the servo weight there:
        not at all where the task is suspended or still returning.
        """
        if self.task.mode == "free" or len(Q) == 0:
            return Q
        w = np.interp(u, self._task_u, self._task_w)
        if not w.any():
            return Q
        kin = self._aux_kin.compute(Q, jacobians=True, inertia=True)
        ref = self._compute_reference(u, self._aux_kin)
        Jt, e = self._task_jacobian_error(kin, Q, ref)
        w = np.where(np.linalg.norm(e[:, :3], axis=1) < MIDPOINT_CORRECTION, w, 0.0)
        Jbar, _ = tasks.dynamically_consistent_inverse(Jt, kin.M)
        return np.clip(Q + w[:, None] * np.einsum("nkm,nm->nk", Jbar, e), self._lower, self._upper)

    def _desired_posture(self, ref: _Reference) -> np.ndarray:
        """The posture of §2.7 for each configuration, (n, nq): the planned configuration, with
        the arm joints replaced by the task's posture when it gives one."""
        if self.task.posture is None:
            return ref.q
        q = ref.q.copy()
        q[:, self._arm] = self.task.posture[self._arm]
        return q

    def _task_terms(self, ev: _Evaluation, u: np.ndarray, ref: _Reference) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`_task_jacobian_error` of the evaluated strip, computed once per (evaluation, u)."""
        if ev.task_terms is None or ev.task_terms[0] is not u:
            ev.task_terms = (u, *self._task_jacobian_error(ev.kin, ev.Q, ref))
        return ev.task_terms[1], ev.task_terms[2]

    def _task_jacobian_error(self, kin: KinematicsBatch, Q: np.ndarray, ref: _Reference):
        """Task Jacobian (n, m, nv) and task error (n, m) against the planned task (§3)."""
        if self.task.mode == "base":
            d = self.task.base_dofs
            return np.broadcast_to(self._base_S, (len(Q), *self._base_S.shape)), ref.q[:, d] - Q[:, d]
        pos, rot = tasks.frame_poses(kin.joint_pos, kin.joint_rot, self.task)
        Jt = tasks.frame_jacobian(kin.J, self._support, self.task.joint, pos)
        return Jt, tasks.pose_error(pos, rot, ref.frame_pos, ref.frame_rot)

    def _task_consistent(
        self, ev: _Evaluation, u: np.ndarray, ref: _Reference, dQ: np.ndarray, p: StripParams
    ) -> np.ndarray:
        """Map the displacement into the task's null space and add the task servo (Eqs. (6)-(7)).

        ``dq = N dq_0 + Jbar k_task e`` with ``N = I - Jbar J`` and the dynamically consistent
        ``Jbar``; e is the error to the planned task pose. Where the task is suspended the
        configuration moves freely (``dq_0``); on resumption the servo's weight ramps back up.
        """
        Jt, e = self._task_terms(ev, u, ref)
        Jbar, _ = tasks.dynamically_consistent_inverse(Jt, ev.kin.M)
        N = tasks.null_space_projector(Jt, Jbar)
        actual = None if ev.clearance is None else ev.clearance.min(axis=(1, 2))
        w = self._update_suspension(u, ref, ev.world, p, actual)
        dq_task = np.einsum("nkl,nl->nk", N, dQ) + np.einsum("nkm,nm->nk", Jbar, p.k_task * e)
        dq = w[:, None] * dq_task + (1.0 - w[:, None]) * dQ
        peak = np.abs(dq).max(axis=-1, keepdims=True)
        return dq * np.minimum(1.0, p.max_step / np.maximum(peak, 1e-300))

    def _update_suspension(
        self, u: np.ndarray, ref: _Reference, world: ObstacleSet, p: StripParams, actual: np.ndarray | None
    ) -> np.ndarray:
        """Suspension with hysteresis and the servo weights of the configurations at ``u``, (n,).

        Criterion: the bodies rigidly attached to the task frame (the tool's link; the base body
        in base mode) take the same pose in every task-consistent configuration, so null-space
        motion cannot move them. When, at their *planned* pose, they come closer than
        ``task_suspend`` to an obstacle, the task is infeasible there: it is suspended and the
        configuration avoids freely. It resumes once that planned clearance exceeds
        ``task_resume`` (hysteresis), the servo weight ramping up by ``task_ramp`` per update.
        The same holds when the null-space motion cannot keep the other bodies clear: a
        configuration whose clearance ``actual`` (n,) [m] falls below ``task_yield`` suspends its
        task until its clearance exceeds ``task_resume``.
        """
        was_off = np.interp(u, self._task_u, self._task_off.astype(float)) > 0.5
        w = np.interp(u, self._task_u, self._task_w)
        clear = self._planned_task_clearance(ref, world, p)
        off = (clear < p.task_suspend) | (was_off & (clear < p.task_resume))
        if actual is not None:  # the null space did not keep the other bodies clear
            off |= (actual < p.task_yield) | (was_off & (actual < p.task_resume))
        w = np.where(off, 0.0, np.minimum(1.0, w + p.task_ramp))
        self._task_u, self._task_w, self._task_off = u.copy(), w, off
        return w

    def _planned_task_clearance(self, ref: _Reference, world: ObstacleSet, p: StripParams) -> np.ndarray:
        """Clearance of the task bodies at their planned pose, (n,) [m] (+inf beyond ``task_resume``)."""
        n = len(ref.q)
        ts = self._task_spines
        if world.count == 0 or len(ts) == 0:
            return np.full(n, np.inf)
        cutoff = p.task_resume + float(self._radius[ts].max())
        seg = segment_distances(ref.task_a.reshape(-1, 3), ref.task_b.reshape(-1, 3), world, cutoff=cutoff)
        clear = seg.distance.reshape(n, len(ts), world.count) - self._radius[ts][None, :, None]
        return clear.min(axis=(1, 2))

    def _task_report(self, ev: _Evaluation, u: np.ndarray, p: StripParams):
        """(position error [m], orientation error [rad], suspended (n,)) of the strip ``ev``."""
        n = len(ev.Q)
        if self.task.mode == "free":
            return None, None, np.zeros(n, dtype=bool)
        ref = self._reference(u)
        _, e = self._task_terms(ev, u, ref)
        if self.task.mode == "base":
            e_pos = np.linalg.norm(e[:, :2], axis=1)
            e_rot = np.abs(e[:, 2])
        else:
            e_pos = np.linalg.norm(e[:, :3], axis=1)
            e_rot = np.linalg.norm(e[:, 3:], axis=1)
        off = np.interp(u, self._task_u, self._task_off.astype(float)) > 0.5
        blocked = (e_pos > p.task_tolerance) | (e_rot > p.task_tolerance_rot)
        return float(e_pos.max()), float(e_rot.max()), off | blocked

    # -- replanning (paper §1) ---------------------------------------------------------------
    def _advance_planner(self, p: StripParams) -> None:
        """Give the running planner its time slice; adopt its path when it has one."""
        if self._planner is None:
            if self._planner_status == "replanned":
                self._planner_status = "idle"
            return
        status = self._planner.advance(p.replan_slice)
        if status != planning.PLANNING:
            self.plan_log.append(self._planner.summary())
            self._planner_requested = False
        if status == planning.FOUND:
            self.last_plan = self._planner
            self._adopt_plan(self._planner.path, p)
            self.replans += 1
            self._planner, self._planner_status = None, "replanned"
        elif status == planning.FAILED:
            self.last_plan = self._planner
            self.replan_failures += 1
            self._planner, self._planner_status = None, "failed"
            self._invalid_updates = -REPLAN_BACKOFF * max(p.replan_after, 1)  # retry later

    def _watch_validity(self, valid: bool, world: ObstacleSet, p: StripParams) -> None:
        """Start the planner after ``replan_after`` uncertified updates; cancel it on recovery
        (unless the user asked for it with :meth:`replan`)."""
        if valid:
            self._invalid_updates = 0
            if not self._planner_requested and (self._planner is not None or self._planner_status == "failed"):
                self._planner, self._planner_status = None, "idle"
            return
        self._invalid_updates += 1
        if p.replan_after > 0 and self._planner is None and self._invalid_updates >= p.replan_after:
            self._start_planner(world, p)

    def _start_planner(self, world: ObstacleSet, p: StripParams, requested: bool = False) -> None:
        self._planner = planning.RRTConnect(
            self.robot,
            world,
            self._Q[0],
            self._Q[-1],
            margin=p.replan_margin,
            budget=p.replan_budget,
            seed=self.replans + self.replan_failures,
            self_collision=self._self,
        )
        self._planner_status = "planning"
        self._planner_requested = requested

    def replan(self, world: ObstacleSet, params: StripParams | None = None) -> bool:
        """Start the global planner now, from the robot's configuration to the goal around ``world``.

        For a user's "replan": the strip keeps updating while the planner works in slices inside
        :meth:`step`, and is re-initialised from its path when one is found (``replans`` counts
        it). Unlike the automatic fallback, a requested plan is not cancelled when the strip is
        certified meanwhile. Returns False (and changes nothing) when a planner is already running.
        """
        if self._planner is not None:
            return False
        self._start_planner(world, params if params is not None else self.params, requested=True)
        return True

    def _adopt_plan(self, path: np.ndarray, p: StripParams) -> None:
        """Re-initialise the strip from a global plan (K, nq), sampled finely enough to certify."""
        length = float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())
        n = int(np.clip(np.ceil(length / REPLAN_SPACING), self.n_initial, max(self.n_initial, p.max_configs // 2)))
        self._set_path(np.asarray(path, dtype=float))
        self._init_strip(n)

    # -- one update -------------------------------------------------------------------------
    def step(self, world: ObstacleSet, params: StripParams | None = None) -> StripState:
        """One strip update against ``world``: forces, deformation, certification (§2.6).

        Start and goal are held. The deformed strip is adopted when its hulls are connected
        (after inserting configurations where needed); otherwise a tenth of the step is tried,
        then the previous strip is kept if it is still certified in this world, and if none is,
        the deformed strip is adopted and reported ``invalid``. After ``replan_after``
        uncertified updates the global planner starts and gets ``replan_slice`` of time in each
        later update until its path re-initialises the strip. Never raises for a bad world: an
        uncertifiable strip is a status, not an exception.
        """
        t0 = time.perf_counter()
        p = params if params is not None else self.params
        Q, u = self._Q, self._u
        if not _finite_world(world):
            self._valid = False
            return self._uncertified_state(world, t0)
        self._advance_planner(p)
        Q, u = self._Q, self._u
        # The forces come from the evaluation that ended the previous update: in a world that
        # moved since, they are one update old (a millisecond), which changes nothing that
        # matters, while the certificate below is always computed in the current world.
        ev = self._eval
        if ev is None or ev.Q is not Q:
            ev = self._evaluate(Q, world, p)
        elif ev.d0 < p.d0 or ev.world.count != world.count or ev.world.names != world.names:
            ev = self._evaluate(Q, world, p, reuse=ev)  # new gains or obstacles: forces afresh
        dQ = self._displacement(ev, u, p)
        Q_new = np.clip(Q + dQ, self._lower, self._upper)

        cert = self._certify(Q_new, u, world, p)
        held = False
        if not cert.valid:  # a shorter step of the same deformation may still be certified
            shorter = self._certify(np.clip(Q + BACKTRACK * dQ, self._lower, self._upper), u, world, p)
            if shorter.valid:
                cert = shorter
        if not cert.valid:
            previous = self._certify(Q, u, world, p)
            if previous.valid:
                cert, held = previous, True
        # Removal is local (the merged pair is certified), so it runs on invalid strips too and
        # keeps the configurations inserted around a blocked spot from piling up.
        self._updates += 1
        old = np.searchsorted(self._u, cert.u).clip(0, len(self._u) - 1)  # both increasing
        born = np.where(self._u[old] == cert.u, self._born[old], self._updates)
        kept = self._remove_redundant(cert, born, p)
        removals = len(born) - len(kept)
        self._born = born[kept]

        self._Q, self._u = cert.Q, cert.u
        self._eval = self._evaluate(self._Q, world, p, kin=cert.kin, self_terms=cert.self_distance.capsule)
        bubbles = cert.hulls.bubbles()
        valid = cert.valid
        self._valid = valid
        self._watch_validity(valid, world, p)
        task_error, task_error_rot, suspended = self._task_report(self._eval, self._u, p)
        status = VALID if valid else (REPLANNING if self._planner is not None else INVALID)
        if valid and suspended.any():
            status = TASK_SUSPENDED
        return StripState(
            configurations=_frozen(self._Q),
            path_parameter=_frozen(self._u),
            connected=_frozen(cert.connected),
            valid=valid,
            status=status,
            min_clearance=self._eval.min_clearance,
            joint_positions=_frozen(self._eval.kin.joint_pos[:, 1:]),
            spine_a=_frozen(cert.A),
            spine_b=_frozen(cert.B),
            bubbles=Bubbles(*(_frozen(x) for x in (bubbles.centre, bubbles.radius, bubbles.config, bubbles.spine))),
            insertions=cert.insertions,
            removals=removals,
            held=held,
            update_ms=(time.perf_counter() - t0) * 1e3,
            task_error=task_error,
            task_error_rot=task_error_rot,
            task_suspended=_frozen(suspended),
            robot_q=_frozen(self._Q[0]),
            replans=self.replans,
            planner=self._planner_status,
        )
