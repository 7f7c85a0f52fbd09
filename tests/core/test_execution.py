"""Execution along the strip (DESIGN ``execute.speed``): real runs, judged densely with coal."""

import dataclasses

import numpy as np
import pytest

from estrip_core import ElasticStrip, Obstacle, ObstacleSet, load_scene, run_scene
from estrip_core.scene import shipped_scenes

from .judge import Judge


def assert_executed_motion_is_free(scene, robot, result, samples=4):
    """Every step's motion robot_q(k-1) -> robot_q(k), against that step's obstacles, and every
    valid strip from robot_q on, are collision-free for the real geometry; limits hold."""
    steps = result["steps"]
    prev = np.asarray(scene.path[0])
    for k, st in enumerate(steps):
        q = np.asarray(st["robot_q"])
        Q = np.asarray(st["configurations"])
        np.testing.assert_array_equal(Q[0], q)  # the first configuration is the robot's
        assert np.all(Q >= robot.lower - 1e-12) and np.all(Q <= robot.upper + 1e-12)
        if np.any(q != prev) or (k % 10 == 0 and st["valid"]):
            judge = Judge(robot, list(scene.obstacles), st["t"])
            assert not judge.segment_collides(prev, q, samples), f"t={st['t']}: the executed motion collides"
            if k % 10 == 0 and st["valid"]:
                assert not judge.strip_collides(Q, samples=3), f"t={st['t']}: a valid strip collides"
        if not st["valid"]:
            np.testing.assert_array_equal(q, prev)  # invalid: the robot holds
        prev = q


@pytest.fixture(scope="module")
def moving_run():
    scene = load_scene(shipped_scenes()["execute_moving"])
    return scene, run_scene(scene)


def test_execution_reaches_the_goal_collision_free_among_moving_obstacles(mobile_ur5, moving_run):
    scene, result = moving_run
    steps = result["steps"]
    assert_executed_motion_is_free(scene, mobile_ur5, result)
    q = np.array([s["robot_q"] for s in steps])
    np.testing.assert_allclose(q[-1], scene.path[-1], atol=1e-9)  # stops at the goal
    assert result["summary"]["reached_goal"] is True
    travel = np.linalg.norm(np.diff(q, axis=0), axis=1)
    assert np.all(travel <= scene.execute_speed * scene.dt + 1e-9), "never faster than execute.speed"
    assert np.abs(q[:, 1]).max() > 0.1, "the executed motion must bend away from the obstacles"
    n = [s["n_configs"] for s in steps]
    assert n[-1] == 2 and n[-1] < n[0], "passed configurations are dropped"
    assert all(s["valid"] for s in steps)


def test_the_robot_holds_on_an_uncertified_strip(mobile_ur5):
    q0 = mobile_ur5.q_nominal
    strip = ElasticStrip(mobile_ur5, np.stack([q0, q0 + [2, 0, 0, 0, 0, 0, 0, 0, 0]]), n_configs=8)
    np.testing.assert_array_equal(strip.advance(0.1), q0)  # no step yet: nothing is certified
    state = strip.step(ObstacleSet.from_obstacles([]))
    assert state.valid
    moved = strip.advance(0.1)
    assert np.isclose(np.linalg.norm(moved - q0), 0.1)
    bad = Obstacle(name="b", shape="sphere", radius=0.1, position=np.zeros(3))
    world = dataclasses.replace(ObstacleSet.from_obstacles([bad]), centre=np.array([[np.nan, 0.0, 0.0]]))
    assert not strip.step(world).valid
    np.testing.assert_array_equal(strip.advance(0.1), moved)
    # A ball on the robot itself: invalid, and the robot does not move.
    ball = Obstacle(name="ball", shape="sphere", radius=0.3, position=np.array([0.2, 0.0, 0.6]))
    state = strip.step(ObstacleSet.from_obstacles([ball]))
    assert not state.valid and state.status == "invalid"
    np.testing.assert_array_equal(strip.advance(0.1), moved)
    strip.reset()
    np.testing.assert_array_equal(strip.robot_q, q0)
