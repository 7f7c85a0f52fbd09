"""Elastic strips (Brock & Khatib): collision-free path modification for mobile manipulators.

A pure library: no UI, no threads, no sockets. Start with :func:`load_robot`,
:class:`ElasticStrip` and :func:`load_scene`.
"""

from .distance import point_clearance as point_clearance
from .distance import point_distances as point_distances
from .distance import segment_distances as segment_distances
from .errors import EstripError as EstripError
from .errors import ParameterError as ParameterError
from .errors import RobotError as RobotError
from .errors import SceneError as SceneError
from .hulls import ProtectiveHulls as ProtectiveHulls
from .obstacles import Obstacle as Obstacle
from .obstacles import ObstacleSet as ObstacleSet
from .params import StripParams as StripParams
from .robot import Robot as Robot
from .robot import load_robot as load_robot
from .robot import robot_names as robot_names
from .runner import run_scene as run_scene
from .scene import Scene as Scene
from .scene import load_scene as load_scene
from .scene import parse_scene as parse_scene
from .strip import ElasticStrip as ElasticStrip
from .strip import StripState as StripState
from .task import Task as Task

__version__ = "0.1.0"
