"""The elastic strip (paper §2.4–2.6): a sequence of configurations deformed by forces and
kept certified by connected protective hulls.

One update (:meth:`ElasticStrip.step`) is the paper's loop: *evaluate* the forces on every
configuration (§2.5), *displace* the configurations through the dynamic model (§2.6, Eq. (3),
or the task's null space, §3), *certify* the deformed strip (§2.4; midpoints inserted where hulls
are disconnected), *remove* redundant configurations, and *report* a frozen :class:`StripState`.
The task servo (:mod:`estrip_core.task`), the certificate (:mod:`estrip_core.certificate`) and
the replanning supervisor (:mod:`estrip_core.supervisor`) are objects of their own.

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
from .certificate import Certificate, Certifier
from .distance import spine_distances
from .errors import SceneError
from .hulls import Bubbles
from .kinematics import BatchKinematics, KinematicsBatch, support_matrix
from .obstacles import ObstacleSet
from .params import StripParams
from .plan import PlannedPath
from .robot import Robot
from .selfcollision import SelfCollision
from .status import PlannerStatus, Status
from .supervisor import ReplanSupervisor
from .task import Task, TaskReference, make_servo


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
    status: Status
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
    planner: PlannerStatus = PlannerStatus.IDLE

    @property
    def n_configs(self) -> int:
        return len(self.configurations)


#: Fraction of an uncertifiable deformation step tried before the previous strip is kept.
BACKTRACK = 0.1

#: Joint-space spacing of the configurations of a strip re-initialised from a global plan.
REPLAN_SPACING = 0.1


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
    task: TaskReference  # planned configurations (n, nq) and the planned task there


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

    @property
    def nearest(self) -> np.ndarray | None:
        """Each configuration's smallest spine clearance [m], shape (n,), or None without obstacles."""
        return None if self.clearance is None else self.clearance.min(axis=(1, 2))


