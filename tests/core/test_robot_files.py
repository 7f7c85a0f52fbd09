"""Robots from URDF/SRDF files written by the tests, their self-collision pairs, and bad files."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
import trimesh

from estrip_core import ElasticStrip, Obstacle, ObstacleSet, RobotError, default_plan, load_robot, robot_names
from estrip_core.robot import RobotSpec
from estrip_core.selfpairs import adjacent

from .judge import Judge
from .test_spines import _distance_to_segment, _surface_points


def _link(name: str, collision: str, visual: str | None = None) -> str:
    vis = f"<visual><geometry>{visual}</geometry></visual>" if visual else ""
    col = f"<collision><geometry>{collision}</geometry></collision>" if collision else ""
    return f'<link name="{name}">{vis}{col}<inertial><mass value="1"/><inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial></link>'  # noqa: E501


def _joint(name: str, parent: str, child: str, z: float, axis: str, kind: str = "revolute") -> str:
    limit = '<limit lower="-2.5" upper="2.5" effort="10" velocity="1"/>' if kind in ("revolute", "prismatic") else ""
    return (
        f'<joint name="{name}" type="{kind}"><parent link="{parent}"/><child link="{child}"/>'
        f'<origin xyz="0 0 {z}"/><axis xyz="{axis}"/>{limit}</joint>'
    )


def write_arm(directory: Path, *, joint2: str = "revolute", tool: bool = True, touching: bool = False) -> Path:
    """A three-joint arm: a box base, a cylinder, a link whose collision geometry is an STL mesh
    (relative path), a sphere, and a tool frame; its visual geometry another STL (package URI)."""
    meshes = directory / "my_arm" / "meshes"
    meshes.mkdir(parents=True, exist_ok=True)
    trimesh.creation.box((0.05, 0.06, 0.4), trimesh.transformations.translation_matrix((0, 0, 0.2))).export(
        meshes / "link2.stl"
    )
    trimesh.creation.icosphere(2, 0.1).export(meshes / "base_visual.stl")
    urdf = directory / "my_arm" / "arm.urdf"
    sphere_z = -0.72 if touching else 0.12  # touching: reaching back onto the base at q = 0
    parts = [
        _link(
            "base_link",
            '<box size="0.2 0.2 0.1"/>',
            '<mesh filename="package://my_arm/meshes/base_visual.stl"/>',
        ),
        _link("link1", '<cylinder radius="0.05" length="0.25"/>').replace(
            "<collision>", '<collision><origin xyz="0 0 0.15"/>'
        ),
        _link("link2", '<mesh filename="meshes/link2.stl"/>'),
        _link("link3", '<sphere radius="0.04"/>').replace("<collision>", f'<collision><origin xyz="0 0 {sphere_z}"/>'),
        _joint("joint1", "base_link", "link1", 0.05, "0 0 1"),
        _joint("joint2", "link1", "link2", 0.3, "0 1 0", joint2),
        _joint("joint3", "link2", "link3", 0.4, "0 1 0"),
    ]
    if tool:
        parts += [_link("tool", ""), _joint("tool_joint", "link3", "tool", 0.1, "0 0 1", "fixed")]
    urdf.write_text(f'<?xml version="1.0"?><robot name="my_arm">{"".join(parts)}</robot>')
    return urdf


def write_srdf(path: Path, disabled: list[tuple[str, str]]) -> Path:
    rows = "".join(f'<disable_collisions link1="{a}" link2="{b}" reason="Never"/>' for a, b in disabled)
    path.write_text(
        f'<?xml version="1.0"?><robot name="my_arm"><group_state name="home" group="arm">'
        f'<joint name="joint1" value="0.3"/><joint name="joint2" value="0.5"/><joint name="joint3" value="-0.4"/>'
        f"</group_state>{rows}</robot>"
    )
    return path


def _pairs(robot) -> set[frozenset[str]]:
    gm = robot.collision_model
    return {frozenset((gm.geometryObjects[p.first].name, gm.geometryObjects[p.second].name)) for p in gm.collisionPairs}


@pytest.fixture(scope="module")
def arm_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("robots")
    write_arm(d)
    return d


def test_a_urdf_robot_loads_with_its_geometry(arm_dir):
    robot = load_robot({"urdf": str(arm_dir / "my_arm" / "arm.urdf"), "tool": "tool"})
    assert robot.nq == 3 and robot.joint_names == ["joint1", "joint2", "joint3"]
    assert robot.collision_model.ngeoms == 4 and robot.tool_frame == "tool"
    assert robot.name == "arm" and robot.spec.urdf == str(arm_dir / "my_arm" / "arm.urdf")
    np.testing.assert_array_equal(robot.lower, [-2.5] * 3)
    assert callable(robot.visual)  # not read until it is drawn
    assert robot.visual_model.ngeoms == 1 and robot.visual_model is robot.visual_model


def test_load_robot_caches_both_forms_and_reads_an_edited_file_again(arm_dir):
    urdf = str(arm_dir / "my_arm" / "arm.urdf")
    a = load_robot({"urdf": urdf})
    assert load_robot(RobotSpec(urdf)) is a and load_robot({"urdf": urdf, "mobile": False}) is a
    assert load_robot("ur5") is load_robot("ur5")
    assert load_robot({"urdf": urdf, "tool": "tool"}) is not a
    assert a.tool_frame == "tool"  # the default: the model's last frame


def test_relative_paths_are_relative_to_the_working_directory_or_the_given_base(arm_dir, monkeypatch):
    monkeypatch.chdir(arm_dir)
    assert load_robot({"urdf": "my_arm/arm.urdf"}).spec.urdf == str(arm_dir / "my_arm" / "arm.urdf")
    spec = RobotSpec.from_mapping({"urdf": "arm.urdf"}, base_dir=arm_dir / "my_arm")
    assert spec.urdf == str(arm_dir / "my_arm" / "arm.urdf")
    assert RobotSpec.from_mapping(spec.to_dict()) == spec


def test_a_mobile_urdf_robot_stands_on_the_base(arm_dir):
    robot = load_robot({"urdf": str(arm_dir / "my_arm" / "arm.urdf"), "mobile": True})
    assert robot.mobile and robot.nq == 6 and robot.name == "mobile_arm"
    assert robot.joint_names[:3] == ["base_x", "base_y", "base_theta"]
    assert robot.collision_model.ngeoms == 5
    names = _pairs(robot)
    # The base's pairs: not with the arm's base (same joint) nor link1 (adjacent); with the rest.
    assert frozenset(("mobile_base_box", "link2_0")) in names
    assert not any("mobile_base_box" in p and ("base_link_0" in p or "link1_0" in p) for p in names)
    assert robot.visual_model.ngeoms == 2  # the base's box and the arm's mesh


def test_pairs_without_srdf_are_all_but_adjacent_bodies(arm_dir):
    robot = load_robot({"urdf": str(arm_dir / "my_arm" / "arm.urdf")})
    gm, model = robot.collision_model, robot.model
    expected = {
        frozenset((gm.geometryObjects[a].name, gm.geometryObjects[b].name))
        for a in range(gm.ngeoms)
        for b in range(a + 1, gm.ngeoms)
        if not adjacent(model, gm, a, b)
    }
    assert (
        _pairs(robot)
        == expected
        == {frozenset(p) for p in [("base_link_0", "link2_0"), ("base_link_0", "link3_0"), ("link1_0", "link3_0")]}
    )
    assert robot.self_pairs.source == "adjacency" and robot.self_pairs.count == 3


def test_srdf_pairs_are_honoured_and_its_posture_is_the_reference(arm_dir):
    srdf = write_srdf(arm_dir / "arm.srdf", [("link1", "link3"), ("base_link", "link1")])
    robot = load_robot({"urdf": str(arm_dir / "my_arm" / "arm.urdf"), "srdf": str(srdf)})
    pairs = _pairs(robot)
    assert frozenset(("link1_0", "link3_0")) not in pairs and frozenset(("base_link_0", "link1_0")) not in pairs
    # What the SRDF does not disable is checked, adjacent or not (the SRDF is the authority).
    assert frozenset(("link2_0", "link3_0")) in pairs and frozenset(("base_link_0", "link2_0")) in pairs
    assert robot.self_pairs.source == "srdf"
    np.testing.assert_allclose(robot.q_nominal, [0.3, 0.5, -0.4])


def test_pairs_touching_in_the_reference_posture_are_left_out(tmp_path):
    robot = load_robot({"urdf": str(write_arm(tmp_path, touching=True))})
    assert robot.self_pairs.touching == (("base_link_0", "link3_0"),)
    assert frozenset(("base_link_0", "link3_0")) not in _pairs(robot)


def test_spines_enclose_the_urdf_robots_geometry(arm_dir):
    rng = np.random.default_rng(0)
    robot = load_robot({"urdf": str(arm_dir / "my_arm" / "arm.urdf")})
    sp = robot.spines
    for k, geom in enumerate(robot.collision_model.geometryObjects):
        pts = _surface_points(geom, rng)
        in_joint = pts @ geom.placement.rotation.T + geom.placement.translation
        assert _distance_to_segment(in_joint, sp.a[k], sp.b[k]).max() <= sp.radius[k], geom.name
        assert sp.joint[k] == geom.parentJoint


def _strip_states(robot, obstacles, updates: int = 12):
    strip = ElasticStrip(robot, default_plan(robot), 16)
    world = ObstacleSet.from_obstacles(obstacles)
    return [strip.step(world) for _ in range(updates)], strip


def _near_the_sweep(robot) -> Obstacle:
    """A ball within the influence distance of the default plan's sweep but clear of it: the
    first of a few spots around the tool at mid-sweep from which the planned motion keeps 10 cm."""
    data = robot.model.createData()
    plan = default_plan(robot)
    pin.framesForwardKinematics(robot.model, data, plan.mean(axis=0))
    tool = data.oMf[robot.model.getFrameId(robot.tool_frame)].translation
    dense = plan[0] + np.linspace(0, 1, 40)[:, None] * (plan[1] - plan[0])
    for offset in ([0, 0, 0.25], [0, 0.3, 0], [0, -0.3, 0], [0.3, 0, 0], [-0.3, 0, 0], [0, 0, -0.25]):
        position = tool + np.array(offset)
        inflated = Obstacle("ball", "sphere", radius=0.16, position=position)
        if not any(Judge(robot, [inflated], self_collision=False).collides(q) for q in dense):
            return Obstacle("ball", "sphere", radius=0.06, position=position)
    raise AssertionError(f"no spot beside {robot.name}'s sweep")


ALL_ROBOTS = [*robot_names(), "my_arm", "mobile_my_arm"]


@pytest.mark.parametrize("name", ALL_ROBOTS)
def test_every_robot_is_usable_and_passes_the_judge_with_every_pair(name, arm_dir):
    """A default plan in an empty world and beside a ball: valid, and no valid strip collides
    under the judge checking every non-adjacent pair not touching at the start (the shared
    judge's --self-pairs all), whatever pairs the robot's model lists."""
    urdf = str(arm_dir / "my_arm" / "arm.urdf")
    robot = load_robot({"urdf": urdf, "mobile": name.startswith("mobile")} if "my_arm" in name else name)
    assert robot.self_pairs.count > 0  # no robot is silently unchecked
    for obstacles in ([], [_near_the_sweep(robot)]):
        states, strip = _strip_states(robot, obstacles)
        assert states[-1].valid, f"{name}: {states[-1].status}"
        judge = Judge(robot, obstacles, self_pairs="all", q_ref=default_plan(robot)[0])
        for st in states[::3]:
            if st.valid:
                assert not judge.strip_collides(st.configurations, samples=4), name


def test_estrip_robots_prints_each_robots_pair_count():
    out = subprocess.run([sys.executable, "-m", "estrip_core", "robots"], capture_output=True, text=True, check=True)
    rows = [line.split() for line in out.stdout.strip().splitlines()]
    assert [r[0] for r in rows] == robot_names()
    for r in rows:
        assert r[2:4] == ["self-collision", "pairs"] and int(r[1]) == load_robot(r[0]).self_pairs.count > 0
    z1 = next(line for line in out.stdout.splitlines() if line.startswith("z1"))
    assert "1 touching in the reference posture left out" in z1


# -- bad files -------------------------------------------------------------------------------------
def _bad(tmp_path: Path, case: str) -> tuple[dict, str]:
    """A robot mapping that must be refused, and a word its error names."""
    urdf = write_arm(tmp_path)
    text = urdf.read_text()
    if case == "missing urdf":
        return {"urdf": str(tmp_path / "nope.urdf")}, "nope.urdf"
    if case == "malformed xml":
        urdf.write_text(text[:-20])
        return {"urdf": str(urdf)}, "malformed XML"
    if case == "not a robot":
        urdf.write_text('<?xml version="1.0"?><model name="x"/>')
        return {"urdf": str(urdf)}, "<model>"
    if case == "urdfdom error":
        urdf.write_text(text.replace('<limit lower="-2.5" upper="2.5" effort="10" velocity="1"/>', "", 1))
        return {"urdf": str(urdf)}, "limits"
    if case == "missing collision mesh":
        (urdf.parent / "meshes" / "link2.stl").unlink()
        return {"urdf": str(urdf)}, "link2.stl"
    if case == "missing visual mesh":
        (urdf.parent / "meshes" / "base_visual.stl").unlink()
        return {"urdf": str(urdf)}, "base_visual.stl"
    if case == "no collision geometry":
        body = _link("a", "") + _link("b", "") + _joint("j", "a", "b", 0.1, "0 0 1")
        urdf.write_text(f'<?xml version="1.0"?><robot name="x">{body}</robot>')
        return {"urdf": str(urdf)}, "no collision geometry"
    if case == "continuous joint":
        urdf = write_arm(tmp_path, joint2="continuous")
        return {"urdf": str(urdf)}, "continuous"
    if case == "unknown tool":
        return {"urdf": str(urdf), "tool": "gripper"}, "gripper"
    if case == "srdf unknown link":
        return {"urdf": str(urdf), "srdf": str(write_srdf(tmp_path / "a.srdf", [("link1", "elbow")]))}, "elbow"
    if case == "srdf malformed":
        (tmp_path / "b.srdf").write_text("<robot><disable_collisions")
        return {"urdf": str(urdf), "srdf": str(tmp_path / "b.srdf")}, "b.srdf"
    if case == "unknown package":
        return {"urdf": "package://nowhere/arm.urdf"}, "nowhere"
    if case == "unknown key":
        return {"urdf": str(urdf), "colour": "red"}, "colour"
    if case == "wrong type":
        return {"urdf": str(urdf), "mobile": "yes"}, "robot.mobile"
    if case == "unknown locked joint":
        return {"urdf": str(urdf), "locked_joints": ["joint9"]}, "joint9"
    raise AssertionError(case)


BAD = [
    "missing urdf",
    "malformed xml",
    "not a robot",
    "urdfdom error",
    "missing collision mesh",
    "missing visual mesh",
    "no collision geometry",
    "continuous joint",
    "unknown tool",
    "srdf unknown link",
    "srdf malformed",
    "unknown package",
    "unknown key",
    "wrong type",
    "unknown locked joint",
]


@pytest.mark.parametrize("case", BAD)
def test_bad_robot_files_are_one_clear_line_and_exit_2(tmp_path, case):
    robot, needle = _bad(tmp_path, case)
    with pytest.raises(RobotError) as err:
        load_robot(robot)
    assert needle in str(err.value) and "\n" not in str(err.value)
    scene = tmp_path / "scene.json"
    scene.write_text(json.dumps({"robot": robot, "path": [[0, 0, 0], [1, 0, 0]], "duration": 0.04}))
    out = subprocess.run(
        [sys.executable, "-m", "estrip_core", "run", str(scene)], capture_output=True, text=True, cwd=tmp_path
    )
    assert out.returncode == 2, out.stdout + out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0] and "Traceback" not in out.stderr, out.stderr
