"""Locked joints: the fingers by default, the user's by name; never moved in any mode, by
insertion, by a route switch or by a replan."""

from __future__ import annotations

import json

import numpy as np
import pytest

from estrip_core import ElasticStrip, Obstacle, ObstacleSet, SceneError, parse_scene, shipped_scenes
from estrip_core.joints import default_locked, gripper_joints

FINGERS = ["panda_finger_joint1", "panda_finger_joint2"]


def _columns(robot, names):
    return [robot.joint_names.index(n) for n in names]


def _world(t: float) -> ObstacleSet:
    """A ball that comes down onto the Panda's hand and forearm, then leaves."""
    z = 0.95 - 0.35 * np.sin(np.pi * min(t, 1.0))
    return ObstacleSet.from_obstacles([Obstacle("ball", "sphere", position=np.array([0.45, 0.05, z]), radius=0.08)])


def _panda_path(panda):
    q = np.array(panda.q_nominal, dtype=float)
    q0, q1 = q.copy(), q.copy()
    q0[0], q1[0] = -0.8, 0.8
    return np.stack([q0, q1])


def _run(strip: ElasticStrip, updates: int = 150):
    """Step the strip through the ball's visit; every state."""
    return [strip.step(_world(k / updates)) for k in range(updates + 1)]


def test_the_panda_fingers_are_the_default_locked_joints(panda):
    assert gripper_joints(panda) == FINGERS
    path = _panda_path(panda)
    assert default_locked(panda, path) == FINGERS
    strip = ElasticStrip(panda, path, 16)
    assert strip.locked[_columns(panda, FINGERS)].all() and strip.locked.sum() == 2


@pytest.mark.parametrize("mode", ["free", "end_effector"])
def test_fingers_never_move_while_the_strip_deforms(panda, mode):
    """The ball pushes on the hand, so the fingers' bodies feel repulsion (they drifted from 0.04
    to 0 before they were held); they keep their planned value exactly in every configuration,
    inserted midpoints included, while the other joints give way."""
    path = _panda_path(panda)
    strip = ElasticStrip(panda, path, 16, task=mode)
    fingers = _columns(panda, FINGERS)
    states = _run(strip)
    moved = 0.0
    for s in states:
        Q = s.configurations
        assert np.array_equal(Q[:, fingers], np.broadcast_to(path[0, fingers], (len(Q), 2)))
        u = s.path_parameter
        moved = max(moved, float(np.abs(Q - strip.plan_at(u)).max()))
    assert moved > 0.02, "the ball must deform the strip (or the test shows nothing)"
    assert max(s.n_configs for s in states) > 16 or moved > 0.05


def test_a_locked_joint_named_by_the_library_never_moves(panda):
    """``ElasticStrip(..., locked_joints=[...])``: the shoulder joint 2 is held at its planned
    value while the ball pushes the arm, and only the locked joints (the fingers are not held
    when the caller names the joints)."""
    path = _panda_path(panda)
    strip = ElasticStrip(panda, path, 16, locked_joints=["panda_joint2"])
    j2 = panda.joint_names.index("panda_joint2")
    assert strip.locked.sum() == 1 and strip.locked[j2]
    for s in _run(strip):
        np.testing.assert_array_equal(s.configurations[:, j2], path[0, j2])


