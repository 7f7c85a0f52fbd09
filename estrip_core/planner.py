"""The global planner the strip falls back on (paper §1): RRT-Connect in configuration space.

When no deformation of the strip can be certified (an obstacle blocks every one), the robot
holds and this planner searches a new path from its configuration to the goal around the
present obstacles. It is *incremental*: :meth:`RRTConnect.advance` works for a given time slice
and returns, so that the strip's updates go on between slices (the library stays thread-free).

A configuration is free when its spine capsules keep ``margin`` from every obstacle (what the
strip's certificate will need), the self-collision certificate finds no contact, and coal
finds no collision of the robot's real collision geometry (robot-obstacle and the model's own
pairs). Edges are checked densely: samples are spaced so that no point of a spine moves more
than ``margin / 2`` between two of them (the chain-length motion bound), so a free edge's
spines keep at least ``margin / 2``.
"""

from __future__ import annotations

import time

import coal
import numpy as np
import pinocchio as pin

from .distance import spine_distances
from .kinematics import BatchKinematics, MotionBound
from .obstacles import SHAPES, ObstacleSet
from .robot import BASE_JOINT_NAMES, Robot
from .selfcollision import SelfCollision
from .spines import world_ends
from .status import SearchStatus

PLANNING, FOUND, FAILED = SearchStatus.PLANNING, SearchStatus.FOUND, SearchStatus.FAILED

#: Finest edge sampling [m of spine motion], used when the margin is (nearly) zero.
MIN_RESOLUTION = 0.005


def coal_geometry(world: ObstacleSet, i: int) -> coal.CollisionGeometry:
    """The coal shape of obstacle ``i`` of ``world``."""
    shape = SHAPES[int(world.kind[i])]
    if shape == "sphere":
        return coal.Sphere(float(world.radius[i]))
    if shape == "box":
        return coal.Box(*(2.0 * world.half[i]))
    if shape == "capsule":
        return coal.Capsule(float(world.radius[i]), float(2.0 * world.half_length[i]))
    return coal.Cylinder(float(world.radius[i]), float(2.0 * world.half_length[i]))


