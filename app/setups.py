"""What the loop runs, and how it is made: a scene's robot and strip, for the first scene and each switch.

Building a setup is slow (a robot load, a strip construction): the server builds the first one
before it listens, the panel's callbacks hand the later ones to the loop as build requests, which
run them on a worker thread.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

from estrip_core import (
    ElasticStrip,
    Obstacle,
    Robot,
    Scene,
    StripParams,
    TaskSpec,
    default_plan,
    load_robot,
    load_scene,
    shipped_scenes,
)

#: The scene ``estrip-app`` opens without ``--scene``.
DEFAULT_SCENE = "crossing"


@dataclass(frozen=True)
class Setup:
    """What the loop runs.

    Attributes:
        scene: the scene it came from (plan, n_configs, task; its obstacles and gains are the
            starting point the user then edits).
        robot: the loaded robot (shared, read-only).
        strip: the strip; only the loop thread touches it.
    """

    scene: Scene
    robot: Robot
    strip: ElasticStrip


def build_setup(scene: Scene) -> Setup:
    """Load the scene's robot and build its strip (slow: call off the loop).

    Raises:
        EstripError: the robot does not load or the plan does not fit it.
    """
    robot = load_robot(scene.robot)
    return Setup(scene=scene, robot=robot, strip=scene.make_strip(robot))


def scene_for_robot(name: str, scene: Scene, obstacles: tuple[Obstacle, ...], params: StripParams) -> Scene:
    """``scene`` moved to robot ``name`` with the world as it is now (for the robot dropdown)."""
    if name == scene.robot:
        return replace(scene, obstacles=obstacles, params=params)
    robot = load_robot(name)
    return replace(
        scene,
        robot=name,
        path=default_plan(robot),
        n_configs=max(scene.n_configs, 16),
        task=TaskSpec(),
        obstacles=obstacles,
        params=params,
        name=f"{scene.name}-{name}",
    )


def initial_scene(scene_file: str | Path | None, robot: str | None) -> Scene:
    """The scene to open: ``scene_file`` (None: the shipped :data:`DEFAULT_SCENE`), moved to
    ``robot`` when one is given. Raises EstripError for a bad file or robot."""
    scene = load_scene(scene_file if scene_file is not None else shipped_scenes()[DEFAULT_SCENE])
    if robot is not None and robot != scene.robot:
        scene = scene_for_robot(robot, scene, scene.obstacles, scene.params)
    return scene
