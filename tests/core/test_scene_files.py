"""Scenes that name files (meshes, point clouds, robots) and ``locked_joints``; the shipped ones
that use them, through the judge."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
import trimesh

from estrip_core import SceneError, load_robot, load_scene, parse_scene, run_scene
from estrip_core.robot import RobotSpec
from estrip_core.scene import shipped_scenes

from .judge import Judge
from .test_robot_files import write_arm

PLAN = [[0, 0, 0, 0, -1.2, 1.5, -0.3, 1.57, 0], [1, 0, 0, 0, -1.2, 1.5, -0.3, 1.57, 0]]


@pytest.fixture()
def layout(tmp_path):
    """A scene directory and an environment directory beside it, as static/ is laid out."""
    (tmp_path / "scenes").mkdir()
    env = tmp_path / "env"
    env.mkdir()
    trimesh.creation.box((0.4, 0.4, 0.8)).export(env / "box.stl")
    np.save(env / "cloud.npy", np.random.default_rng(0).normal(scale=0.1, size=(500, 3)))
    return tmp_path


def _scene(layout, **changes) -> dict:
    data = {
        "robot": "mobile_ur5",
        "path": PLAN,
        "n_configs": 8,
        "obstacles": [
            {"name": "box", "shape": "mesh", "file": "../env/box.stl", "scale": [1, 2, 1], "position": [0.5, 1.0, 0.4]},
            {"name": "cloud", "shape": "points", "file": "../env/cloud.npy", "radius": 0.01, "position": [0.5, -1, 1]},
            {
                "name": "few",
                "shape": "points",
                "points": [[0, 0, 0], [0.1, 0, 0]],
                "radius": 0.02,
                "position": [2, 1, 1],
            },
        ],
        "duration": 0.1,
        "dt": 0.02,
        "updates_per_step": 2,
    }
    data.update(changes)
    return data


def _write(layout, data) -> str:
    path = layout / "scenes" / "s.json"
    path.write_text(json.dumps(data))
    return str(path)


def test_files_are_relative_to_the_scene_and_round_trip(layout):
    scene = load_scene(_write(layout, _scene(layout)))
    box, cloud, few = scene.obstacles
    assert box.geometry.source == str((layout / "env" / "box.stl").resolve())
    np.testing.assert_allclose(box.geometry.vertices.max(axis=0), [0.2, 0.4, 0.4])  # scaled
    assert cloud.geometry.count == 500 and few.geometry.source == "inline" and few.radius == 0.02
    again = parse_scene(json.loads(json.dumps(scene.to_dict())), base_dir="/")
    assert [o.geometry.count for o in again.obstacles] == [12, 500, 2]
    np.testing.assert_array_equal(again.obstacles[0].scale, [1, 2, 1])


def test_a_scene_that_is_no_file_cannot_name_files(layout):
    data = _scene(layout)
    for k in range(2):
        with pytest.raises(SceneError, match=r"obstacles\[0\].file: only a scene read from a file"):
            parse_scene({**data, "obstacles": [data["obstacles"][k]]})
    with pytest.raises(SceneError, match="robot: only a scene read from a file"):
        parse_scene({**data, "obstacles": [], "robot": {"urdf": "/etc/passwd"}})
    assert parse_scene({**data, "obstacles": [data["obstacles"][2]]}).obstacles[0].geometry.count == 2  # inline


def _mesh(**keys) -> dict:
    return {"name": "m", "shape": "mesh", "file": "../env/box.stl", "position": [0, 0, 0], **keys}


def _points(**keys) -> dict:
    return {"name": "p", "shape": "points", "radius": 0.1, "position": [0, 0, 0], **keys}


BAD = {
    "mesh without file": ({"name": "m", "shape": "mesh", "position": [0, 0, 0]}, "lacks 'file'"),
    "mesh with a radius": (_mesh(radius=1), "radius"),
    "negative scale": (_mesh(scale=-1), "scale"),
    "two scales": (_mesh(scale=[1, 2]), "scale"),
    "missing mesh": (_mesh(file="../env/nope.stl"), "obstacles[0].file"),
    "points both": (_points(file="../env/cloud.npy", points=[[0, 0, 0]]), "exactly one"),
    "points neither": (_points(), "exactly one"),
    "points without radius": ({"name": "p", "shape": "points", "points": [[0, 0, 0]], "position": [0, 0, 0]}, "radius"),
    "bad inline point": (_points(points=[[0, 0]]), "points[0]"),
    "empty points": (_points(points=[]), "points"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_mesh_and_point_obstacles_name_the_key_and_exit_2(layout, case):
    obstacle, needle = BAD[case]
    path = _write(layout, _scene(layout, obstacles=[obstacle]))
    with pytest.raises(SceneError) as err:
        load_scene(path)
    assert needle in str(err.value)
    out = subprocess.run([sys.executable, "-m", "estrip_core", "run", path], capture_output=True, text=True)
    assert out.returncode == 2 and len(out.stderr.strip().splitlines()) == 1 and "Traceback" not in out.stderr


def test_locked_joints_from_the_scene_and_the_robot_mapping(layout):
    urdf = write_arm(layout / "env")
    robot = {"urdf": "../env/my_arm/arm.urdf", "locked_joints": ["joint3"]}
    scene = load_scene(
        _write(layout, _scene(layout, robot=robot, path=[[0, 0, 0], [1, 0, 0]], locked_joints=["joint1", "joint3"]))
    )
    assert scene.locked_joints == ("joint3", "joint1")
    assert isinstance(scene.robot, RobotSpec) and scene.robot.urdf == str(urdf.resolve())
    assert load_scene(_write(layout, _scene(layout, locked_joints=["base_x"]))).locked_joints == ("base_x",)
    with pytest.raises(SceneError, match="locked_joints: robot mobile_ur5 has no joint 'elbow'"):
        load_scene(_write(layout, _scene(layout, locked_joints=["elbow"])))
    with pytest.raises(SceneError, match="locked_joints must be a list"):
        load_scene(_write(layout, _scene(layout, locked_joints="base_x")))
    with pytest.raises(SceneError, match="robot.locked_joints"):
        load_scene(
            _write(layout, _scene(layout, robot={**robot, "locked_joints": ["joint7"]}, path=[[0, 0, 0], [1, 0, 0]]))
        )


def test_a_urdf_scene_runs_and_its_result_names_the_files(layout):
    write_arm(layout / "env")
    data = _scene(
        layout, robot={"urdf": "../env/my_arm/arm.urdf", "tool": "tool"}, path=[[-1, 0.3, 0.2], [1, 0.3, 0.2]]
    )
    path = _write(layout, data)
    out = subprocess.run(
        [sys.executable, "-m", "estrip_core", "run", path, "--out", str(layout / "r.json")],
        capture_output=True,
        text=True,
    )
    assert out.returncode == 0, out.stderr
    result = json.loads((layout / "r.json").read_text())
    assert result["robot"]["urdf"] == str((layout / "env" / "my_arm" / "arm.urdf").resolve())
    assert result["nq"] == 3 and result["summary"]["steps"] == 5


SHIPPED = {"workshop": "mesh", "point_cloud": "points", "so101_shelf": "urdf"}


@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_shipped_scenes_with_files_pass_the_judge(name):
    """Run to the end; every 10th step's strip is checked against the real geometry with every
    non-adjacent self pair (the shared judge's --self-pairs all)."""
    scene = load_scene(shipped_scenes()[name])
    kinds = {o.shape for o in scene.obstacles} | ({"urdf"} if isinstance(scene.robot, RobotSpec) else set())
    assert SHIPPED[name] in kinds
    result = run_scene(scene)
    robot = load_robot(scene.robot)
    judge = Judge(robot, list(scene.obstacles), self_pairs="all", q_ref=scene.path[0])
    steps = result["steps"]
    assert result["summary"]["valid_fraction"] >= 0.95
    for st in steps[::10]:
        if st["valid"]:
            judge.at_time(st["t"])
            assert not judge.strip_collides(np.array(st["configurations"]), samples=4), f"{name} at t={st['t']}"
    assert result["summary"]["min_clearance"] < scene.params.d0  # the obstacles are in play
