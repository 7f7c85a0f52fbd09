"""The planned path (paper §2.1): the collision-free joint-space path the strip starts from.

It is the user's plan, and it stays the reference of everything the strip keeps: the
contraction's spacing (§2.5), the desired posture (§2.7) and the task (§3). Configurations of
the strip sit on it by a path parameter ``u`` in [0, 1] (arc length in joint space, normalised).
"""

from __future__ import annotations

import numpy as np

from .errors import SceneError
from .robot import Robot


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
        u = np.clip(np.asarray(u, dtype=float), 0.0, 1.0)
        W = self.waypoints
        return np.stack([np.interp(u, self.knots, W[:, k]) for k in range(W.shape[1])], axis=1)

    @property
    def start(self) -> np.ndarray:
        return self.waypoints[0]

    @property
    def goal(self) -> np.ndarray:
        return self.waypoints[-1]