class ElasticStrip:
    """An elastic strip for a robot along a planned joint-space path.

    Args:
        robot: the robot (``load_robot``).
        path: joint-space waypoints of the planned, collision-free path, shape (K, nq), K >= 2.
        n_configs: number of configurations sampled on the path initially.
        params: gains and limits; by default ``StripParams(min_configs=n_configs)``.
        task: the task the strip keeps (a :class:`Task`, a mode name, or None for ``free``).
    """

    def __init__(
        self,
        robot: Robot,
        path: np.ndarray,
        n_configs: int = 24,
        params: StripParams | None = None,
        task: Task | str | None = None,
    ):
        plan = PlannedPath(robot, path)
        if n_configs < 2:
            raise SceneError(f"n_configs must be >= 2, got {n_configs}")
        self.robot = robot
        self.params = params if params is not None else StripParams(min_configs=n_configs)
        self.task = task if isinstance(task, Task) else Task.build(robot, task or "free")
        self.n_initial = int(n_configs)
        model = robot.model
        self.certifier = Certifier(robot, capacity=max(2 * n_configs, 16))
        self._plan_kin = BatchKinematics(robot, capacity=max(2 * n_configs, 16))
        self._support = support_matrix(model)
        sp = robot.spines
        self._spine_joint = sp.joint
        self._radius = sp.radius
        self._extra_joint, self._extra_local = _rotation_witnesses(robot)
        self._control_joint = np.concatenate([np.arange(1, model.njoints), self._extra_joint])
        self._lower, self._upper = robot.lower, robot.upper
        self.servo = make_servo(robot, self.task, plan)
        self.supervisor = ReplanSupervisor(self._search)
        self._original_plan = plan
        self._set_plan(plan)
        self.reset()

    @property
    def _self(self) -> SelfCollision:
        return self.certifier.self_collision

    def _set_plan(self, plan: PlannedPath) -> None:
        """Adopt ``plan`` as the planned path: knots, link-link repulsion thresholds."""
        self.plan = plan
        self.servo.plan = plan
        A_plan, B_plan = self.certifier.spine_ends(self._plan_kin.compute(plan.at(np.linspace(0, 1, 64)), False))
        # Link-link repulsion acts on pairs whose capsules are apart along the whole plan, and
        # only once they come closer than they are there: the plan itself feels no force.
        plan_clear = self._self.capsule_distances(A_plan, B_plan)[0].min(axis=0) if self._self.count else np.zeros(0)
        self._repel = plan_clear > 0.0
        self._self_d0_cap = np.where(self._repel, plan_clear, 0.0)
        self._plan_cache: tuple[bytes, _Reference] | None = None
        self._eval: _Evaluation | None = None

    @property
    def path(self) -> np.ndarray:
        """The planned path's waypoints, shape (K, nq)."""
        return self.plan.waypoints

    # -- the planned path -------------------------------------------------------------------
    def plan_at(self, u: np.ndarray) -> np.ndarray:
        """Configurations of the planned path at parameters ``u`` in [0, 1], shape (len(u), nq)."""
        return self.plan.at(u)

    def _reference(self, u: np.ndarray) -> _Reference:
        """The planned path at the strip's parameters ``u``: spacing, posture and task (cached by u)."""
        key = u.tobytes()
        if self._plan_cache is None or self._plan_cache[0] != key:
            q = self.plan.at(u)
            kin = self._plan_kin.compute(q, jacobians=False)
            spacing = forces.plan_spacing(self._control_points(kin))
            self._plan_cache = (key, _Reference(spacing, self.servo.reference(q, kin)))
        return self._plan_cache[1]

    def _plan_spacing(self, u: np.ndarray) -> np.ndarray:
        """d_j^i of the unmodified trajectory for the current configurations (§2.5), (n-1, J)."""
        return self._reference(u).spacing

    def reset(self) -> None:
        """Back to the planned path, sampled with the initial number of configurations."""
        if self.plan is not self._original_plan:
            self._set_plan(self._original_plan)
        self._init_strip(self.n_initial)
        self.supervisor.reset()

    def _init_strip(self, n: int) -> None:
        self._u = np.linspace(0.0, 1.0, n)
        self._born = np.full(n, -(10**9))  # update count at each configuration's insertion
        self._updates = 0
        self._Q = self.plan.at(self._u)
        self._eval = None
        self._cert: Certificate | None = None  # the last adopted certificate (its exact distances anchor the next)
        self._valid = False  # whether the current strip was certified by the last update
        self.servo.reset(self._u)

    # -- replanning (paper §1) ---------------------------------------------------------------
    @property
    def replans(self) -> int:
        """Strips re-initialised from a global plan so far."""
        return self.supervisor.replans

    @property
    def replan_failures(self) -> int:
        """Planning attempts that found nothing within their budget."""
        return self.supervisor.failures

    @property
    def plan_log(self) -> list[dict]:
        """One summary per finished planning attempt (timings)."""
        return self.supervisor.log

    def _search(self, world: ObstacleSet, start: np.ndarray, goal: np.ndarray, p: StripParams, seed: int):
        return planning.RRTConnect(
            self.robot,
            world,
            start,
            goal,
            margin=p.replan_margin,
            budget=p.replan_budget,
            seed=seed,
            self_collision=self._self,
        )

    def replan(self, world: ObstacleSet, params: StripParams | None = None) -> bool:
        """Start the global planner now, from the robot's configuration to the goal around ``world``.

        For a user's "replan": the strip keeps updating while the planner works in slices inside
        :meth:`step`, and is re-initialised from its path when one is found (``replans`` counts
        it). Unlike the automatic fallback, a requested plan is not cancelled when the strip is
        certified meanwhile. Returns False (and changes nothing) when a planner is already running.
        """
        p = params if params is not None else self.params
        return self.supervisor.request(world, self._Q[0], self._Q[-1], p)

    def _adopt_plan(self, path: np.ndarray, p: StripParams) -> None:
        """Re-initialise the strip from a global plan (K, nq), sampled finely enough to certify."""
        plan = PlannedPath(self.robot, path)
        n = int(np.clip(np.ceil(plan.length / REPLAN_SPACING), self.n_initial, max(self.n_initial, p.max_configs // 2)))
        self._set_plan(plan)
        self._init_strip(n)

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
        return self.certifier.spine_ends(self.certifier.kin.compute(self._Q, jacobians=False))

    @property
    def configurations(self) -> np.ndarray:
        """The current strip, shape (n, nq) (a copy)."""
        return self._Q.copy()

    # -- one update -------------------------------------------------------------------------
    def step(self, world: ObstacleSet, params: StripParams | None = None) -> StripState:
        """One strip update against ``world``: evaluate, displace, certify, insert/remove, report.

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
        if not _finite_world(world):
            self._valid = False
            return self._uncertified_state(t0)
        path = self.supervisor.advance(p)
        if path is not None:
            self._adopt_plan(path, p)
        ev = self._evaluation(world, p)
        dQ = self._displacement(ev, self._u, p)
        cert, held = self._certified_step(dQ, world, p)
        cert, removals = self._remove_redundant(cert, p)
        return self._report(cert, held, removals, world, p, t0)

    def _evaluation(self, world: ObstacleSet, p: StripParams) -> _Evaluation:
        """The forces' evaluation of the current strip in ``world``.

        It is the one that ended the previous update: in a world that moved since, its forces
        are one update old (a millisecond), which changes nothing that matters, while the
        certificate is always computed in the current world.
        """
        ev = self._eval
        if ev is None or ev.Q is not self._Q:
            return self._evaluate(self._Q, world, p)
        if ev.d0 < p.d0 or ev.world.count != world.count or ev.world.names != world.names:
            return self._evaluate(self._Q, world, p, reuse=ev)  # new gains or obstacles: forces afresh
        return ev

    def _certified_step(self, dQ: np.ndarray, world: ObstacleSet, p: StripParams) -> tuple[Certificate, bool]:
        """The certificate of the deformed strip, or of a tenth of the step, or of the previous
        strip (then ``held``); the deformed one, uncertified, when none is certified."""
        Q, u = self._Q, self._u
        cert = self._certify(np.clip(Q + dQ, self._lower, self._upper), u, world, p)
        if cert.valid:
            return cert, False
        shorter = self._certify(np.clip(Q + BACKTRACK * dQ, self._lower, self._upper), u, world, p)
        if shorter.valid:
            return shorter, False
        previous = self._certify(Q, u, world, p)
        if previous.valid:
            return previous, True
        return cert, False

    def _certify(self, Q: np.ndarray, u: np.ndarray, world: ObstacleSet, p: StripParams) -> Certificate:
        return self.certifier.certify(Q, u, world, p, onto_task=self.servo.onto_task, prior=self._cert)

    def _report(
        self, cert: Certificate, held: bool, removals: int, world: ObstacleSet, p: StripParams, t0: float
    ) -> StripState:
        """Adopt ``cert``'s strip, evaluate it for the next update's forces, and say how it stands."""
        self._Q, self._u, self._cert = cert.Q, cert.u, cert
        self._eval = self._evaluate(self._Q, world, p, kin=cert.kin, self_terms=cert.self_distance.capsule)
        bubbles = cert.hulls.bubbles()
        valid = cert.valid
        self._valid = valid
        self.supervisor.watch(valid, world, self._Q[0], self._Q[-1], p)
        ev = self._eval
        task = self.servo.report(ev.kin, ev.Q, self._u, self._reference(self._u).task, p)
        if not valid:
            status = Status.REPLANNING if self.supervisor.running else Status.INVALID
        else:
            status = Status.TASK_SUSPENDED if task.suspended.any() else Status.VALID
        return StripState(
            configurations=_frozen(self._Q),
            path_parameter=_frozen(self._u),
            connected=_frozen(cert.connected),
            valid=valid,
            status=status,
            min_clearance=ev.min_clearance,
            joint_positions=_frozen(ev.kin.joint_pos[:, 1:]),
            spine_a=_frozen(cert.A),
            spine_b=_frozen(cert.B),
            bubbles=Bubbles(*(_frozen(x) for x in (bubbles.centre, bubbles.radius, bubbles.config, bubbles.spine))),
            insertions=cert.insertions,
            removals=removals,
            held=held,
            update_ms=(time.perf_counter() - t0) * 1e3,
            task_error=task.error,
            task_error_rot=task.error_rot,
            task_suspended=_frozen(task.suspended),
            robot_q=_frozen(self._Q[0]),
            replans=self.supervisor.replans,
            planner=self.supervisor.status,
        )

    # -- batched geometry -------------------------------------------------------------------
    def _control_points(self, kin: KinematicsBatch) -> np.ndarray:
        """Control points of §2.5: joint frame origins, plus witnesses of rotations that move
        no origin (see :func:`_rotation_witnesses`), shape (n, njoints - 1 + E, 3)."""
        extra = (kin.joint_rot[:, self._extra_joint] @ self._extra_local[..., None])[..., 0]
        return np.concatenate([kin.joint_pos[:, 1:], extra + kin.joint_pos[:, self._extra_joint]], axis=1)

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
        batch = self.certifier.kin
        if reuse is not None:
            kin = reuse.kin
        elif kin is None or kin.J is None:
            kin = batch.compute(Q, jacobians=True, inertia=True)
        elif kin.M is None:
            kin = KinematicsBatch(kin.joint_pos, kin.joint_rot, kin.J, batch.inertia(Q))
        A, B = self.certifier.spine_ends(kin)
        if reuse is not None:
            self_d, self_pa, self_pb = reuse.self_d, reuse.self_pa, reuse.self_pb
        elif self_terms is not None:
            self_d, self_pa, self_pb = self_terms
        else:
            self_d, self_pa, self_pb = self._self.capsule_distances(A, B)
        if world.count == 0:
            return _Evaluation(Q, world, p.d0, kin, None, None, None, self_d, self_pa, self_pb)
        # Forces need exact distances only inside d0; farther pairs get a cheap lower bound.
        d = spine_distances(A, B, self._radius, world, p.d0)
        return _Evaluation(Q, world, p.d0, kin, d.clearance, d.normal, d.point, self_d, self_pa, self_pb)

    def _remove_redundant(self, cert: Certificate, p: StripParams) -> tuple[Certificate, int]:
        """Drop configurations whose neighbours' hulls are connected (§2.6); returns the
        certificate of what is kept and how many were removed.

        Configurations inserted less than ``p.removal_delay`` updates ago stay, so that a pair
        at the edge of connectedness does not make the strip insert and remove every update.
        Removal is local (the merged pair is certified), so it runs on invalid strips too and
        keeps the configurations inserted around a blocked spot from piling up.
        """
        self._updates += 1
        old = np.searchsorted(self._u, cert.u).clip(0, len(self._u) - 1)  # both increasing
        born = np.where(self._u[old] == cert.u, self._born[old], self._updates)
        n = len(cert.Q)
        self._born = born
        floor = max(p.min_configs, 2)
        if n <= floor:
            return cert, 0
        mid = np.flatnonzero(born[1:-1] <= self._updates - p.removal_delay) + 1
        if len(mid) == 0:
            return cert, 0
        ok = self.certifier.connected(cert, mid - 1, mid + 1, p.removal_margin)
        chosen: list[int] = []
        for k in mid[ok]:  # a greedy non-adjacent set: each new pair (k-1, k+1) was certified
            if len(chosen) >= n - floor:
                break
            if not chosen or k - chosen[-1] >= 2:
                chosen.append(int(k))
        if not chosen:
            return cert, 0
        keep = np.ones(n, dtype=bool)
        keep[chosen] = False
        idx = np.flatnonzero(keep)
        self._born = born[idx]
        # A new pair (k-1, k+1) was certified above; every other pair keeps its answer.
        adjacent = np.diff(idx) == 1
        return cert.take(idx, np.where(adjacent, cert.connected[idx[:-1]], True)), n - len(idx)

    def _uncertified_state(self, t0: float) -> StripState:
        """The strip unchanged and reported invalid: a world with NaN or inf cannot certify it."""
        kin = self.certifier.kin.compute(self._Q, jacobians=False)
        A, B = self.certifier.spine_ends(kin)
        n = len(self._Q)
        self._eval = None
        empty = Bubbles(np.zeros((0, 3)), np.zeros(0), np.zeros(0, int), np.zeros(0, int))
        return StripState(
            configurations=_frozen(self._Q),
            path_parameter=_frozen(self._u),
            connected=_frozen(np.zeros(n - 1, dtype=bool)),
            valid=False,
            status=Status.INVALID,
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
            replans=self.supervisor.replans,
            planner=self.supervisor.status,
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
        stiffness; compiled loops map them all to torques (Eq. (3)) and stiffness. The task
        servo then makes the displacement task-consistent (§3; the free servo leaves it).
        """
        Q, kin = ev.Q, ev.kin
        n = len(Q)
        nv = kin.J.shape[2]
        torque, K = np.zeros((n, nv)), np.zeros((n, nv, nv))
        J, support = kin.J, self._support
        ref = self._reference(u)
        # Internal contraction forces at the joint frame origins (§2.5).
        P = self._control_points(kin)
        F_int = forces.contraction_force(P, ref.spacing, p.k_c)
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
        if p.k_posture > 0:  # the posture potential of §2.7, V = k/2 |q_des - q|^2
            torque += forces.posture_torque(Q, self.servo.desired_posture(ref.task.q), p.k_posture)
            K += p.k_posture * np.eye(Q.shape[1])[None]
        dQ = forces.joint_displacement(kin.M, K, torque, p.step, p.max_step)
        dQ = self.servo.project(kin, Q, u, ref.task, dQ, ev.world, ev.nearest, p)
        dQ[0] = dQ[-1] = 0.0  # start and goal are held
        return dQ
