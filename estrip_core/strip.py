"""The elastic strip (paper §2.4–2.6): a sequence of configurations deformed by forces and
kept certified by connected protective hulls.

One update (:meth:`ElasticStrip.step`) is the paper's loop: *evaluate* the forces on every
configuration (§2.5), *displace* the configurations through the dynamic model (§2.6, Eq. (3),
or the task's null space, §3), *certify* the deformed strip (§2.4; midpoints inserted where hulls
are disconnected), *remove* redundant configurations, and *report* a frozen :class:`StripState`.
Around that loop: the replanning supervisor (:mod:`estrip_core.supervisor`) repairs a strip that
cannot be certified, and candidate routes (:mod:`estrip_core.routes`) replace it when they are
certified and cheaper. The task servo (:mod:`estrip_core.task`) and the certificate
(:mod:`estrip_core.certificate`) are objects of their own.

The strip follows a *route* (:class:`~estrip_core.plan.Route`): the scene's plan at first. Each
configuration sits on it by a route parameter r, and the route maps r to a parameter u on the
scene's plan, which stays the reference of the posture and the task whatever route is followed.

Only the owner of an :class:`ElasticStrip` calls :meth:`ElasticStrip.step`; what it returns, a
frozen :class:`StripState` with read-only arrays, is the only thing that should cross a thread.
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass, field, replace
from functools import cached_property

import numpy as np
import pinocchio as pin

from . import forces
from . import planner as planning
from .certificate import Certificate, Certifier
from .distance import SpineDistances, nearest_obstacle, spine_distances
from .errors import SceneError
from .hulls import Bubbles, LazyBubbles
from .joints import locked_mask
from .kinematics import BatchKinematics, KinematicsBatch, support_matrix
from .obstacles import ObstacleSet
from .params import StripParams
from .plan import PlannedPath, Route, monotone
from .robot import Robot
from .routes import (
    Candidate,
    RouteCredit,
    back_to_plan,
    cheaper,
    length,
    off_route,
    route_cost,
    shortcut_pairs,
    shortest_chain,
)
from .selfcollision import SelfCollision
from .spines import world_points
from .status import PlannerStatus, RouteOrigin, SearchStatus, Status
from .supervisor import ReplanSupervisor
from .task import TASK_REFERENCE_FIELDS, Task, TaskReference, make_servo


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
        bubbles: the protective hulls' bubbles (computed when first read: an update needs none).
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
        replans: re-initialisations of the strip from a planner's path so far.
        planner: ``"idle"``, ``"planning"``, ``"failed"`` (no plan within the budget; the robot
            holds) or ``"replanned"`` (this update re-initialised the strip).
        route: where the route the strip follows came from: ``"plan"`` (the scene's),
            ``"planner"`` or ``"shortcut"`` (see :mod:`estrip_core.routes`).
        switches: switches to a cheaper candidate route so far (the robot never moves on one).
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
    bubbles: Bubbles | LazyBubbles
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
    route: RouteOrigin = RouteOrigin.PLAN
    switches: int = 0

    @property
    def n_configs(self) -> int:
        return len(self.configurations)


#: A configuration keeps its inertia until it has moved this much in some joint [rad or m].
INERTIA_TOLERANCE = 0.05

#: Fraction of an uncertifiable deformation step tried before the previous strip is kept.
BACKTRACK = 0.1

#: Updates between looks at the candidate routes while the strip is certified.
ROUTE_EVERY = 4

#: Largest joint offset [m or rad] of a strip still "on" its plan route (no return to the plan is tried).
ON_PLAN = 0.01

#: Updates before a configuration whose removal failed is tried again; doubled after each
#: further failure in a row, up to ``REMOVAL_RETRY * 2**REMOVAL_BACKOFF`` updates.
REMOVAL_RETRY = 8
#: Doublings of the wait after failed removals in a row (8 -> 16 -> 32 -> 64 updates).
REMOVAL_BACKOFF = 3

#: Rounds of putting back the configurations around failing pairs (a partial deformation).
PARTIAL_ROUNDS = 2

#: How a configuration's trust (the fraction of its displacement it takes) falls when a partial
#: deformation puts it back, and grows again when it moves certified; below the least value it is
#: 0 (the configuration stays put) until it is tried again, every TRUST_RETRY updates.
TRUST_FALL, TRUST_GROWTH, TRUST_LEAST, TRUST_RETRY = 0.5, 1.25, 1.0 / 32.0, 16

#: Planner paths kept as candidate routes.
KEPT_PATHS = 3

#: After a background search finds nothing, the next waits this many updates.
EXPLORE_BACKOFF = 200

#: Longest slice of a background search in one update [s].
EXPLORE_SLICE = 0.002

#: Samples per iteration of a background search (an iteration is the least it does per slice).
EXPLORE_BATCH = 4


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


def _merge_rows(n: int, kept: np.ndarray, kept_rows: np.ndarray, fresh: np.ndarray, fresh_rows: np.ndarray):
    """The n rows of an array whose rows ``kept`` are ``kept_rows`` and rows ``fresh`` are
    ``fresh_rows`` (leading axis)."""
    out = np.empty((n, *kept_rows.shape[1:]), dtype=kept_rows.dtype)
    out[kept], out[fresh] = kept_rows, fresh_rows
    return out


def _finite_world(world: ObstacleSet) -> bool:
    return world.finite  # every pose and dimension


@dataclass(frozen=True)
class _Reference:
    """The planned path and the route at the strip's parameters (internal)."""

    spacing: np.ndarray  # (n-1, J) d_j^i of the unmodified trajectory (the route) [m]
    task: TaskReference  # planned configurations (n, nq) and the planned task there
    u: np.ndarray  # (n,) the configurations' plan parameters
    posture: np.ndarray  # (n, nq) where the posture potential pulls (§2.7), before the task's posture


@dataclass(frozen=True)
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

    # Cached (an evaluation is never changed once made): the report, the candidate routes and
    # the task servo each read them in every update.
    @cached_property
    def min_clearance(self) -> float:
        return float(self.clearance.min()) if self.clearance is not None and self.clearance.size else float("inf")

    @cached_property
    def nearest(self) -> np.ndarray | None:
        """Each configuration's smallest spine clearance [m], shape (n,), or None without obstacles."""
        if self.clearance is None:
            return None
        out = self.clearance.min(axis=(1, 2))
        out.setflags(write=False)  # shared by its readers
        return out


