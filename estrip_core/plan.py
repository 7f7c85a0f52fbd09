"""The planned path (paper §2.1): the collision-free joint-space path the strip starts from.

It is the user's plan, and it stays the reference of everything the strip keeps: the
contraction's spacing (§2.5), the desired posture (§2.7) and the task (§3). Configurations of
the strip sit on it by a path parameter ``u`` in [0, 1] (arc length in joint space, normalised).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import SceneError
from .jit import jit
from .robot import Robot
from .status import RouteOrigin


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


@jit
def _at_kernel(u, knots, W, out):
    """out[i] = the path at parameter u[i] clipped to [0, 1] (NaN stays NaN): each joint as
    ``np.interp(u, knots, W[:, k])`` (numba's, which follows numpy's). One call, not one numpy
    interpolation per joint, a stack and a clip: 30 -> 2 us, and the strip asks its plan and
    its route for every new path parameter of an update in clutter."""
    v = np.empty(u.shape[0])
    for i in range(u.shape[0]):
        x = u[i]
        v[i] = 0.0 if x < 0.0 else (1.0 if x > 1.0 else x)
    for k in range(W.shape[1]):
        out[:, k] = np.interp(v, knots, W[:, k])


class PlannedPath:
    """A piecewise-linear joint-space path, by its normalised arc-length parameter.

    Args:
        robot: the robot it is planned for.
        waypoints: shape (K, nq), K >= 2, checked by :func:`check_path`.
    """

    def __init__(self, robot: Robot, waypoints: np.ndarray):
        self.waypoints = check_path(robot, waypoints)
        self.waypoints.setflags(write=False)
        seg = np.linalg.norm(np.diff(self.waypoints, axis=0), axis=1)
        cum = np.concatenate([[0.0], np.cumsum(seg)])
        self.length = float(cum[-1])
        """Joint-space length [m and rad together: the Euclidean norm over q]."""
        self.knots = cum / cum[-1] if cum[-1] > 0 else np.linspace(0.0, 1.0, len(self.waypoints))

    def at(self, u: np.ndarray) -> np.ndarray:
        """Configurations at parameters ``u`` (clipped to [0, 1]), shape (len(u), nq)."""
        u = np.ascontiguousarray(u, dtype=np.float64).reshape(-1)
        out = np.empty((len(u), self.waypoints.shape[1]))
        _at_kernel(u, self.knots, self.waypoints, out)
        return out

    @property
    def start(self) -> np.ndarray:
        return self.waypoints[0]

    @property
    def goal(self) -> np.ndarray:
        return self.waypoints[-1]


@dataclass(frozen=True)
class Route:
    """The joint-space path the strip currently follows, from the robot's configuration to the
    goal: the scene's plan at first, then whatever route the strip switched to (a planner's path,
    a shortcut of itself). Its own waypoints are the "initial, unmodified trajectory" of the
    contraction force (§2.5); each waypoint also has a parameter on the scene's plan, the
    reference of the posture and the task, which never changes.

    Attributes:
        path: the route's waypoints, by their own arc-length parameter r.
        u: the plan parameter of each waypoint, non-decreasing, shape (K,).
        origin: where it came from.
    """

    path: PlannedPath
    u: np.ndarray
    origin: RouteOrigin

    @staticmethod
    def of_plan(plan: PlannedPath) -> Route:
        """The plan itself (r and u coincide)."""
        return Route(plan, plan.knots.copy(), RouteOrigin.PLAN)

    def plan_parameter(self, r: np.ndarray) -> np.ndarray:
        """Plan parameters u of route parameters ``r``, shape (len(r),)."""
        return np.interp(r, self.path.knots, self.u)


def monotone(u: np.ndarray, start: float) -> np.ndarray:
    """``u`` made non-decreasing from ``start`` and ending at 1 (a projection onto the plan of a
    path that runs from the robot's parameter to the goal), shape of ``u``."""
    u = np.maximum.accumulate(np.clip(np.asarray(u, dtype=float), start, 1.0))
    u[0], u[-1] = start, 1.0
    return np.maximum.accumulate(u)


def nearest_parameters(points: np.ndarray, polyline: np.ndarray, knots: np.ndarray) -> np.ndarray:
    """For each point (k, f) the parameter of its nearest point on the polyline (K, f) whose
    vertices sit at parameters ``knots`` (K,), shape (k,); the first segment of several at the
    same distance.

    Compiled: a planner's path of ~50 configurations against the plan's 256 dense segments was
    2.7 ms of array temporaries in numpy, in the update that adopts the path."""
    P = np.ascontiguousarray(points, dtype=float)
    V = np.ascontiguousarray(polyline, dtype=float)
    return _nearest_parameters_kernel(P, V, np.ascontiguousarray(knots, dtype=float))


@jit
def _nearest_parameters_kernel(P: np.ndarray, V: np.ndarray, knots: np.ndarray) -> np.ndarray:
    k, f = P.shape
    out = np.empty(k)
    for p in range(k):
        best, best_u = np.inf, knots[0]
        for s in range(len(V) - 1):
            L2 = 0.0
            dot = 0.0
            for c in range(f):
                ab = V[s + 1, c] - V[s, c]
                L2 += ab * ab
                dot += (P[p, c] - V[s, c]) * ab
            t = min(max(dot / max(L2, 1e-18), 0.0), 1.0)
            d2 = 0.0
            for c in range(f):
                e = P[p, c] - (V[s, c] + t * (V[s + 1, c] - V[s, c]))
                d2 += e * e
            d = np.sqrt(d2)
            if d < best:
                best, best_u = d, knots[s] + t * (knots[s + 1] - knots[s])
        out[p] = best_u
    return out
