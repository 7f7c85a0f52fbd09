"""What the loop runs, and how it is made: a scene's robot and strip, for the first scene and each
switch, and the obstacles the panel adds.

Building a setup is slow (a robot load, a strip construction): the server builds the first one
before it listens, the panel's callbacks hand the later ones to the loop as build requests, which
run them on a worker thread. Files are only ever the operator's (``--scene``, ``--robot``) or
shipped ones, chosen by name: nothing here takes a path from a client.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from estrip_core import (
    ElasticStrip,
    Obstacle,
    ObstacleSet,
    Robot,
    RobotSpec,
    Scene,
    SceneError,
    StripParams,
    TaskSpec,
    default_plan,
    load_mesh,
    load_robot,
    load_scene,
    shipped_scenes,
)
from estrip_core.hulls import ProtectiveHulls

#: The scene ``estrip-app`` opens without ``--scene``.
DEFAULT_SCENE = "crossing"

#: Mesh files of the shipped environments the panel offers (``.ply`` may be a point cloud: not offered).
MESH_SUFFIXES = (".stl", ".obj", ".glb")

#: Gap between an added obstacle and the strip's joint frames [m] (about d0: it bends the strip a
#: little, and no body starts inside it).
BESIDE = 0.4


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
    strip = scene.make_strip(robot)
    _load_display_kernels(strip, robot, scene)
    return Setup(scene=scene, robot=robot, strip=strip)


def _load_display_kernels(strip: ElasticStrip, robot: Robot, scene: Scene) -> None:
    """Load (on a fresh install: compile) the kernels of the bubbles the display draws, now,
    while the page says "preparing". A strip state computes its bubbles when first read, in the
    publisher's thread: on a fresh install the first drawing then waited seconds for them after
    the status already said the strip was certified."""
    A, B = strip.spine_ends()
    ProtectiveHulls(A, B, robot.spines.radius, ObstacleSet.from_obstacles(scene.obstacles)).bubbles()


def robot_label(robot: str | RobotSpec) -> str:
    """What the robot dropdown and the status call a scene's robot: its name, or a file robot's
    label (the URDF's stem, ``mobile_`` first for a mobile one)."""
    return robot if isinstance(robot, str) else robot.label


def scene_for_robot(
    robot: str | RobotSpec, scene: Scene, obstacles: tuple[Obstacle, ...], params: StripParams
) -> Scene:
    """``scene`` moved to ``robot`` (a name or a file robot) with the world as it is now (for the
    robot dropdown and ``--robot``): the robot's default plan (``default_plan``), a free task and
    the file robot's own locked joints (the scene's name another robot's joints)."""
    if robot == scene.robot:
        return replace(scene, obstacles=obstacles, params=params)
    loaded = load_robot(robot)
    return replace(
        scene,
        robot=robot,
        path=default_plan(loaded),
        n_configs=max(scene.n_configs, 16),
        task=TaskSpec(),
        obstacles=obstacles,
        params=params,
        name=f"{scene.name}-{robot_label(robot)}",
        locked_joints=robot.locked_joints if isinstance(robot, RobotSpec) else (),
    )


def initial_scene(scene_file: str | Path | None, robot: str | RobotSpec | None) -> Scene:
    """The scene to open: ``scene_file`` (None: the shipped :data:`DEFAULT_SCENE`), moved to
    ``robot`` when one is given. Raises EstripError for a bad file or robot."""
    scene = load_scene(scene_file if scene_file is not None else shipped_scenes()[DEFAULT_SCENE])
    if robot is not None and robot != scene.robot:
        scene = scene_for_robot(robot, scene, scene.obstacles, scene.params)
    return scene


def shipped_meshes() -> dict[str, Path]:
    """The meshes of the shipped environments by name (the file's stem): the mesh files in the
    ``environments`` folder beside the shipped scenes (which name them as ``../environments/...``,
    in the source tree and in an installed wheel alike)."""
    scenes = shipped_scenes()
    if not scenes:
        return {}
    folder = next(iter(scenes.values())).parent.parent / "environments"
    return {p.stem: p for p in sorted(folder.glob("*")) if p.suffix.lower() in MESH_SUFFIXES}


def new_obstacle(kind: str, name: str, joint_positions: np.ndarray | None) -> Obstacle:
    """An obstacle the panel adds, placed relative to the strip.

    A sphere or a box goes above the middle of the strip, beside it (dragging it down bends the
    strip); a shipped mesh (``kind`` a name of :func:`shipped_meshes`) stands on the floor
    (z = 0) beside the strip, ``BESIDE`` beyond its joint frames in +y.

    Args:
        kind: ``"sphere"``, ``"box"`` or a shipped mesh's name.
        name: the new obstacle's name.
        joint_positions: the strip's joint frames, (n, J, 3) [m]; None: around the origin.

    Raises:
        SceneError: an unknown kind, or a mesh file that does not read.
    """
    jp = np.zeros((1, 3)) if joint_positions is None else np.asarray(joint_positions, float).reshape(-1, 3)
    centre = jp.mean(axis=0)
    if kind == "sphere":
        return Obstacle(name=name, shape="sphere", radius=0.15, position=centre + [0.0, 0.9, 0.3])
    if kind == "box":
        return Obstacle(name=name, shape="box", size=np.array([0.3, 0.3, 0.3]), position=centre + [0.0, 0.9, 0.3])
    meshes = shipped_meshes()
    if kind not in meshes:
        raise SceneError(f"no shipped mesh named {kind!r} (the shipped ones: {', '.join(meshes) or 'none'})")
    geometry = load_mesh(meshes[kind])
    lo, hi = geometry.vertices.min(axis=0), geometry.vertices.max(axis=0)
    x = centre[0] - (lo[0] + hi[0]) / 2
    y = jp[:, 1].max() + BESIDE - lo[1]
    return Obstacle(name=name, shape="mesh", position=np.array([x, y, -lo[2]]), geometry=geometry)