class ElasticStrip:
    """An elastic strip for a robot along a planned joint-space path.

    Args:
        robot: the robot (``load_robot``).
        path: joint-space waypoints of the planned, collision-free path, shape (K, nq), K >= 2.
        n_configs: number of configurations sampled on the path initially.
        params: gains and limits; by default ``StripParams(min_configs=n_configs)``.
        task: the task the strip keeps (a :class:`Task`, a mode name, or None for ``free``).
        locked_joints: names of joints held at their planned values, never moved in any mode or
            replan; None: the robot's gripper joints (fingers), an empty list: none.
        swept_hulls: let the swept hulls of :mod:`estrip_core.swept` certify the motions of the
            strip and of its planner where the first-order test refuses them (opt-in for now: far
            fewer configurations near obstacles and faster recovery, see the README).
    """

    def __init__(
        self,
        robot: Robot,
        path: np.ndarray,
        n_configs: int = 24,
        params: StripParams | None = None,
        task: Task | str | None = None,
        locked_joints: list[str] | tuple[str, ...] | None = None,
        swept_hulls: bool = False,
    ):
        self.plan = PlannedPath(robot, path)
        if n_configs < 2:
            raise SceneError(f"n_configs must be >= 2, got {n_configs}")
        self.robot = robot
        self.params = params if params is not None else StripParams(min_configs=n_configs)
        self.task = task if isinstance(task, Task) else Task.build(robot, task or "free")
        self.n_initial = int(n_configs)
        self.locked = locked_mask(robot, self.plan.waypoints, locked_joints)
        """Joints that never move, shape (nq,) bool."""
        model = robot.model
        self.certifier = Certifier(robot, capacity=max(2 * n_configs, 16), swept=swept_hulls)
        self._plan_kin = BatchKinematics(robot, capacity=max(2 * n_configs, 16))
        self._support = support_matrix(model)
        sp = robot.spines
        self._spine_joint = sp.joint
        self._radius = sp.radius
        self._extra_joint, self._extra_local = _rotation_witnesses(robot)
        self._control_joint = np.concatenate([np.arange(1, model.njoints), self._extra_joint]).astype(np.int64)
        self._control_local = np.concatenate([np.zeros((model.njoints - 1, 3)), self._extra_local])  # origins: 0
        self._lower, self._upper = robot.lower, robot.upper
        self.servo = make_servo(robot, self.task, self.plan, self.locked)
        self.supervisor = ReplanSupervisor(self._search)
        A_plan, B_plan = self.certifier.spine_ends(self._plan_kin.compute(self.plan.at(np.linspace(0, 1, 64)), False))
        # Link-link repulsion acts on pairs whose capsules are apart along the whole plan, and
        # only once they come closer than they are there: the plan itself feels no force.
        plan_clear = self._self.capsule_distances(A_plan, B_plan)[0].min(axis=0) if self._self.count else np.zeros(0)
        self._repel = plan_clear > 0.0
        self._self_d0_cap = np.where(self._repel, plan_clear, 0.0)
        self.reset()

    @property
    def _self(self) -> SelfCollision:
        return self.certifier.self_collision

    @property
    def path(self) -> np.ndarray:
        """The planned path's waypoints, shape (K, nq)."""
        return self.plan.waypoints

    def plan_at(self, u: np.ndarray) -> np.ndarray:
        """Configurations of the planned path at parameters ``u`` in [0, 1], shape (len(u), nq)."""
        return self.plan.at(u)

    def reset(self) -> None:
        """Back to the planned path, sampled with the initial number of configurations."""
        r = np.linspace(0.0, 1.0, self.n_initial)
        self._follow(Route.of_plan(self.plan), self.plan.at(r), r)
        self.supervisor.reset()
        self.switches = 0
        """Switches to a cheaper candidate route so far."""
        self.credit = RouteCredit(self.params.route_share)
        self._paths: deque[np.ndarray] = deque(maxlen=KEPT_PATHS)  # planner paths, candidate routes
        self._turn = 0  # the next kind of candidate to check
        self._route_tick = 0  # updates since the candidates were last looked at
        self._pushed = False  # an obstacle came within d0 of the strip since it last snapped to the plan
        self._explorer: planning.RRTConnect | None = None
        self._explore_wait = 0
        self._last_update_s = 0.0

    def _follow(self, route: Route, Q: np.ndarray, r: np.ndarray, cert: Certificate | None = None) -> None:
        """Make ``Q`` (n, nq) at route parameters ``r`` (n,) the strip, on ``route``."""
        self.route = route
        self._Q, self._r = Q, r
        self._removable = np.full(len(Q), -(10**9))  # the update from which each may be removed
        self._failed = np.zeros(len(Q), dtype=np.int64)  # its failed removal tests in a row
        self._removal_world: tuple[str, ...] = ()  # the obstacles' names when those failed
        self._removal_reset = -REMOVAL_RETRY  # the update of the last retry for other obstacles
        self._updates = 0
        self._eval: _Evaluation | None = None
        self._cert: Certificate | None = cert  # the last adopted certificate (its exact distances anchor the next)
        self._connected: np.ndarray | None = None if cert is None else cert.connected  # its pairs
        self._valid = False  # whether the current strip was certified by the last update
        self._colliding = False  # whether a configuration of it collided (last update)
        self._trust = np.ones(len(Q))  # fraction of its displacement each configuration takes
        self._M_cache: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None  # (r, where computed, A(q))
        # (route, parameters' bytes, reference, parameters, its rows: _reference_rows)
        self._ref_cache: tuple[Route, bytes, _Reference, np.ndarray, tuple[np.ndarray, ...]] | None = None
        if route.origin == RouteOrigin.PLAN and route.path is self.plan:
            self.servo.reset(route.plan_parameter(r))

    @property
    def _u(self) -> np.ndarray:
        """The configurations' plan parameters, shape (n,)."""
        return self._reference(self._r).u

    def _reference(self, r: np.ndarray) -> _Reference:
        """The plan and the route at route parameters ``r`` (n,): spacing, posture and task.

        Cached, and computed only for the parameters the last one did not have: every row is
        a function of its own parameter alone (the spacing, of consecutive rows' control
        points), and in clutter an update inserts or removes a few configurations in most
        updates, which made every row's plan kinematics be computed again."""
        key = r.tobytes()
        cache = self._ref_cache
        if cache is not None and cache[0] is self.route and cache[1] == key:
            return cache[2]
        keep = np.zeros(len(r), dtype=bool)
        if cache is not None and cache[0] is self.route:
            r0 = cache[3]
            old = np.minimum(np.searchsorted(r0, r), len(r0) - 1)  # both increasing
            keep = r0[old] == r
        if not keep.any():
            rows = self._reference_rows(r)
        else:
            kept, fresh = np.flatnonzero(keep), np.flatnonzero(~keep)
            prev = tuple(x[old[kept]] for x in cache[4])  # type: ignore[index]  # a cache when keep.any()
            if len(fresh):
                new = self._reference_rows(r[fresh])
                prev = tuple(_merge_rows(len(r), kept, a, fresh, b) for a, b in zip(prev, new, strict=True))
            rows = prev
        u, posture, points, *task = rows
        ref = _Reference(forces.plan_spacing(points), TaskReference(*task), u, posture)
        self._ref_cache = (self.route, key, ref, r.copy(), rows)
        return ref

    def _reference_rows(self, r: np.ndarray) -> tuple[np.ndarray, ...]:
        """For route parameters ``r`` (k,), one row each: the plan parameters (k,), the posture
        (k, nq), the route's control points (k, J, 3), from which the spacing comes, then the
        planned task's fields (:data:`~estrip_core.task.TASK_REFERENCE_FIELDS`)."""
        u = self.route.plan_parameter(r)
        q = self.plan.at(u)
        on_plan = self.route.path is self.plan
        kin = self._plan_kin.compute(q, jacobians=False) if on_plan or self.servo.keeps_task else None
        task = self.servo.reference(q, kin)  # free of a task, the servo reads no kinematics
        posture = q
        if not on_plan:
            q_route = self.route.path.at(r)
            kin = self._plan_kin.compute(q_route, jacobians=False)
            if not self.servo.keeps_task:  # free of a task, the strip keeps its own route's shape
                posture = q_route
        assert kin is not None
        return (u, posture, self._control_points(kin), *(getattr(task, f) for f in TASK_REFERENCE_FIELDS))

    def _plan_spacing(self, r: np.ndarray) -> np.ndarray:
        """d_j^i of the unmodified trajectory (the route) for the current configurations (§2.5), (n-1, J)."""
        return self._reference(r).spacing

    # -- replanning (paper §1) and alternative routes --------------------------------------
    @property
    def replans(self) -> int:
        """Strips re-initialised from a planner's path so far."""
        return self.supervisor.replans

    @property
    def replan_failures(self) -> int:
        """Planning attempts that found nothing within their budget."""
        return self.supervisor.failures

    @property
    def plan_log(self) -> list[dict]:
        """One summary per finished planning attempt (timings), the last ``supervisor.LOG_LENGTH``."""
        return list(self.supervisor.log)

    def _search(self, world: ObstacleSet, p: StripParams, seed: int) -> planning.RRTConnect:
        """A planner for the strip as it stands: its certified parts before the first and after
        the last disconnected pair root the two trees, the stretch between seeds the samples."""
        Q = self._Q
        bad = np.flatnonzero(~self._connected) if self._connected is not None else np.arange(len(Q) - 1)
        first, last = (int(bad[0]), int(bad[-1])) if len(bad) else (0, len(Q) - 2)
        anchors = None
        if self._cert is not None and len(self._cert.Q) == len(Q):
            a = self._cert.self_distance.anchors
            anchors = (a.take(np.arange(first + 1)), a.take(np.arange(last + 1, len(Q))))
        return planning.RRTConnect(
            self.certifier,
            world,
            None,
            None,
            p,
            start_chain=Q[: first + 1],
            goal_chain=Q[last + 1 :],
            seeds=Q[first + 1 : last + 1] if last > first else Q,
            locked=self.locked,
            seed=seed,
            anchors=anchors,
            # Free of a task, the first path is followed at once, as it is: the strip shortens
            # it (its contraction, and its shortcut route among its candidates). A shortcut
            # round after it (49 pairs, 60-70 ms of certificates in clutter) was handed to the
            # strip as a route later: on the reaction bench it won 9 switches in 3200 frames, and
            # its slices raised the reaction's p90 while spread over the updates (see the
            # README). With a task the path is shortened first, as its projection onto the task
            # needs the final path.
            shortcuts=3 if self.servo.keeps_task else 0,
        )

    def replan(self, world: ObstacleSet, params: StripParams | None = None) -> bool:
        """Start the planner now, from the robot's configuration to the goal around ``world``.

        For a user's "replan": the strip keeps updating while the planner works in slices inside
        :meth:`step`, and follows its path when one is found (``replans`` counts it). Unlike the
        automatic fallback, a requested plan is not cancelled when the strip is certified
        meanwhile. Returns False (and changes nothing) when a planner is already running.
        """
        p = params if params is not None else self.params
        return self.supervisor.request(world, p)

    def _planner_route(self, path: np.ndarray) -> Route:
        """A planner's path (from the robot's configuration to the goal) as a route, its
        configurations placed on the plan by the task's features (the task stays the plan's)."""
        keep = np.concatenate([[True], np.any(np.diff(path, axis=0) != 0.0, axis=1)])
        path = path[keep]
        u = self.servo.plan_parameters(path, float(self._u[0]))
        return Route(PlannedPath(self.robot, path), u, RouteOrigin.PLANNER)

    def _adopt_path(self, path: np.ndarray, world: ObstacleSet, p: StripParams) -> None:
        """Follow a planner's path (K, nq), certified in the world it was planned in.

        The planner samples joint space, so with a task its path's frame wanders off the plan
        (30 cm for an arm that ducks under a ball). Its configurations are first projected onto
        the task where the null space allows (:meth:`TaskServo.project`: task-constrained
        sampling, the projection after the search); the projected path is followed if it is
        certified in ``world``, else the path as it is (the servo then pulls it back, and the
        configurations off the task say ``task_suspended``)."""
        route = self._planner_route(path)
        taken = self._projected_route(route, world, p) if self.servo.keeps_task else None
        if taken is None:
            self._paths.append(route.path.waypoints)
            self._follow(route, route.path.waypoints.copy(), route.path.knots.copy())
        else:
            projected, cert = taken
            self._paths.append(projected.path.waypoints)
            self._follow(projected, cert.Q, cert.u, cert)

    def _projected_route(self, route: Route, world: ObstacleSet, p: StripParams) -> tuple[Route, Certificate] | None:
        """``route`` with its inner waypoints projected onto the task (those the projection brings
        within ``task_tolerance`` of it and keeps ``replan_margin`` clear of ``world``), certified
        in ``world``; None if none moves or the certificate fails."""
        W = route.path.waypoints
        if len(W) < 3:
            return None
        P, e_pos = self.servo.project(W[1:-1], route.u[1:-1])
        on = e_pos <= p.task_tolerance
        if on.any():
            on[on] = self.certifier.clearance(P[on], world, p.replan_margin) >= p.replan_margin
        if not on.any():
            return None
        Q = W.copy()
        Q[1:-1][on] = P[on]
        projected = self._planner_route(Q)
        found = self._certified_candidate(projected, projected.path.knots, world, p)
        return None if found is None else (projected, found.certificate)

    def _alternatives(self, cert: Certificate, world: ObstacleSet, p: StripParams) -> Certificate:
        """Check one candidate route (in turn: a shortcut of the strip, the plan re-anchored at
        the robot, the planner's paths, a background search) within the credit; switch to it
        when it is certified in ``world`` and cheaper by the hysteresis (see :mod:`routes`)."""
        if p.route_share <= 0.0 or np.array_equal(cert.Q[0], cert.Q[-1]):  # off, or at the goal
            return cert
        self.credit.share = p.route_share
        if self._eval is not None and self._eval.min_clearance < p.d0:
            self._pushed = True
        # A certified strip looks at its candidates every ROUTE_EVERY updates (even the cheap
        # pre-checks cost ~0.15 ms, a fifth of an update; a switch a few milliseconds later
        # changes nothing a user sees); an uncertified one every update.
        self._route_tick += 1
        if cert.valid and self._route_tick < ROUTE_EVERY:
            return cert
        self._route_tick = 0
        # The pre-checks compare lengths with the strip's cost as the last evaluation had it
        # (one update old, no distances computed for it); a switch compares the real costs.
        span = np.inf
        if cert.valid:
            ev = self._eval
            span = length(cert.Q)
            if ev is not None and ev.clearance is not None and len(ev.Q) > 1:
                span = max(span, route_cost(ev.Q, nearest_obstacle(ev.clearance), ev.d0))
        # In turn; a background search only when no other kind is due this update.
        kinds = ("plan", "shortcut", *(f"path{k}" for k in range(len(self._paths))))
        order = [kinds[(self._turn + k) % len(kinds)] for k in range(len(kinds))] + ["explore"]
        for k, kind in enumerate(order):
            if not self._worth(kind, cert, span, p) or not self.credit.affordable():
                continue
            self._turn = (self._turn + min(k, len(kinds) - 1) + 1) % len(kinds)
            t0 = time.perf_counter()
            found = self._candidate(kind, cert, world, p)
            accept = False
            if found is not None:
                active, clear = self._cost(cert, world, p) if cert.valid else (np.inf, -np.inf)
                cost, found_clear = self._cost(found.certificate, world, p)
                found = replace(found, cost=cost)
                # Never closer to the obstacles than the strip is, or than d0: a route the
                # repulsion would push away from at once is no better than the detour it made;
                # the plan, once clear of every obstacle's influence (see routes.py).
                least = p.d0 if found.route.origin == RouteOrigin.PLAN else min(p.d0, clear)
                if found.route.origin == RouteOrigin.PLAN:
                    # On the plan's route already, the strip snaps back from a detour only once
                    # per obstacle's visit (see _worth): a strip that its own forces (contraction,
                    # self-repulsion, posture) hold a little off the plan would otherwise be
                    # snapped back and drift off again, over and over.
                    pays = back_to_plan(cost, active, p.route_hysteresis)
                else:
                    pays = cheaper(cost, active, p.route_hysteresis, p.route_gain)
                # (anything certified beats a strip that is not)
                accept = pays and (found_clear >= least or not cert.valid)
            self.credit.spend(time.perf_counter() - t0)
            if found is not None and accept:
                self.switches += 1
                self._pushed = False
                self._follow(found.route, found.certificate.Q, found.certificate.u, found.certificate)
                return found.certificate
            break
        return cert

    def _cost(self, cert: Certificate, world: ObstacleSet, p: StripParams) -> tuple[float, float]:
        """The route cost (:func:`routes.route_cost`) of ``cert``'s configurations in ``world``
        and their smallest clearance [m] (exact up to d0)."""
        if world.count == 0:
            return length(cert.Q), np.inf
        caps = self._capsules(cert, world, p)
        if caps is None:
            caps = spine_distances(cert.A, cert.B, self._radius, world, p.d0, self._known(cert, world))
        d = nearest_obstacle(caps.clearance)  # (n, S)
        return route_cost(cert.Q, d, p.d0), float(d.min())

    @staticmethod
    def _capsules(cert: Certificate, world: ObstacleSet, p: StripParams) -> SpineDistances | None:
        """``cert``'s spine capsule distances in ``world`` when they are exact up to d0 (what the
        forces and route costs need), else None."""
        margin = cert.hulls.capsule_margin
        if margin is None or margin < p.d0 or cert.hulls.obstacles is not world:
            return None
        return cert.hulls.capsules()

    @staticmethod
    def _known(cert: Certificate, world: ObstacleSet) -> np.ndarray | None:
        """Lower bounds on ``cert``'s spine capsules' clearances in ``world`` from the bubbles its
        certificate computed (:meth:`ProtectiveHulls.clearance_bound`), (n, S) [m]; None when
        its hulls are of another world. Forces and route costs need exact distances only up
        to d0 (a cost clips at d0), so capsules known to be farther are not resolved."""
        return cert.hulls.clearance_bound() if cert.hulls.obstacles is world else None

    def _worth(self, kind: str, cert: Certificate, active: float, p: StripParams) -> bool:
        """Whether a candidate of this kind could pay at all (cheap: ``active`` is the strip's
        cost as last evaluated, and candidates are compared by their lengths, which their costs
        are at least)."""
        q0, goal = cert.Q[0], cert.Q[-1]
        if kind == "shortcut":  # free mode only: a joint-space shortcut does not keep a task between configurations
            return (
                not self.servo.keeps_task
                and cert.valid
                and len(cert.Q) > 2
                and cheaper(float(np.linalg.norm(goal - q0)), active, p.route_hysteresis, p.route_gain)
            )
        if kind == "plan":
            plan = length(self._plan_route(cert).path.waypoints)
            if self.route.origin == RouteOrigin.PLAN and not (
                self._pushed and off_route(cert.Q, self.route.path.waypoints) >= ON_PLAN
            ):  # on it: only from a detour an obstacle pushed it into (once per push, see above)
                return False
            return back_to_plan(plan, active, p.route_hysteresis)
        if kind.startswith("path") or kind == "explore":  # free-space paths: they would not keep a task
            if self.servo.keeps_task:
                return False
        if kind == "explore":
            straight = float(np.linalg.norm(goal - q0))
            wanted = cert.valid and p.explore_ratio > 0 and active > p.explore_ratio * max(straight, 1e-9)
            if not wanted:
                self._explorer = None  # no longer needed: the strip is short, or invalid (the supervisor's)
                return False
            if self._explorer is None and self._explore_wait > 0:
                self._explore_wait -= 1
                return False
            return True
        return True

    def _plan_route(self, cert: Certificate) -> Route:
        """The scene's plan from the robot's configuration on (re-anchored when the robot is off it)."""
        u0 = float(self.route.plan_parameter(cert.u[:1])[0])
        q0 = cert.Q[0]
        if u0 <= 0.0 and np.array_equal(q0, self.plan.start):
            return Route.of_plan(self.plan)
        knots = self.plan.knots
        after = knots > u0
        after[-1] = True  # the goal, also where the robot's route maps it to the plan's end
        W = np.concatenate([q0[None], self.plan.waypoints[after]])
        u = np.concatenate([[u0], knots[after]])
        keep = np.concatenate([[True], np.any(np.diff(W, axis=0) != 0.0, axis=1)])
        return Route(PlannedPath(self.robot, W[keep]), monotone(u[keep], u0), RouteOrigin.PLAN)

    def _candidate(self, kind: str, cert: Certificate, world: ObstacleSet, p: StripParams) -> Candidate | None:
        if kind == "shortcut":
            return self._shortcut(cert, world, p)
        if kind == "plan":
            route = self._plan_route(cert)
            r = np.linspace(0.0, 1.0, max(2, int(round(self.n_initial * (1.0 - float(route.u[0]))))))
            # A certified strip returns to the plan only once it is clear (the cheap test first).
            if cert.valid and self.certifier.clearance(route.path.at(r), world, p.d0).min() < p.d0:
                return None
            return self._certified_candidate(route, r, world, p)
        if kind == "explore":
            return self._explore(cert, world, p)
        W = self._paths[int(kind[4:])]
        q0 = cert.Q[0]
        nearest = int(np.argmin(np.linalg.norm(W - q0, axis=1)))
        route = self._planner_route(
            np.concatenate([q0[None], W[nearest + 1 :]]) if nearest + 1 < len(W) else np.stack([q0, W[-1]])
        )
        return self._certified_candidate(route, route.path.knots, world, p)

    def _certified_candidate(self, route: Route, r: np.ndarray, world: ObstacleSet, p: StripParams) -> Candidate | None:
        """The configurations of ``route`` at ``r``, certified in ``world`` (midpoints inserted), or None."""
        onto = lambda Q, rr: self.servo.onto_task(Q, route.plan_parameter(rr))  # noqa: E731
        cert = self.certifier.certify(route.path.at(r), r, world, p, onto_task=onto)
        if not cert.valid:
            return None
        return Candidate(route, cert, length(cert.Q))

    def _shortcut(self, cert: Certificate, world: ObstacleSet, p: StripParams) -> Candidate | None:
        """The strip with runs of configurations dropped where the hulls certify the shortcut
        (the shortest chain over the certified jumps), resampled to keep ``min_configs``."""
        n = len(cert.Q)
        i, j = shortcut_pairs(n)
        ok = self.certifier.connected(cert, i, j)
        if not ok.any():
            return None
        keep = shortest_chain(n, i, j, ok, cert.Q)
        if len(keep) == n:
            return None
        u = self.route.plan_parameter(cert.u[keep])
        route = Route(PlannedPath(self.robot, cert.Q[keep]), monotone(u, float(u[0])), RouteOrigin.SHORTCUT)
        floor = max(p.min_configs, 2)
        if len(keep) >= floor:  # each kept pair certified above, or before as a consecutive one
            short = cert.take(keep, np.ones(len(keep) - 1, dtype=bool))
            return Candidate(route, replace(short, u=route.path.knots.copy()), length(short.Q))
        # Configurations on the shortcut's own motions, certified afresh (a part of a certified
        # motion is free, and the finer pairs certify at least as easily).
        return self._certified_candidate(route, np.linspace(0.0, 1.0, floor), world, p)

    def _explore(self, cert: Certificate, world: ObstacleSet, p: StripParams) -> Candidate | None:
        """A background search for another route (teb's other topologies), funded by the credit."""
        if self._explorer is None:
            self._explorer = planning.RRTConnect(
                self.certifier,
                world,
                cert.Q[0],
                cert.Q[-1],
                p,
                locked=self.locked,
                seed=self.switches + len(self._paths),
                batch=EXPLORE_BATCH,
            )
        status = self._explorer.advance(min(max(self.credit.credit, 1e-4), EXPLORE_SLICE))
        if status == SearchStatus.PLANNING:
            return None
        if status == SearchStatus.FOUND and self._explorer.path is not None:
            self._paths.append(self._explorer.path)
        else:
            self._explore_wait = EXPLORE_BACKOFF
        self._explorer = None
        return None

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
        Q, r = self._Q, self._r
        seg = np.linalg.norm(Q[1] - Q[0])
        if seg <= distance:  # reach the next configuration and drop the one left behind
            keep = np.arange(1, len(Q))
            if len(keep) < 2:  # the goal: the strip is [goal, goal]
                keep = np.array([1, 1])
            self._drop(keep)
        else:
            s = distance / seg
            self._Q = Q.copy()
            self._r = r.copy()
            self._Q[0] = Q[0] + s * (Q[1] - Q[0])
            self._r[0] = r[0] + s * (r[1] - r[0])
            self._eval = None
        return self.robot_q

    def _drop(self, keep: np.ndarray) -> None:
        """Keep only the configurations ``keep`` (increasing indices)."""
        self._Q, self._r = self._Q[keep], self._r[keep]
        self._removable, self._trust = self._removable[keep], self._trust[keep]
        self._failed = self._failed[keep]
        self._eval, self._connected = None, None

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
        uncertified updates the planner starts and gets ``replan_slice`` of time in each later
        update until the strip follows its path. A candidate route certified in this world and
        cheaper by the hysteresis replaces the strip (the robot's configuration stays). Never
        raises for a bad world: an uncertifiable strip is a status, not an exception.
        """
        t0 = time.perf_counter()
        p = params if params is not None else self.params
        if not _finite_world(world):
            self._valid = False
            return self._uncertified_state(t0)
        self.credit.earn(self._last_update_s)
        path = self.supervisor.advance(p)
        if path is not None:
            self._adopt_path(path, world, p)
        offer = self.supervisor.take_offer()
        if offer is not None:  # the path followed, shortened: a candidate route
            self._paths.append(offer)
        ev = self._evaluation(world, p)
        dQ = self._displacement(ev, self._r, p)
        cert, held = self._certified_step(dQ, world, p)
        cert, removals = self._remove_redundant(cert, p)
        cert = self._alternatives(cert, world, p)
        state = self._report(cert, held, removals, world, p, t0)
        self._last_update_s = time.perf_counter() - t0
        return state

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
        """The certificate of the deformed strip; else of the deformation where it connects; else
        of a tenth of the step; else of the previous strip (then ``held``); the deformed one,
        uncertified, when none is certified.

        The second is the paper's own order (§2.6: each configuration is altered in turn and
        kept only where its hulls still connect to its neighbours'): the configurations around
        the pairs that fail go back to where they were, a few rounds, and the rest moves on, so
        a strip that is blocked in one place keeps deforming everywhere else."""
        Q, r = self._Q, self._r
        if self._colliding:
            # A configuration collides: nothing certified to hold, and the strip deforms at full
            # speed to get clear (the fallbacks below keep a certified strip certified; on a
            # colliding one they only slowed its way out: colliding configurations put back,
            # steps shrinking every update).
            cert = self._certify(np.clip(Q + dQ, self._lower, self._upper), r, world, p)
            return cert, False
        # Each configuration takes the fraction of its displacement it has earned: one that a
        # partial deformation put back takes less next time (a trust region per configuration),
        # rather than trying the same failing deformation every update.
        if self._updates % TRUST_RETRY == 0:
            self._trust = np.maximum(self._trust, TRUST_LEAST)
        dQ = dQ * self._trust[:, None]
        moved = np.clip(Q + dQ, self._lower, self._upper)
        cert = self._certify(moved, r, world, p)
        if cert.valid:
            self._trust = np.minimum(self._trust * TRUST_GROWTH, 1.0)  # a still configuration stays still
            return cert, False
        if cert.colliding and self._cert is None and not self.certifier.configurations_free(Q, world)[0].all():
            # A strip never certified (a fresh plan, a route taken as it is) that runs through an
            # obstacle is a colliding strip, as above: every fallback below starts from it, none
            # certifies it (4-5 ms of certificates on a 24-configuration strip in clutter).
            return cert, False
        step = moved.copy()
        base = cert.before_insertions()  # the certificate of ``step`` as it now stands, without insertions
        ok = base.connected
        reverted = np.zeros(len(Q), dtype=bool)
        last: Certificate | None = None
        for _ in range(PARTIAL_ROUNDS):
            bad = np.flatnonzero(~ok)
            if len(bad) == 0:
                break
            revert = np.unique(np.concatenate([bad, bad + 1]))
            changed = revert[np.any(step[revert] != Q[revert], axis=1)]
            if len(changed) == 0:
                break  # what fails does not move: reverting more would not help
            step[revert] = Q[revert]
            reverted[revert] = True
            # Only the configurations put back and their pairs are certified again: the rest of
            # the strip did not change (the same answers as certifying all of it afresh).
            last = base = self.certifier.recertify(base, step, changed, world, prior=self._cert)
            ok = last.connected
        if not np.array_equal(step, Q):
            # Every pair connected without insertions: that certificate is the one insertions
            # would give (none would be made); else certify again, inserting where needed.
            partial = last if last is not None and last.valid else self._certify(step, r, world, p)
            if partial.valid:
                self._trust = np.where(
                    reverted,
                    np.maximum(self._trust * TRUST_FALL, TRUST_LEAST),
                    np.minimum(self._trust * TRUST_GROWTH, 1.0),
                )
                return partial, False
        self._trust = np.maximum(self._trust * TRUST_FALL, TRUST_LEAST)
        shorter = self._certify(np.clip(Q + BACKTRACK * dQ, self._lower, self._upper), r, world, p)
        if shorter.valid:
            return shorter, False
        previous = self._certify(Q, r, world, p)
        if previous.valid:
            return previous, True
        return cert, False

    def _onto_task(self, Q: np.ndarray, r: np.ndarray) -> np.ndarray:
        return self.servo.onto_task(Q, self.route.plan_parameter(r))

    def _certify(self, Q: np.ndarray, r: np.ndarray, world: ObstacleSet, p: StripParams) -> Certificate:
        return self.certifier.certify(Q, r, world, p, onto_task=self._onto_task, prior=self._cert)

    def _report(
        self, cert: Certificate, held: bool, removals: int, world: ObstacleSet, p: StripParams, t0: float
    ) -> StripState:
        """Adopt ``cert``'s strip, evaluate it for the next update's forces, and say how it stands."""
        self._Q, self._r, self._cert, self._connected = cert.Q, cert.u, cert, cert.connected
        kin = cert.kin
        if kin.M is None:  # (dataclasses.replace costs ~5 us)
            kin = KinematicsBatch(kin.joint_pos, kin.joint_rot, kin.J, self._inertia(cert.Q, cert.u))
        self._eval = self._evaluate(
            self._Q,
            world,
            p,
            kin=kin,
            self_terms=cert.self_distance.capsule,
            ends=(cert.A, cert.B),
            capsules=self._capsules(cert, world, p),
            known=self._known(cert, world),
        )
        valid = cert.valid
        self._valid = valid
        self._colliding = cert.colliding and not valid
        self.supervisor.watch(valid, world, p, colliding=self._colliding)
        ev = self._eval
        ref = self._reference(self._r)
        task = self.servo.report(ev.kin, ev.Q, ref.u, ref.task, p)
        if not valid:
            status = Status.REPLANNING if self.supervisor.running else Status.INVALID
        else:
            status = Status.TASK_SUSPENDED if task.suspended.any() else Status.VALID
        return StripState(
            configurations=_frozen(self._Q),
            path_parameter=_frozen(ref.u),
            connected=_frozen(cert.connected),
            valid=valid,
            status=status,
            min_clearance=ev.min_clearance,
            joint_positions=_frozen(ev.kin.joint_pos[:, 1:]),
            spine_a=_frozen(cert.A),
            spine_b=_frozen(cert.B),
            bubbles=cert.hulls.lazy_bubbles(),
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
            route=self.route.origin,
            switches=self.switches,
        )

    # -- batched geometry -------------------------------------------------------------------
    def _control_points(self, kin: KinematicsBatch) -> np.ndarray:
        """Control points of §2.5: joint frame origins, plus witnesses of rotations that move
        no origin (see :func:`_rotation_witnesses`), shape (n, njoints - 1 + E, 3)."""
        return world_points(kin.joint_pos, kin.joint_rot, self._control_joint, self._control_local)

    def _evaluate(
        self,
        Q: np.ndarray,
        world: ObstacleSet,
        p: StripParams,
        kin: KinematicsBatch | None = None,
        reuse: _Evaluation | None = None,
        self_terms: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
        ends: tuple[np.ndarray, np.ndarray] | None = None,
        capsules: SpineDistances | None = None,
        known: np.ndarray | None = None,
    ) -> _Evaluation:
        """Kinematics, inertia, obstacle and self distances of strip Q in ``world``.

        ``kin``: Q's kinematics with Jacobians, already computed (by the certificate); ``reuse``:
        an evaluation of the same Q in another world, whose Q-only terms are kept. Either saves
        a kinematics pass per update. ``self_terms``: Q's capsule self-distances, likewise, and
        ``ends`` its spine ends, and ``capsules`` its spine capsules' distances in ``world``,
        exact up to d0 at least (the certificate's); else ``known``, lower bounds on them
        (n, S) (:meth:`_known`): a capsule known to be beyond d0 is not resolved.
        """
        batch = self.certifier.kin
        if reuse is not None:
            kin = reuse.kin
        elif kin is None or kin.J is None:
            kin = batch.compute(Q, jacobians=True, inertia=True)
        elif kin.M is None:
            kin = KinematicsBatch(kin.joint_pos, kin.joint_rot, kin.J, batch.inertia(Q))
        A, B = ends if ends is not None else self.certifier.spine_ends(kin)
        if reuse is not None:
            self_d, self_pa, self_pb = reuse.self_d, reuse.self_pa, reuse.self_pb
        elif self_terms is not None:
            self_d, self_pa, self_pb = self_terms
        else:
            self_d, self_pa, self_pb = self._self.capsule_distances(A, B)
        if world.count == 0:
            return _Evaluation(Q, world, p.d0, kin, None, None, None, self_d, self_pa, self_pb)
        # Forces need exact distances only inside d0; farther pairs get a cheap lower bound.
        d = capsules if capsules is not None else spine_distances(A, B, self._radius, world, p.d0, known)
        return _Evaluation(Q, world, p.d0, kin, d.clearance, d.normal, d.point, self_d, self_pa, self_pb)

    def _inertia(self, Q: np.ndarray, r: np.ndarray) -> np.ndarray:
        """The joint-space inertia A(q) of configurations Q at route parameters r, (n, nv, nv):
        a configuration that has moved less than ``INERTIA_TOLERANCE`` in every joint since its
        inertia was computed keeps it (A only shapes the deformation's dynamics, §2.6; the
        certificate does not depend on it, and a task's null space is exact for any A)."""
        if self._M_cache is not None:
            r0, Q0, M0 = self._M_cache
            if len(r0) == len(r) and np.array_equal(r0, r) and np.abs(Q - Q0).max() <= INERTIA_TOLERANCE:
                return M0  # the same rows, none moved far (most updates): nothing to gather
        fresh = np.ones(len(Q), dtype=bool)
        where = Q.copy()  # the configuration each row's inertia was computed at
        M = None
        if self._M_cache is not None:
            old = np.minimum(np.searchsorted(r0, r), len(r0) - 1)
            same = (r0[old] == r) & (np.abs(Q - Q0[old]).max(axis=1) <= INERTIA_TOLERANCE)
            M = np.empty((len(Q), *M0.shape[1:]))
            M[same], where[same] = M0[old[same]], Q0[old[same]]
            fresh = ~same
        if M is None:
            M = self.certifier.kin.inertia(Q)
        elif fresh.any():
            M[fresh] = self.certifier.kin.inertia(Q[fresh])
        M.setflags(write=False)  # shared by the updates that keep it
        self._M_cache = (r.copy(), where, M)
        return M

    def _remove_redundant(self, cert: Certificate, p: StripParams) -> tuple[Certificate, int]:
        """Drop configurations whose neighbours' hulls are connected (§2.6); returns the
        certificate of what is kept and how many were removed.

        Configurations inserted less than ``p.removal_delay`` updates ago stay, so that a pair
        at the edge of connectedness does not make the strip insert and remove every update.
        One whose removal failed is tried again ``REMOVAL_RETRY`` updates later, not every
        update (in clutter most fail, and the test of a pair twice as long is the costly one),
        and twice as late after each further failure in a row, up to ``REMOVAL_BACKOFF``
        doublings: the configurations inserted where an obstacle stays near the strip (a shelf
        the arm sweeps past) are needed for as long as it stays, and testing each of them every
        eighth update cost a tenth of so101_shelf's updates. When the obstacle leaves, they go
        within ``REMOVAL_RETRY * 2**REMOVAL_BACKOFF`` updates; when the world's obstacles change
        (one added or taken away), every configuration kept so is tried again at once, at most
        once every ``REMOVAL_RETRY`` updates (a feed whose obstacles come and go every update
        tests no more often than the fixed wait did).
        Removal is local (the merged pair is certified), so it runs on invalid strips too and
        keeps the configurations inserted around a blocked spot from piling up.
        """
        self._updates += 1
        old = np.minimum(np.searchsorted(self._r, cert.u), len(self._r) - 1)  # both increasing
        same = self._r[old] == cert.u
        removable = np.where(same, self._removable[old], self._updates + p.removal_delay)
        failed = np.where(same, self._failed[old], 0)
        self._trust = np.where(same, self._trust[old], 1.0)  # a midpoint starts trusted
        n = len(cert.Q)
        names = cert.hulls.obstacles.names
        if names != self._removal_world and self._updates >= self._removal_reset + REMOVAL_RETRY:
            self._removal_world, self._removal_reset = names, self._updates  # other obstacles: retry those kept
            removable = np.where(failed > 0, np.minimum(removable, self._updates), removable)
            failed = np.zeros_like(failed)
        self._removable, self._failed = removable, failed
        floor = max(p.min_configs, 2)
        if n <= floor:
            return cert, 0
        mid = np.flatnonzero(removable[1:-1] <= self._updates) + 1
        if len(mid) == 0:
            return cert, 0
        ok = self.certifier.connected(cert, mid - 1, mid + 1, p.removal_margin)
        kept = mid[~ok]
        removable[kept] = self._updates + (REMOVAL_RETRY << np.minimum(failed[kept], REMOVAL_BACKOFF))
        failed[kept] += 1
        failed[mid[ok]] = 0  # removable now (kept only where a neighbour went): no longer in a row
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
        self._removable, self._failed = removable[idx], failed[idx]
        self._trust = self._trust[idx]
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
            route=self.route.origin,
            switches=self.switches,
        )

    def certify(self, world: ObstacleSet) -> np.ndarray:
        """Connectedness of each consecutive pair of the current strip in ``world``, (n-1,) bool.

        Nothing is inserted or moved: this is the certificate of the strip as it stands.
        """
        p = self.params.replace(insert_rounds=0)
        return self._certify(self._Q, self._r, world, p).connected.copy()

    def _tension(self, n: int, p: StripParams) -> float:
        """The gain of the joint-space tension (:func:`forces.chord_points`) for a strip of n
        configurations: ``k_tension`` free of a task; none with one, whose servo holds the frame
        on the plan and the posture in the null space, where a tension fights the task."""
        return 0.0 if self.servo.keeps_task or n < 3 else p.k_tension

    def _displacement(self, ev: _Evaluation, r: np.ndarray, p: StripParams) -> np.ndarray:
        """Joint displacement of every configuration under all forces (§2.5-2.6), (n, nq).

        Every force is a row: an application point, a unit direction, a magnitude and a
        stiffness; compiled loops map them all to torques (Eq. (3)) and stiffness. The task
        servo then makes the displacement task-consistent (§3; the free servo only holds the
        locked joints).
        """
        Q, kin = ev.Q, ev.kin
        n = len(Q)
        J, support = kin.J, self._support
        assert J is not None  # the evaluation computes the Jacobians
        nv = J.shape[2]
        torque, K = np.zeros((n, nv)), np.zeros((n, nv, nv))
        ref = self._reference(r)
        # Internal contraction forces at the joint frame origins (§2.5).
        P = self._control_points(kin)
        forces.add_contraction_forces(torque, K, J, support, P, self._control_joint, ref.spacing, p.k_c)
        # External repulsive forces at each spine's closest point to each obstacle (§2.5).
        if ev.clearance is not None and ev.point is not None and ev.normal is not None:
            rows = (ev.point.reshape(n, -1, 3), ev.normal.reshape(n, -1, 3), ev.clearance.reshape(n, -1))
            joints = np.repeat(self._spine_joint, ev.clearance.shape[2])
            forces.add_repulsion(torque, K, J, support, *rows, joints, p.k_r, p.d0)
        # Link-link repulsion between the robot's own collision pairs, for the pairs whose
        # capsules are apart along the whole plan (the others touch by construction).
        if self._self.count:
            d0 = np.where(self._repel, np.minimum(p.d0_self, self._self_d0_cap), -np.inf)
            a, b = self._spine_joint[self._self.pairs[:, 0]], self._spine_joint[self._self.pairs[:, 1]]
            forces.add_self_repulsion(torque, K, J, support, ev.self_pa, ev.self_pb, ev.self_d, a, b, p.k_r, d0)
        # The joint-limit potential, the posture potential of §2.7 (V = k/2 |q_des - q|^2) and
        # the joint-space tension toward the chord points, then the step through the dynamic
        # model, in one compiled call.
        dQ = forces.potentials_and_step(
            Q, self._lower, self._upper, p.k_limit, p.limit_margin, self.servo.desired_posture(ref.posture),
            p.k_posture, kin.M, K, torque, p.step, p.max_step, self._tension(n, p),
        )  # fmt: skip
        dQ = self.servo.task_consistent(kin, Q, ref.u, ref.task, dQ, ev.world, ev.nearest, p)
        dQ[0] = dQ[-1] = 0.0  # start and goal are held
        return dQ
