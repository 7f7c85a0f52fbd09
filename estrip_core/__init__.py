"""Elastic strips (Brock & Khatib): collision-free path modification for mobile manipulators.

A pure library: no UI, no threads, no sockets. Start with :func:`load_robot`,
:class:`ElasticStrip` and :func:`load_scene`. What is listed in ``__all__`` is the public face
(the app imports only from it); the submodules hold the parts, for tests and the curious.
"""

from .errors import EstripError, ParameterError, RobotError, SceneError
from .meshes import load_mesh
from .obstacles import Obstacle, ObstacleSet
from .params import StripParams
from .plan import PlannedPath
from .results import (
    ResultError,
    ResultReplay,
    ResultStep,
    RunResult,
    decode_result,
    load_result,
    parse_result,
    shipped_results,
)
from .robot import Robot, RobotSpec, default_plan, load_robot, robot_names
from .runner import run_scene
from .scene import Scene, load_scene, parse_scene, shipped_scenes
from .status import PlannerStatus, RouteOrigin, Status
from .strip import ElasticStrip, StripState
from .task import TASK_MODES, Task, TaskMode, TaskSpec

__all__ = [
    "TASK_MODES",
    "ElasticStrip",
    "EstripError",
    "Obstacle",
    "ObstacleSet",
    "ParameterError",
    "PlannedPath",
    "PlannerStatus",
    "RouteOrigin",
    "ResultError",
    "ResultReplay",
    "ResultStep",
    "Robot",
    "RobotError",
    "RobotSpec",
    "RunResult",
    "Scene",
    "SceneError",
    "Status",
    "StripParams",
    "StripState",
    "Task",
    "TaskMode",
    "TaskSpec",
    "decode_result",
    "default_plan",
    "load_mesh",
    "load_result",
    "load_robot",
    "load_scene",
    "parse_result",
    "parse_scene",
    "robot_names",
    "run_scene",
    "shipped_results",
    "shipped_scenes",
]

__version__ = "0.1.0"
