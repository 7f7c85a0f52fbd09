"""Where the browser's camera starts: framing the scene's robot along its plan, and its obstacles.

One fixed view framed the shipped mobile-manipulator scenes (4-5 m across) and left a lab's
30 cm arm a speck in the middle of the grid. The view now looks at the centre of what the scene
holds, from the same direction, at a distance proportional to its size; it is set when a browser
connects and, for the browsers already open, when the scene or the robot changes (a switch of the
task mode or of the locked joints keeps the view the user has turned to).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from estrip_core import Robot
from estrip_core.kinematics import BatchKinematics
from estrip_core.plan import PlannedPath
from estrip_core.scene import Scene
from estrip_core.spines import world_ends

from .drawing import GIZMO_FLOOR

#: Unit vector from the target to the camera: from behind-left and above, as the crossing
#: scene's view always was (position (-1.4, -3.0, 2.6) looking at (1.7, 0.5, 0.3)).
VIEW_DIRECTION = np.array([-3.1, -3.5, 2.3]) / np.linalg.norm([-3.1, -3.5, 2.3])
#: Camera distance per metre of the scene's half-diagonal (that view: 5.2 m for 2.35 m).
DISTANCE_PER_RADIUS = 2.2
#: The closest view [m] (a scene of a single small body still shows its surroundings).
MIN_DISTANCE = 0.8
#: The smallest gizmo per metre of camera distance (the crossing scene's 0.5 m at 5.2 m).
GIZMO_PER_DISTANCE = 0.1
#: Configurations sampled along the plan for its extent (a turning arm sweeps beyond its ends).
SAMPLES = 16


@dataclass(frozen=True)
class Framing:
    """A camera placement [m]: where it is and the point it looks at."""

    position: tuple[float, float, float]
    look_at: tuple[float, float, float]


#: The view before any scene is shown (a browser opened while the first strip is prepared).
DEFAULT_FRAMING = Framing(position=(-1.4, -3.0, 2.6), look_at=(1.7, 0.5, 0.3))


def framing(scene: Scene, robot: Robot) -> Framing:
    """The view of ``scene`` run by ``robot``: its capsules along the plan (sampled) and its
    obstacles' centres, their bounding box's centre as the target, the distance
    ``DISTANCE_PER_RADIUS`` times its half-diagonal (at least ``MIN_DISTANCE``)."""
    Q = PlannedPath(robot, scene.path).at(np.linspace(0.0, 1.0, SAMPLES))  # by arc length
    kin = BatchKinematics(robot, len(Q)).compute(Q, jacobians=False)
    A, B = world_ends(robot.spines, kin.joint_pos, kin.joint_rot)
    r = np.asarray(robot.spines.radius, dtype=float)[None, :, None]
    points = [(e + sign * r).reshape(-1, 3) for e in (A, B) for sign in (-1.0, 1.0)]
    points.append(np.array([o.position for o in scene.obstacles], dtype=float).reshape(-1, 3))
    P = np.concatenate(points)
    P = P[np.isfinite(P).all(axis=1)]
    if len(P) == 0:
        return DEFAULT_FRAMING
    lo, hi = P.min(axis=0), P.max(axis=0)
    target = 0.5 * (lo + hi)
    distance = max(MIN_DISTANCE, DISTANCE_PER_RADIUS * 0.5 * float(np.linalg.norm(hi - lo)))
    position = target + distance * VIEW_DIRECTION
    return Framing(
        position=(float(position[0]), float(position[1]), float(position[2])),
        look_at=(float(target[0]), float(target[1]), float(target[2])),
    )


def gizmo_floor(view: Framing) -> float:
    """The smallest obstacle gizmo [m] for a scene seen from ``view``: the shipped scenes' 0.5 m,
    less where the camera is closer (a 0.5 m gizmo would cover a small arm's whole scene)."""
    distance = float(np.linalg.norm(np.subtract(view.position, view.look_at)))
    return min(GIZMO_FLOOR, GIZMO_PER_DISTANCE * distance)
