"""Task-consistent modification (paper §3, Eqs. (4)-(7)): task frames, their Jacobians, the
dynamically consistent generalised inverse and the null-space projector.

Everything is batched over the strip's n configurations. Shapes: ``J`` task Jacobians
(n, m, nv) with m = 6 for an end-effector task (linear rows first, in LOCAL_WORLD_ALIGNED:
the velocity of the frame origin and the angular velocity, both in world axes) or m = 3 for the
base task; ``A`` joint-space inertia (n, nv, nv) from ``crba``.

Eq. (6) splits torques into ``J^T F`` and ``(I - J^T Jbar^T) Gamma_0``. The strip works with
displacements, ``dq = A^-1 Gamma``; with ``N = I - Jbar J`` one has ``N A^-1 = A^-1 (I - J^T
Jbar^T)``, so projecting the displacement with N is exactly Eq. (6)'s null-space torque mapped
through the dynamic model, and ``J N = 0``: the task frame does not move to first order.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any, Literal, get_args

import numpy as np
import pinocchio as pin

from .distance import nearest_clearance
from .errors import SceneError, shown
from .jit import jit
from .kinematics import BatchKinematics, KinematicsBatch, support_matrix
from .nullspace import blend_and_press, frame_terms, hold_and_cap, null_space_step
from .obstacles import ObstacleSet
from .params import StripParams
from .plan import PlannedPath, monotone, nearest_parameters
from .robot import BASE_JOINT_NAMES, Robot
from .spines import Spines, world_ends

#: What a task keeps: nothing (``free``, Eq. (3)), the task frame's planned pose
#: (``end_effector``, Eqs. (6)-(7)) or the planned base motion (``base``).
TaskMode = Literal["free", "end_effector", "base"]
TASK_MODES: tuple[str, ...] = get_args(TaskMode)

#: Relative damping of the task-space inertia inverse: eigenvalues of ``J A^-1 J^T`` below
#: ``DAMPING * largest`` are damped (a singular direction gets a bounded, not infinite, gain).
DAMPING = 1e-8


@dataclass(frozen=True)
class TaskSpec:
    """The task as a scene file states it (DESIGN ``task``), before it meets a robot.

    Attributes:
        mode: one of :data:`TASK_MODES`.
        frame: the task frame's name (end_effector mode; None: the robot's tool frame).
        posture: the desired posture of §2.7: ``"plan"`` (the planned configuration), ``"nominal"``
            (the robot's comfortable posture) or nq joint values [rad or m].
    """

    mode: TaskMode = "free"
    frame: str | None = None
    posture: str | tuple[float, ...] = "plan"

    def __post_init__(self) -> None:
        if self.mode not in TASK_MODES:
            raise SceneError(f"task.mode must be one of {', '.join(TASK_MODES)}, got {shown(self.mode)}")
        if self.frame is not None and not isinstance(self.frame, str):
            raise SceneError(f"task.frame must be a string, got {type(self.frame).__name__}")
        if isinstance(self.posture, str):
            if self.posture not in ("plan", "nominal"):
                raise SceneError(f"task.posture must be 'plan', 'nominal' or joint values, got {shown(self.posture)}")
        else:
            object.__setattr__(self, "posture", tuple(float(x) for x in self.posture))

    def build(self, robot: Robot) -> Task:
        """The task for ``robot``. Raises SceneError naming ``task.frame``/``task.posture``/``task.mode``."""
        posture = None if self.posture == "plan" else self.posture
        return Task.build(robot, self.mode, self.frame, posture)

    def to_dict(self) -> dict[str, Any]:
        """The scene-file form: ``mode``, and ``frame`` and ``posture`` where they are not the defaults."""
        d: dict[str, Any] = {"mode": self.mode}
        if self.frame is not None:
            d["frame"] = self.frame
        if self.posture != "plan":
            d["posture"] = self.posture if isinstance(self.posture, str) else list(self.posture)
        return d


@dataclass(frozen=True)
class Task:
    """What the strip must keep while it deforms: a :class:`TaskSpec` resolved for one robot.

    Attributes:
        mode: ``"free"``, ``"end_effector"`` or ``"base"``.
        frame: the task frame's name (end_effector mode), else None.
        joint: the joint the task frame (or the base body) is attached to; 0 in free mode.
        local_rot, local_pos: the frame's placement in that joint's frame, (3, 3) and (3,) [m].
        base_dofs: velocity indices of the planned base motion (base mode), shape (m,).
        posture: desired posture of the joints that are not base joints, shape (nq,), or None
            for the planned configuration (the default, §2.7).
    """

    mode: str = "free"
    frame: str | None = None
    joint: int = 0
    local_rot: np.ndarray = field(default_factory=lambda: np.eye(3))
    local_pos: np.ndarray = field(default_factory=lambda: np.zeros(3))
    base_dofs: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    posture: np.ndarray | None = None

    @property
    def dim(self) -> int:
        """Task dimension m: 6 (pose), len(base_dofs) (base), 0 (free)."""
        return {"free": 0, "end_effector": 6, "base": len(self.base_dofs)}[self.mode]

    @staticmethod
    def build(robot: Robot, mode: str = "free", frame: str | None = None, posture=None) -> Task:
        """The task for ``robot``; raises SceneError naming ``task.mode``/``task.frame``/``task.posture``."""
        if mode not in TASK_MODES:
            raise SceneError(f"task.mode must be one of {', '.join(TASK_MODES)}, got {shown(mode)}")
        model = robot.model
        post = None
        if posture is not None:
            if isinstance(posture, str):
                if posture != "nominal":
                    raise SceneError(
                        f"task.posture must be 'plan', 'nominal' or {robot.nq} joint values, got {shown(posture)}"
                    )
                post = robot.q_nominal.copy()
            else:
                post = np.asarray(posture, dtype=float)
                if post.shape != (robot.nq,):
                    raise SceneError(f"task.posture must have {robot.nq} joint values, got shape {post.shape}")
                if not np.all(np.isfinite(post)):
                    raise SceneError("task.posture must be finite")
                if np.any(post < robot.lower - 1e-9) or np.any(post > robot.upper + 1e-9):
                    raise SceneError("task.posture must lie inside the joint limits")
        if mode == "free":
            if frame is not None:
                raise SceneError("task.frame is only meaningful with task.mode 'end_effector'")
            return Task(posture=post)
        if mode == "end_effector":
            name = robot.tool_frame if frame is None else frame
            if not isinstance(name, str) or not model.existFrame(name):
                raise SceneError(f"task.frame {shown(name)} is not a frame of robot {robot.name!r}")
            f = model.frames[model.getFrameId(name)]
            return Task(
                mode=mode,
                frame=name,
                joint=int(f.parentJoint),
                local_rot=np.array(f.placement.rotation),
                local_pos=np.array(f.placement.translation),
                posture=post,
            )
        if frame is not None:
            raise SceneError("task.frame is only meaningful with task.mode 'end_effector'")
        names = [model.names[j] for j in range(1, model.njoints)]
        if not all(b in names for b in BASE_JOINT_NAMES):
            raise SceneError(f"task.mode 'base' needs a mobile robot; {robot.name!r} has no base joints")
        ids = [model.getJointId(b) for b in BASE_JOINT_NAMES]
        dofs = np.array([model.joints[j].idx_v for j in ids], dtype=int)
        return Task(mode=mode, joint=int(max(ids)), base_dofs=dofs, posture=post)


def frame_poses(joint_pos: np.ndarray, joint_rot: np.ndarray, task: Task) -> tuple[np.ndarray, np.ndarray]:
    """World pose of the task frame, position (n, 3) [m] and rotation (n, 3, 3).

    Args:
        joint_pos, joint_rot: joint frames of the strip, (n, njoints, 3) and (n, njoints, 3, 3).
    """
    R = joint_rot[:, task.joint]
    return R @ task.local_pos + joint_pos[:, task.joint], R @ task.local_rot


def frame_jacobian(J: np.ndarray, support: np.ndarray, joint: int, p: np.ndarray) -> np.ndarray:
    """LOCAL_WORLD_ALIGNED Jacobian of a frame at ``p`` on ``joint``'s body, shape (n, 6, nv).

    From Pinocchio's WORLD joint Jacobians (spatial velocity at the world origin): the frame
    origin moves at ``J_v + J_w x p``, it turns at ``J_w``, over the supporting joints only.

    Args:
        J: WORLD joint Jacobians, (n, 6, nv); support: (njoints, nv) (``support_matrix``);
        p: the frame origins [m], (n, 3).
    """
    out = J * support[joint][None, None, :]  # rows (J_v, J_w), then J_v += J_w x p
    w0, w1, w2 = out[:, 3], out[:, 4], out[:, 5]
    p0, p1, p2 = p[:, 0:1], p[:, 1:2], p[:, 2:3]
    out[:, 0] += w1 * p2 - w2 * p1
    out[:, 1] += w2 * p0 - w0 * p2
    out[:, 2] += w0 * p1 - w1 * p0
    return out


def log3(R: np.ndarray) -> np.ndarray:
    """Rotation vectors of rotations R (n, 3, 3) [rad], shape (n, 3) (Pinocchio's ``log3``, batched)."""
    cos = np.clip((np.trace(R, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0)
    theta = np.arccos(cos)
    v = np.stack([R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]], axis=1)
    sin = np.sin(theta)
    small = sin < 1e-6
    scale = np.where(small, 0.5 + theta**2 / 12.0, theta / (2.0 * np.where(small, 1.0, sin)))
    w = v * scale[:, None]
    near_pi = (theta > np.pi - 1e-3) & small
    if near_pi.any():  # the antisymmetric part vanishes at pi: take the axis from R + I
        for i in np.flatnonzero(near_pi):
            w[i] = pin.log3(R[i])
    return w


def pose_error(p: np.ndarray, R: np.ndarray, p_ref: np.ndarray, R_ref: np.ndarray) -> np.ndarray:
    """The twist (in world axes) that takes the frame to its reference, shape (n, 6).

    Position rows ``p_ref - p`` [m]; orientation rows ``log3(R_ref R^T)`` [rad]. For a small
    error this is what ``pin.log6`` gives in LOCAL_WORLD_ALIGNED, and ``J dq = e`` closes it.
    """
    return np.concatenate([p_ref - p, log3(R_ref @ np.transpose(R, (0, 2, 1)))], axis=1)


def dynamically_consistent_inverse(J: np.ndarray, A: np.ndarray, damping: float = DAMPING):
    """Jbar = A^-1 J^T Lambda with Lambda = (J A^-1 J^T)^-1 (Eq. (7)), damped near singularities.

    Lambda is the task-space kinetic energy matrix of Eq. (4). It is inverted through its
    eigenvalues ``s``, each replaced by ``s / (s^2 + lambda^2)`` with ``lambda = damping * s_max``:
    exact away from singularities, bounded (never inf or NaN) at them.

    Args:
        J: task Jacobians, (n, m, nv); A: joint-space inertia, (n, nv, nv).

    Returns:
        Jbar (n, nv, m) and Lambda (n, m, m).
    """
    AiJt = np.linalg.solve(A, np.transpose(J, (0, 2, 1)))  # (n, nv, m)
    G = J @ AiJt  # J A^-1 J^T, (n, m, m)
    G = 0.5 * (G + np.transpose(G, (0, 2, 1)))
    s, V = np.linalg.eigh(G)
    s = np.maximum(s, 0.0)
    lam2 = np.maximum((damping * s.max(axis=1, keepdims=True)) ** 2, 1e-30)
    inv = s / (s * s + lam2)
    Lam = np.einsum("nij,nj,nkj->nik", V, inv, V)
    return AiJt @ Lam, Lam


def null_space_projector(J: np.ndarray, Jbar: np.ndarray) -> np.ndarray:
    """N = I - Jbar J, shape (n, nv, nv): displacements N dq leave the task frame still (J N = 0)."""
    nv = J.shape[2]
    return np.eye(nv)[None] - Jbar @ J


def null_space_displacement(
    J: np.ndarray, M: np.ndarray, held: np.ndarray, dq0: np.ndarray, e: np.ndarray
) -> np.ndarray:
    """``N dq0 + Jbar e`` (Eqs. (6)-(7)), shape (n, nv), with the joints ``held`` (n, nv) taken
    out of the mechanism: their Jacobian columns are zero and their inertia decoupled, so
    neither term moves them. Args as :func:`dynamically_consistent_inverse`; dq0 (n, nv),
    e (n, m)."""
    if held.any():
        J = np.where(held[:, None, :], 0.0, J)
        both = held[:, :, None] | held[:, None, :]
        M = np.where(both, 0.0, M) + np.einsum("nk,kl->nkl", held.astype(float), np.eye(M.shape[1]))
    Jbar, _ = dynamically_consistent_inverse(J, M)
    N = null_space_projector(J, Jbar)
    return np.einsum("nkl,nl->nk", N, dq0) + np.einsum("nkm,nm->nk", Jbar, e)


# -- the task servo: task-consistent modification of the strip (§3) -------------------------------

#: Largest task-frame error [m] of an inserted midpoint that is corrected onto the task.
MIDPOINT_CORRECTION = 0.01

#: A yielded configuration's projection onto the task is tried every this many updates.
RESUME_EVERY = 8

#: Newton steps of a projection onto the task (:meth:`_NullSpaceServo.project`).
PROJECTION_ITERATIONS = 8


@dataclass(frozen=True)
class TaskReference:
    """The planned task at the strip's path parameters (n of them).

    Attributes:
        q: planned configurations, shape (n, nq).
        frame_pos, frame_rot: planned task-frame poses [m], shapes (n, 3) and (n, 3, 3)
            (end_effector mode; empty otherwise).
        body_a, body_b: planned spine ends of the task bodies (those rigidly attached to the task
            frame, or the base body) [m], shape (n, T, 3) each.
    """

    q: np.ndarray
    frame_pos: np.ndarray
    frame_rot: np.ndarray
    body_a: np.ndarray
    body_b: np.ndarray


#: TaskReference's fields in order: every one an array with one row per path parameter.
TASK_REFERENCE_FIELDS = tuple(f.name for f in fields(TaskReference))


@dataclass(frozen=True)
class TaskReport:
    """How well a strip keeps its task.

    Attributes:
        error: largest task position error over the strip [m] (base mode: the base's), or None (free).
        error_rot: largest orientation error [rad] (base mode: heading), or None (free).
        suspended: per configuration, its task is suspended or not met within tolerance, shape (n,).
    """

    error: float | None
    error_rot: float | None
    suspended: np.ndarray


@jit
def _suspension_kernel(was_off, w_prev, planned, actual, resumable, suspend, resume, yield_, ramp, w, off):
    """:meth:`Suspension.update`'s rule per configuration (``actual`` +inf without obstacles,
    ``resumable`` all False when none is tried): a configuration stays off while it was off and
    either clearance is short of ``resume`` (unless resumable), goes off when its planned
    clearance is below ``suspend`` or its own below ``yield_``; its weight is 0 while off and
    ramps back by ``ramp`` up to 1. Returns whether every configuration is on at weight 1."""
    on = True
    for c in range(w.shape[0]):
        still = was_off[c] and (planned[c] < resume or actual[c] < resume) and not resumable[c]
        o = planned[c] < suspend or still or actual[c] < yield_
        off[c] = o
        w[c] = 0.0 if o else min(1.0, w_prev[c] + ramp)
        if o or not w[c] == 1.0:
            on = False
    return on


class Suspension:
    """Which configurations have their task suspended, with hysteresis, along the path parameter.

    The state lives at the parameters ``u`` where it was last set; a strip whose configurations
    were inserted or removed meanwhile reads it by interpolation.
    """

    def __init__(self, u: np.ndarray):
        self.reset(u)

    def reset(self, u: np.ndarray) -> None:
        self.u = np.array(u, dtype=float)
        self.weight = np.ones(len(self.u))  # servo weight per configuration, in [0, 1]
        self.off = np.zeros(len(self.u), dtype=bool)  # suspended
        self._on = True  # nothing suspended, every weight 1 (most updates): reads interpolate nothing

    def weights(self, u: np.ndarray) -> np.ndarray:
        """Servo weights at parameters ``u``, shape (len(u),)."""
        if self._on:
            return np.ones(len(u))
        return np.interp(u, self.u, self.weight)

    def suspended(self, u: np.ndarray) -> np.ndarray:
        """Suspended at parameters ``u``, shape (len(u),) bool."""
        if self._on:
            return np.zeros(len(u), dtype=bool)
        return np.interp(u, self.u, self.off.astype(float)) > 0.5

    def held_off(
        self, u: np.ndarray, planned: np.ndarray, actual: np.ndarray | None, params: StripParams
    ) -> np.ndarray:
        """The configurations at ``u`` whose task is off but not infeasible, (n,) bool: only the
        hystereses hold them (their task bodies' planned pose is clear by ``task_suspend``, their
        own clearance above ``task_yield``, but one of the two short of ``task_resume``, which an
        obstacle resting beside the strip may never give)."""
        if actual is None or self._on:
            return np.zeros(len(u), dtype=bool)
        short = (planned < params.task_resume) | (actual < params.task_resume)
        return self.suspended(u) & (planned >= params.task_suspend) & (actual >= params.task_yield) & short

    def update(
        self,
        u: np.ndarray,
        planned: np.ndarray,
        actual: np.ndarray | None,
        params: StripParams,
        resumable: np.ndarray | None = None,
    ) -> np.ndarray:
        """Suspend or resume each configuration at ``u``; returns the servo weights, shape (n,).

        Args:
            planned: clearance of the task bodies at their planned pose [m], shape (n,). The task
                is infeasible below ``task_suspend`` (no null-space motion moves those bodies) and
                resumes above ``task_resume``.
            actual: each configuration's own clearance [m], shape (n,), or None without
                obstacles: below ``task_yield`` the null space did not keep it clear, so it yields
                until its clearance exceeds ``task_resume`` ...
            resumable: configurations that resume all the same, (n,) bool: held off by the
                hystereses only, their projection onto the task was found clear
                (:meth:`_NullSpaceServo._resumable`).
        """
        n = len(u)
        w, off = np.empty(n), np.empty(n, dtype=bool)
        on = _suspension_kernel(
            self.suspended(u), self.weights(u), np.ascontiguousarray(planned, dtype=np.float64),
            np.full(n, np.inf) if actual is None else np.ascontiguousarray(actual, dtype=np.float64),
            np.zeros(n, dtype=bool) if resumable is None else np.ascontiguousarray(resumable, dtype=bool),
            float(params.task_suspend), float(params.task_resume), float(params.task_yield),
            float(params.task_ramp), w, off,
        )  # fmt: skip
        self.u, self.weight, self.off = np.array(u, dtype=float), w, off
        self._on = bool(on)
        return w


class TaskServo:
    """Keeps the task while the strip deforms. This base is the *free* servo: it keeps nothing
    (forces map through Eq. (3) alone) and applies only the task's desired posture (§2.7).

    Args:
        robot: the robot.
        task: its task.
        plan: the planned path, the task's reference.
        locked: joints that never move, shape (nq,) bool (None: none).
    """

    #: Plan parameters at which the plan's features are sampled for :meth:`plan_parameters`.
    DENSE = 257

    #: Whether the servo keeps a task (free: no): a joint-space shortcut or a free-space path
    #: does not keep one between its configurations, so the strip offers such routes only when not.
    keeps_task: bool = False

    def __init__(self, robot: Robot, task: Task, plan: PlannedPath, locked: np.ndarray | None = None):
        self.robot, self.task, self.plan = robot, task, plan
        self.locked = np.zeros(robot.nq, dtype=bool) if locked is None else np.asarray(locked, dtype=bool)
        self._any_locked = bool(self.locked.any())
        self.lower, self.upper = robot.lower, robot.upper
        self._dense: tuple[np.ndarray, np.ndarray] | None = None  # (u, features of the plan there)
        model = robot.model
        self._arm = np.ones(robot.nq, dtype=bool)  # joints a posture vector applies to
        for b in BASE_JOINT_NAMES:
            if model.existJointName(b):
                self._arm[model.joints[model.getJointId(b)].idx_q] = False
        self.suspension = Suspension(np.zeros(2))

    def reset(self, u: np.ndarray) -> None:
        """A new strip at parameters ``u``: every task active."""
        self.suspension.reset(u)

    def desired_posture(self, q_plan: np.ndarray) -> np.ndarray:
        """The posture of §2.7 for configurations planned at ``q_plan`` (n, nq): the planned
        configuration, with the arm joints replaced by the task's posture when it gives one."""
        if self.task.posture is None:
            return q_plan
        q = q_plan.copy()
        q[:, self._arm] = self.task.posture[self._arm]
        return q

    def reference(self, q_plan: np.ndarray, kin_plan: KinematicsBatch | None) -> TaskReference:
        """The planned task at configurations ``q_plan`` (n, nq), whose kinematics is ``kin_plan``
        (None: not computed, as a servo that keeps no task reads none)."""
        none = np.zeros((len(q_plan), 0, 3))
        return TaskReference(q_plan, np.zeros((len(q_plan), 0)), np.zeros((len(q_plan), 0, 0)), none, none)

    def task_consistent(
        self,
        kin: KinematicsBatch,
        Q: np.ndarray,
        u: np.ndarray,
        ref: TaskReference,
        dQ: np.ndarray,
        world: ObstacleSet,
        clearance: np.ndarray | None,
        params: StripParams,
    ) -> np.ndarray:
        """The task-consistent displacement (n, nv) of the free-space displacement ``dQ`` (§3);
        locked joints never move.

        Args:
            kin: kinematics of ``Q`` with Jacobians and inertia; ``ref`` the task at ``u``.
            clearance: each configuration's smallest spine clearance [m], shape (n,), or None.
        """
        dQ[:, self.locked] = 0.0
        return dQ

    def onto_task(self, Q: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Configurations ``Q`` (k, nq) at parameters ``u`` moved onto their planned task."""
        return Q

    def project(self, Q: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Configurations ``Q`` (k, nq) moved onto their planned task at ``u``, and their
        remaining task errors [m] (k,): free of a task, as they are."""
        return np.array(Q, dtype=float), np.zeros(len(Q))

    def features(self, Q: np.ndarray) -> np.ndarray:
        """What locates a configuration along the task, shape (k, f): the configuration itself
        (free mode: the plan is a joint-space path)."""
        return np.asarray(Q, dtype=float)

    def plan_parameters(self, Q: np.ndarray, start: float) -> np.ndarray:
        """Where configurations Q (k, nq) of a route from the robot (plan parameter ``start``)
        to the goal sit on the plan: the nearest point of the plan's features, made monotone,
        shape (k,). This keeps the task referred to the scene's plan whatever route the strip
        follows."""
        if self._dense is None:
            u = np.linspace(0.0, 1.0, self.DENSE)
            self._dense = (u, self.features(self.plan.at(u)))
        u, F = self._dense
        return monotone(nearest_parameters(self.features(Q), F, u), start)

    def report(self, kin: KinematicsBatch, Q: np.ndarray, u: np.ndarray, ref: TaskReference, params: StripParams):
        """The :class:`TaskReport` of configurations ``Q`` at ``u``."""
        return TaskReport(None, None, np.zeros(len(Q), dtype=bool))


class _NullSpaceServo(TaskServo):
    """A task servo of Eqs. (6)-(7): forces in the task's null space plus a pull onto the task.

    ``dq = N dq_0 + Jbar k_task e`` with ``N = I - Jbar J`` and the dynamically consistent
    ``Jbar``; e is the error to the planned task. Where the task is suspended a configuration
    moves freely (``dq_0``); on resumption the servo's weight ramps back up.
    """

    keeps_task = True

    def __init__(self, robot: Robot, task: Task, plan: PlannedPath, locked: np.ndarray | None = None):
        super().__init__(robot, task, plan, locked)
        sp = robot.spines
        self.support = support_matrix(robot.model)
        # Spines rigidly attached to the task frame (or the base body): the null space cannot
        # move them, so an obstacle near their planned pose suspends the task.
        bodies = np.flatnonzero(sp.joint == task.joint)
        self._bodies = Spines(
            tuple(sp.names[k] for k in bodies), sp.joint[bodies], sp.a[bodies], sp.b[bodies], sp.radius[bodies]
        )
        self._aux = BatchKinematics(robot, capacity=16)  # midpoints moved onto the task
        self._plan_aux = BatchKinematics(robot, capacity=16)
        self._terms: tuple[KinematicsBatch, TaskReference, np.ndarray, np.ndarray] | None = None
        self._resume_clock = 0  # updates with yielded configurations (see _resumable)

    def jacobian_error(self, kin: KinematicsBatch, Q: np.ndarray, ref: TaskReference):
        """Task Jacobian (n, m, nv) and task error (n, m) of ``Q`` against the planned task ``ref``."""
        raise NotImplementedError

    def errors(self, e: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Position [m] and orientation [rad] error norms of task errors ``e`` (n, m), each (n,)."""
        # sqrt of the sum of squares, as np.linalg.norm computes it, without its dispatch (~5 us)
        return np.sqrt(np.sum(e[:, :3] * e[:, :3], axis=1)), np.sqrt(np.sum(e[:, 3:] * e[:, 3:], axis=1))

    def reference(self, q_plan: np.ndarray, kin_plan: KinematicsBatch | None) -> TaskReference:
        assert kin_plan is not None  # a servo that keeps a task is given its plan's kinematics
        pos, rot = frame_poses(kin_plan.joint_pos, kin_plan.joint_rot, self.task)
        A, B = world_ends(self._bodies, kin_plan.joint_pos, kin_plan.joint_rot)
        return TaskReference(q_plan, pos, rot, A, B)

    def _terms_of(self, kin: KinematicsBatch, Q: np.ndarray, ref: TaskReference):
        """:meth:`jacobian_error`, computed once per (kinematics, reference): the report of one
        update computes it, the forces of the next one reuse it."""
        terms = self._terms
        if terms is None or terms[0] is not kin or terms[1] is not ref:
            Jt, e = self.jacobian_error(kin, Q, ref)
            terms = self._terms = (kin, ref, Jt, e)
        return terms[2], terms[3]

    def planned_clearance(self, ref: TaskReference, world: ObstacleSet, params: StripParams) -> np.ndarray:
        """Clearance of the task bodies at their planned pose, (n,) [m] (exact up to ``task_resume``)."""
        n = len(ref.q)
        if world.count == 0 or self._bodies.count == 0:
            return np.full(n, np.inf)
        return nearest_clearance(ref.body_a, ref.body_b, self._bodies.radius, world, params.task_resume)

    def task_consistent(self, kin, Q, u, ref, dQ, world, clearance, params):
        """Eq. (6)'s split through the dynamic model, with the locked joints out of it; a joint
        the task would press against its limit is locked too and the task re-solved without it
        (the other joints then do what they can, instead of the clamp holding that one)."""
        Jt, e = self._terms_of(kin, Q, ref)
        planned = self.planned_clearance(ref, world, params)
        resumable = self._resumable(Q, u, planned, world, clearance, params)
        w = self.suspension.update(u, planned, clearance, params, resumable)
        dQ = dQ.copy()
        if self._any_locked:
            dQ[:, self.locked] = 0.0
        held = np.empty(Q.shape, dtype=bool)
        held[:] = self.locked
        e_task = params.k_task * e
        for _ in range(2):  # the second pass re-solves with the joints the first pressed on a limit
            dq_task = self._null_space_step(Jt, kin.M, held, dQ, e_task)
            dq, pressed, new = blend_and_press(w, dq_task, dQ, Q, self.lower, self.upper, held)
            if new == 0:
                break
            held |= pressed
            dQ[pressed] = 0.0
        return hold_and_cap(dq, held, params.max_step)

    def _resumable(self, Q, u, planned, world, clearance, params) -> np.ndarray | None:
        """The configurations held off by the hystereses only (:meth:`Suspension.held_off`)
        whose projection onto the task keeps them clear, (n,) bool, or None when none is tried.

        A configuration that yielded (it came within ``task_yield`` of an obstacle) used to wait
        for ``task_resume`` of clearance, which an obstacle resting beside it never gives: the
        task stayed off, its frame 5-30 cm from the plan, although the null space could hold it.
        It is projected onto the task instead (:meth:`project`) and resumes where the
        projection is on the task and clear by ``task_yield`` plus the suspension's own
        hysteresis (``task_resume - task_suspend``). Tried every ``RESUME_EVERY`` updates."""
        if clearance is None or world.count == 0:
            return None
        candidates = self.suspension.held_off(u, planned, clearance, params)
        if not candidates.any():
            return None
        self._resume_clock += 1
        if self._resume_clock % RESUME_EVERY:
            return None
        idx = np.flatnonzero(candidates)
        P, e_pos = self.project(Q[idx], u[idx])
        kin = self._aux.compute(P, jacobians=False)
        A, B = world_ends(self.robot.spines, kin.joint_pos, kin.joint_rot)
        need = params.task_yield + (params.task_resume - params.task_suspend)
        clear = nearest_clearance(A, B, self.robot.spines.radius, world, need)
        out = np.zeros(len(Q), dtype=bool)
        out[idx] = (clear >= need) & (e_pos <= params.task_tolerance)
        return out

    def project(self, Q: np.ndarray, u: np.ndarray, iterations: int = PROJECTION_ITERATIONS):
        """Configurations ``Q`` (k, nq) moved onto their planned task at ``u`` by Newton steps
        through the servo (``q += Jbar e``, the locked joints held, the limits clipped): the
        projection of task-constrained sampling. Returns the configurations (k, nq) and their
        remaining task-frame position errors [m] (k,)."""
        P = np.array(Q, dtype=float)
        if len(P) == 0:
            return P, np.zeros(0)
        q_plan = self.plan.at(u)
        ref = self.reference(q_plan, self._plan_aux.compute(q_plan, jacobians=False))
        held = np.broadcast_to(self.locked, P.shape)
        for _ in range(iterations):
            kin = self._aux.compute(P, jacobians=True, inertia=True)
            assert kin.M is not None
            Jt, e = self.jacobian_error(kin, P, ref)
            P = np.clip(P + self._null_space_step(Jt, kin.M, held, np.zeros_like(P), e), self.lower, self.upper)
        kin = self._aux.compute(P, jacobians=True, inertia=False)
        _, e = self.jacobian_error(kin, P, ref)
        return P, self.errors(e)[0]

    @staticmethod
    def _null_space_step(J: np.ndarray, M: np.ndarray, held: np.ndarray, dq0: np.ndarray, e: np.ndarray) -> np.ndarray:
        """:func:`null_space_displacement`, compiled (:mod:`estrip_core.nullspace`); numpy
        decides where an inertia is not positive definite."""
        fast = null_space_step(J, M, held, dq0, e, DAMPING)
        return fast if fast is not None else null_space_displacement(J, M, held, dq0, e)

    def onto_task(self, Q, u):
        """One servo step for midpoints inserted between task-consistent neighbours: only their
        chord error is corrected (position error below ``MIDPOINT_CORRECTION``), weighted by the
        servo weight there: not at all where the task is suspended or still returning."""
        if len(Q) == 0:
            return Q
        w = self.suspension.weights(u)
        if not w.any():
            return Q
        kin = self._aux.compute(Q, jacobians=True, inertia=True)
        assert kin.M is not None
        q_plan = self.plan.at(u)
        ref = self.reference(q_plan, self._plan_aux.compute(q_plan, jacobians=False))
        Jt, e = self.jacobian_error(kin, Q, ref)
        w = np.where(np.linalg.norm(e[:, :3], axis=1) < MIDPOINT_CORRECTION, w, 0.0)
        held = np.broadcast_to(self.locked, Q.shape)
        step = self._null_space_step(Jt, kin.M, held, np.zeros_like(Q), e)
        return np.clip(Q + w[:, None] * step, self.lower, self.upper)

    def report(self, kin, Q, u, ref, params):
        _, e = self._terms_of(kin, Q, ref)
        e_pos, e_rot = self.errors(e)
        blocked = (e_pos > params.task_tolerance) | (e_rot > params.task_tolerance_rot)
        return TaskReport(float(e_pos.max()), float(e_rot.max()), self.suspension.suspended(u) | blocked)


class FrameServo(_NullSpaceServo):
    """``end_effector``: the task frame keeps its planned pose (position and orientation)."""

    def features(self, Q):
        """The task frame's position [m] locates a configuration along an end-effector task."""
        kin = self._plan_aux.compute(np.asarray(Q, dtype=float), jacobians=False)
        return frame_poses(kin.joint_pos, kin.joint_rot, self.task)[0]

    def jacobian_error(self, kin, Q, ref):
        """:func:`frame_poses`, :func:`frame_jacobian` and :func:`pose_error`, compiled into one
        pass (:func:`estrip_core.nullspace.frame_terms`); an orientation error near pi is taken
        from :func:`log3`, which asks Pinocchio there."""
        t = self.task
        Jt, e, near_pi = frame_terms(
            kin.joint_pos, kin.joint_rot, kin.J, self.support[t.joint], t.joint, t.local_pos, t.local_rot,
            ref.frame_pos, ref.frame_rot,
        )  # fmt: skip
        if near_pi.any():
            pos, rot = frame_poses(kin.joint_pos[near_pi], kin.joint_rot[near_pi], t)
            e[near_pi] = pose_error(pos, rot, ref.frame_pos[near_pi], ref.frame_rot[near_pi])
        return Jt, e


class BaseServo(_NullSpaceServo):
    """``base``: the base joints follow their plan; the arm avoids in the null space."""

    def __init__(self, robot: Robot, task: Task, plan: PlannedPath, locked: np.ndarray | None = None):
        super().__init__(robot, task, plan, locked)
        S = np.zeros((task.dim, robot.model.nv))
        S[np.arange(task.dim), task.base_dofs] = 1.0
        self._S = S

    def features(self, Q):
        """The base's position and heading locate a configuration along a base task."""
        return np.asarray(Q, dtype=float)[:, self.task.base_dofs]

    def jacobian_error(self, kin, Q, ref):
        d = self.task.base_dofs
        return np.broadcast_to(self._S, (len(Q), *self._S.shape)), ref.q[:, d] - Q[:, d]

    def errors(self, e):
        return np.linalg.norm(e[:, :2], axis=1), np.abs(e[:, 2])


def make_servo(robot: Robot, task: Task, plan: PlannedPath, locked: np.ndarray | None = None) -> TaskServo:
    """The servo of ``task.mode``; ``locked`` (nq,) bool: joints that never move."""
    kinds: dict[str, type[TaskServo]] = {"free": TaskServo, "end_effector": FrameServo, "base": BaseServo}
    return kinds[task.mode](robot, task, plan, locked)