def test_a_locked_joint_stays_through_a_replan(panda):
    """A requested replan in a cluttered world: the planner samples with the locked joints at their
    values and the strip adopted from its path keeps them."""
    data = json.loads(shipped_scenes()["clutter_panda"].read_text())
    for q in data["path"]:
        q[6] = 1.0  # the hand's roll kept still by the plan, then locked
    data["locked_joints"] = ["panda_joint7"]
    scene = parse_scene(data, name="clutter_panda_locked")
    strip = scene.make_strip(panda)
    j4 = panda.joint_names.index("panda_joint7")
    fingers = _columns(panda, FINGERS)
    assert strip.locked[[j4, *fingers]].all()
    planned = scene.path[0, [j4, *fingers]]
    world = ObstacleSet.from_obstacles(list(scene.obstacles))
    for _ in range(20):  # the plan runs through the clutter: the fallback may have replanned already
        strip.step(world)
    before = strip.replans
    assert strip.replan(world)
    for _ in range(4000):
        s = strip.step(world)
        np.testing.assert_array_equal(s.configurations[:, [j4, *fingers]], np.broadcast_to(planned, (s.n_configs, 3)))
        if strip.replans > before:
            break
    assert strip.replans == before + 1, "the requested plan must be found and adopted"
    for _ in range(50):
        s = strip.step(world)
        np.testing.assert_array_equal(s.configurations[:, [j4, *fingers]], np.broadcast_to(planned, (s.n_configs, 3)))


@pytest.mark.parametrize(
    ("scene", "joint"), [("base_transport", "shoulder_lift_joint"), ("sweep_stop", "wrist_1_joint")]
)
def test_the_scene_key_holds_its_joints_in_a_headless_run(scene, joint):
    """``locked_joints`` in a scene file: ``estrip run``'s result keeps the joint still in every
    step, of a base task, and of a free strip that the ball carries off and that switches back to
    the plan once the ball has stopped beyond it (a route switch)."""
    from estrip_core import run_scene

    data = json.loads(shipped_scenes()[scene].read_text())
    data["locked_joints"] = [joint]
    if scene == "base_transport":
        data["duration"] = 1.0
    result = run_scene(parse_scene(data, name=f"{scene}_locked"))
    k = result["joint_names"].index(joint)
    planned = data["path"][0][k]
    for step in result["steps"]:
        assert all(q[k] == planned for q in step["configurations"])
    if scene == "sweep_stop":
        assert result["summary"]["switches"] >= 1, "the run must switch routes (or it shows nothing)"


def test_a_plan_that_moves_a_locked_joint_is_refused_and_a_moving_gripper_is_not_held(panda):
    path = _panda_path(panda)
    with pytest.raises(SceneError, match="locked_joints: the path moves joint 'panda_joint1'"):
        ElasticStrip(panda, path, 8, locked_joints=["panda_joint1"])
    opening = path.copy()
    f1 = panda.joint_names.index("panda_finger_joint1")
    opening[0, f1], opening[1, f1] = 0.0, 0.04
    assert default_locked(panda, opening) == ["panda_finger_joint2"]
    strip = ElasticStrip(panda, opening, 8)  # the planned opening is the plan, not a drift
    assert not strip.locked[f1]
    with pytest.raises(SceneError, match="not a joint of robot 'panda'"):
        ElasticStrip(panda, path, 8, locked_joints=["elbow"])


def test_with_locked_joints_checks_a_set_before_any_strip_is_built(mobile_ur5):
    """What the app's field calls: the new set replaces the scene's own, repeats collapse, and a
    name that is not a joint or a joint the plan moves is refused naming it."""
    from estrip_core import load_scene

    scene = load_scene(shipped_scenes()["crossing"])  # drives base_x only
    locked = scene.with_locked_joints(mobile_ur5, ["elbow_joint", "wrist_1_joint", "elbow_joint"])
    assert locked.locked_joints == ("elbow_joint", "wrist_1_joint") and scene.locked_joints == ()
    assert locked.with_locked_joints(mobile_ur5, []).locked_joints == ()
    with pytest.raises(SceneError, match="no_such_joint"):
        scene.with_locked_joints(mobile_ur5, ["no_such_joint"])
    with pytest.raises(SceneError, match="base_x"):
        scene.with_locked_joints(mobile_ur5, ["elbow_joint", "base_x"])
    strip = locked.make_strip(mobile_ur5)
    assert strip.locked[[5, 6]].all() and strip.locked.sum() == 2