class ConfigurationChecker:
    """Is a configuration, or a straight joint-space edge, free? (see the module docstring)

    Args:
        robot: the robot.
        world: the obstacles, fixed for this checker.
        margin: clearance the spines keep from obstacles [m].
    """

    def __init__(self, robot: Robot, world: ObstacleSet, margin: float, self_collision: SelfCollision | None = None):
        self.robot, self.world, self.margin = robot, world, float(margin)
        self.model = robot.model
        self.data = self.model.createData()
        gm = robot.collision_model.copy()  # keeps the robot's own collision pairs
        n_robot = gm.ngeoms
        for i in range(world.count):
            placement = pin.SE3(np.array(world.rot[i]), np.array(world.centre[i]))
            gid = gm.addGeometryObject(pin.GeometryObject(f"obstacle_{i}", 0, placement, coal_geometry(world, i)))
            for g in range(n_robot):
                gm.addCollisionPair(pin.CollisionPair(g, gid))
        self.gm, self.gd = gm, pin.GeometryData(gm)
        self._kin = BatchKinematics(robot, 64)
        self._self = self_collision if self_collision is not None else SelfCollision(robot)
        sp = robot.spines
        self._motion = MotionBound(robot, np.concatenate([sp.joint, sp.joint]), np.concatenate([sp.a, sp.b]))
        self.checks = 0  # configurations checked so far

    def _spine_ends(self, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        kin = self._kin.compute(Q, jacobians=False)
        return world_ends(self.robot.spines, kin.joint_pos, kin.joint_rot)

    def clearance(self, Q: np.ndarray) -> np.ndarray:
        """Smallest spine-obstacle clearance of each configuration [m], shape (k,)."""
        if self.world.count == 0:
            return np.full(len(Q), np.inf)
        A, B = self._spine_ends(Q)
        return spine_distances(A, B, self.robot.spines.radius, self.world, self.margin).nearest()

    def free(self, Q: np.ndarray) -> np.ndarray:
        """Whether each configuration of ``Q`` (k, nq) is free, shape (k,)."""
        Q = np.atleast_2d(Q)
        self.checks += len(Q)
        ok = self.clearance(Q) >= self.margin
        idx = np.flatnonzero(ok)
        if len(idx) and self._self.count:
            A, B = self._spine_ends(Q[idx])
            ok[idx] = self._self.distances(Q[idx], A, B).free()
        for i in np.flatnonzero(ok):  # the real collision geometry, with coal
            ok[i] = not pin.computeCollisions(self.model, self.data, self.gm, self.gd, Q[i], True)
        return ok

    def edge_samples(self, qa: np.ndarray, qb: np.ndarray) -> np.ndarray:
        """Configurations along the straight edge qa -> qb, dense enough for ``margin``, (k, nq)."""
        L = float(self._motion.arc_length((qb - qa)[None]).max())
        k = max(2, int(np.ceil(L / max(0.5 * self.margin, MIN_RESOLUTION))) + 1)
        s = np.linspace(0.0, 1.0, k)[:, None]
        return qa + s * (qb - qa)

    def edge_free(self, qa: np.ndarray, qb: np.ndarray) -> bool:
        """Whether the straight edge qa -> qb is free (its end qa is assumed checked)."""
        S = self.edge_samples(qa, qb)[1:]
        for chunk in np.array_split(S, max(1, len(S) // 32)):
            if not self.free(chunk).all():
                return False
        return True


class RRTConnect:
    """Incremental RRT-Connect (Kuffner & LaValle 2000) with shortcut smoothing.

    Args:
        robot: the robot.
        world: the obstacles to plan around (a snapshot).
        start, goal: configurations, shape (nq,).
        margin: spine clearance kept from obstacles [m] (reduced to half the start's or the
            goal's clearance when either is closer than that to an obstacle).
        budget: planning time before giving up [s].
        step: largest joint-space step of a tree extension (Euclidean over q).
        base_pad: the base samples x, y within this distance [m] of start and goal's box.
        joint_pad: other joints sample within this [rad or m] of start and goal's range.
        shortcuts: shortcut attempts once a path is found.
        seed: of the sampler (runs are reproducible).
        self_collision: the robot's self-collision certificate, to share (built when None).
    """

    def __init__(
        self,
        robot: Robot,
        world: ObstacleSet,
        start: np.ndarray,
        goal: np.ndarray,
        margin: float = 0.04,
        budget: float = 30.0,
        step: float = 0.3,
        base_pad: float = 2.5,
        joint_pad: float = 0.6,
        shortcuts: int = 80,
        seed: int = 0,
        self_collision: SelfCollision | None = None,
    ):
        self.start, self.goal = np.asarray(start, float).copy(), np.asarray(goal, float).copy()
        self.checker = ConfigurationChecker(robot, world, margin, self_collision)
        ends_clear = self.checker.clearance(np.stack([self.start, self.goal]))
        self.checker.margin = min(float(margin), 0.5 * max(float(ends_clear.min()), 0.0))
        self.budget, self.step, self.shortcuts = float(budget), float(step), int(shortcuts)
        self.rng = np.random.default_rng(seed)
        lo, hi = np.minimum(self.start, self.goal), np.maximum(self.start, self.goal)
        pad = np.full(robot.nq, float(joint_pad))
        for name in BASE_JOINT_NAMES[:2]:
            if robot.model.existJointName(name):
                pad[robot.model.joints[robot.model.getJointId(name)].idx_q] = base_pad
        self.lo = np.maximum(lo - pad, robot.lower)
        self.hi = np.minimum(hi + pad, robot.upper)
        self.trees = [[self.start], [self.goal]]
        self.parents: list[list[int]] = [[-1], [-1]]
        self.status = PLANNING
        self.reason = ""
        self.path: np.ndarray | None = None
        self.elapsed = 0.0  # planning time so far [s]
        self.time_to_path: float | None = None  # planning time until the trees connected [s]
        self._raw: np.ndarray | None = None
        self._shortcuts_left = self.shortcuts
        self._ends_checked = False
        self._slice_start = 0.0

    @property
    def nodes(self) -> int:
        """Nodes of both trees."""
        return len(self.trees[0]) + len(self.trees[1])

    def summary(self) -> dict:
        """Status and timings as a JSON-ready dict (planning time [s], to the first path and in all)."""
        return {
            "status": self.status,
            "reason": self.reason,
            "planning_s": round(self.elapsed, 4),
            "time_to_path_s": None if self.time_to_path is None else round(self.time_to_path, 4),
            "nodes": self.nodes,
            "configurations_checked": self.checker.checks,
            "waypoints": None if self.path is None else len(self.path),
        }

    def advance(self, budget: float) -> SearchStatus:
        """Plan for about ``budget`` seconds; returns ``"planning"``, ``"found"`` or ``"failed"``."""
        t0 = self._slice_start = time.perf_counter()
        if not self._ends_checked and self.status == PLANNING:
            self._check_ends()
        while self.status == PLANNING and time.perf_counter() - t0 < budget:
            if self._raw is None:
                self._grow()
            elif self._shortcuts_left > 0:
                self._shortcut()
            else:
                self.path = self._raw
                self.status = FOUND
        self.elapsed += time.perf_counter() - t0
        if self.status == PLANNING and self.elapsed > self.budget:
            self.status, self.reason = FAILED, f"no path within {self.budget:g} s ({self.nodes} nodes)"
        return self.status

    def _check_ends(self) -> None:
        self._ends_checked = True
        ends = self.checker.free(np.stack([self.start, self.goal]))
        if not ends[0]:
            self.status, self.reason = FAILED, "the start configuration is not free"
        elif not ends[1]:
            self.status, self.reason = FAILED, "the goal configuration is not free"

    # -- RRT-Connect -------------------------------------------------------------------------
    def _nearest(self, tree: list[np.ndarray], q: np.ndarray) -> int:
        return int(np.argmin(np.linalg.norm(np.asarray(tree) - q, axis=1)))

    def _extend(self, k: int, q: np.ndarray) -> tuple[str, int]:
        """One step of tree k toward q: ("reached" | "advanced" | "trapped", new node index)."""
        tree = self.trees[k]
        i = self._nearest(tree, q)
        d = q - tree[i]
        dist = float(np.linalg.norm(d))
        reached = dist <= self.step
        q_new = q if reached else tree[i] + d * (self.step / dist)
        if not self.checker.edge_free(tree[i], q_new):
            return "trapped", -1
        tree.append(q_new)
        self.parents[k].append(i)
        return ("reached" if reached else "advanced"), len(tree) - 1

    def _connect(self, k: int, q: np.ndarray) -> tuple[str, int]:
        """Extend tree k toward q until it reaches q or is trapped."""
        while True:
            res, idx = self._extend(k, q)
            if res != "advanced":
                return res, idx

    def _branch(self, k: int, idx: int) -> list[np.ndarray]:
        out = []
        while idx >= 0:
            out.append(self.trees[k][idx])
            idx = self.parents[k][idx]
        return out

    def _grow(self) -> None:
        a = len(self.trees[0]) > len(self.trees[1])  # grow the smaller tree
        q_rand = self.lo + self.rng.random(len(self.lo)) * (self.hi - self.lo)
        res, idx = self._extend(int(a), q_rand)
        if res == "trapped":
            return
        b = 1 - int(a)
        res_b, idx_b = self._connect(b, self.trees[int(a)][idx])
        if res_b != "reached":
            return
        from_a, from_b = self._branch(int(a), idx), self._branch(b, idx_b)
        path = from_a[::-1] + from_b[1:] if a == 0 else from_b[::-1] + from_a[1:]
        self._raw = np.asarray(path)
        self.time_to_path = self.elapsed + time.perf_counter() - self._slice_start

    # -- smoothing ---------------------------------------------------------------------------
    def _shortcut(self) -> None:
        self._shortcuts_left -= 1
        P = self._raw
        if len(P) <= 2:
            self._shortcuts_left = 0
            return
        i, j = sorted(self.rng.choice(len(P), size=2, replace=False))
        if j - i < 2:
            return
        if self.checker.edge_free(P[i], P[j]):
            self._raw = np.concatenate([P[: i + 1], P[j:]])
