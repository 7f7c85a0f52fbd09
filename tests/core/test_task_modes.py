"""Task-consistent modification, real runs: end_effector and base tasks, suspension (§2.7, §3)."""

import json

import numpy as np
import pinocchio as pin
import pytest

from estrip_core import ObstacleSet, load_robot, load_scene, run_scene
from estrip_core.scene import parse_scene, shipped_scenes

from .judge import Judge, joint_points


def run(scene_name, every: int = 1, check=None):
    """Step a scene (a shipped one by name, or a Scene) as ``estrip run`` does; keep (t, state)
    of every ``every``-th step. ``check(t, strip)`` runs after each step."""
    scene = load_scene(shipped_scenes()[scene_name]) if isinstance(scene_name, str) else scene_name
    robot = load_robot(scene.robot)
    strip = scene.make_strip(robot)
    out = []
    for k in range(int(round(scene.duration / scene.dt))):
        t = (k + 1) * scene.dt
        world = ObstacleSet.from_obstacles(scene.obstacles, t)
        for _ in range(scene.updates_per_step):
            state = strip.step(world)
        if check is not None:
            check(t, strip)
        out.append((t, state))
    return scene, robot, strip, out


def planned(scene, u):
    """The planned configurations at path parameters u, computed here (piecewise linear in arc length)."""
    path = scene.path
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])
    s /= s[-1]
    return np.stack([np.interp(u, s, path[:, k]) for k in range(path.shape[1])], axis=1)


def frame_errors(robot, frame, Q, Q_plan):
    """Position [m] and orientation [rad] error of ``frame`` between Q and Q_plan, each (n,)."""
    model, data = robot.model, robot.model.createData()
    fid = model.getFrameId(frame)
    ep, er = [], []
    for q, qp in zip(Q, Q_plan, strict=True):
        pin.framesForwardKinematics(model, data, qp)
        ref = data.oMf[fid].copy()
        pin.framesForwardKinematics(model, data, q)
        M = data.oMf[fid]
        ep.append(np.linalg.norm(M.translation - ref.translation))
        er.append(np.linalg.norm(pin.log3(M.rotation @ ref.rotation.T)))
    return np.array(ep), np.array(er)


def deviation(robot, joint, Q, dense_plan):
    """Largest distance of joint frame ``joint`` (index into joint_points) from its planned sweep [m]."""
    plan_pts = joint_points(robot, dense_plan)[:, joint]
    pts = joint_points(robot, Q)[:, joint]
    return float(np.max(np.min(np.linalg.norm(plan_pts[None] - pts[:, None], axis=2), axis=1)))


def assert_limits_and_collisions(scene, robot, states, every=10, samples=3):
    for k, (t, s) in enumerate(states):
        Q = s.configurations
        assert np.all(Q >= robot.lower - 1e-12) and np.all(Q <= robot.upper + 1e-12), f"t={t}: joint limit exceeded"
        if k % every == 0 and s.valid:
            judge = Judge(robot, list(scene.obstacles), t)  # obstacles and the robot's own pairs
            assert not judge.strip_collides(Q, samples=samples), f"t={t}: a valid strip collides"


@pytest.fixture(scope="module")
def ee_run():
    return run("ee_elbow")


def test_end_effector_keeps_the_tool_on_its_plan_while_the_elbow_gives_way(ee_run):
    scene, robot, _, states = ee_run
    frame = scene.task.frame
    assert all(s.valid and s.status == "valid" for _, s in states), "the strip must stay valid"
    worst_p = worst_r = 0.0
    for _, s in states[::2]:
        ep, er = frame_errors(robot, frame, s.configurations, planned(scene, s.path_parameter))
        worst_p, worst_r = max(worst_p, ep.max()), max(worst_r, er.max())
        assert s.task_error is not None and s.task_error <= 1e-3
    assert worst_p <= 1e-3, f"tool position error {worst_p:.2e} m"
    assert worst_r <= 1e-2, f"tool orientation error {worst_r:.2e} rad"
    dense = planned(scene, np.linspace(0, 1, 201))
    elbow = robot.joint_names.index("elbow_joint")
    moved = max(deviation(robot, elbow, s.configurations, dense) for _, s in states[60:200:10])
    assert moved > 0.05, f"the elbow must move away from its planned sweep (moved {moved:.3f} m)"
    judge = Judge(robot, list(scene.obstacles), 2.0)
    assert judge.strip_collides(dense[::8], samples=2), "the ball must sit on the planned sweep"
    assert_limits_and_collisions(scene, robot, states)
    # After the ball has gone, the posture potential brings the strip back onto the plan.
    final = max(deviation(robot, j, states[-1][1].configurations, dense) for j in range(robot.nq))
    assert final < 0.02, f"the strip must return to its plan (still {final:.3f} m off)"


def test_base_task_keeps_the_base_on_its_plan_while_the_arm_avoids():
    scene, robot, _, states = run("base_transport")
    assert all(s.valid for _, s in states), "the strip must stay valid"
    base = [robot.joint_names.index(n) for n in ("base_x", "base_y", "base_theta")]
    worst = 0.0
    for _, s in states:
        plan = planned(scene, s.path_parameter)
        err = s.configurations[:, base] - plan[:, base]
        worst = max(worst, float(np.abs(err).max()))
    assert worst <= 1e-3, f"the base left its planned path by {worst:.2e}"
    dense = planned(scene, np.linspace(0, 1, 201))
    wrist = robot.joint_names.index("wrist_1_joint")
    moved = max(deviation(robot, wrist, s.configurations, dense) for _, s in states[50:200:10])
    assert moved > 0.05, f"the arm must avoid (wrist moved {moved:.3f} m)"
    assert Judge(robot, list(scene.obstacles), 2.0).strip_collides(dense[::8], samples=2), "the plan must collide"
    assert_limits_and_collisions(scene, robot, states)


def test_task_suspends_on_the_task_path_and_resumes_after():
    scene, robot, _, states = run("task_suspension")
    statuses = [s.status for _, s in states]
    assert "task_suspended" in statuses, "the task must be suspended while the ball is on the task path"
    assert all(s.valid for _, s in states), "suspended or not, the strip stays certified"
    on_path = [s for t, s in states if 1.5 <= t <= 2.5]  # the ball sits on the tool's line
    assert all(s.status == "task_suspended" for s in on_path)
    assert max(s.task_error for s in on_path) > 0.05, "the tool must yield to the ball"
    after = [s for t, s in states if t >= 4.5]
    assert all(s.status == "valid" for s in after), "the task must resume once the ball has gone"
    frame = robot.tool_frame
    for s in after[::5]:
        ep, er = frame_errors(robot, frame, s.configurations, planned(scene, s.path_parameter))
        assert ep.max() <= 1e-3 and er.max() <= 1e-2, f"task error after resumption {ep.max():.2e} m"
    # Smooth resumption: the tool error decreases without jumps between steps.
    errors = np.array([s.task_error for t, s in states if 3.0 <= t <= 4.5])
    assert np.all(np.diff(errors) <= 0.05)
    assert_limits_and_collisions(scene, robot, states)


def test_panda_end_effector_task_with_joints_held_inside_their_limits(panda):
    """The first 2 s of ee_panda: the hand keeps its pose in the 1-D null space while the ball
    comes down. The second finger is planned exactly on its lower limit and both fingers' whole
    range lies inside the joint-limit margin, so forces push at a limit all along: the clamp
    holds them on it, never beyond."""
    scene = load_scene(shipped_scenes()["ee_panda"])
    strip = scene.make_strip(panda)
    at_limit = False
    for k in range(100):
        world = ObstacleSet.from_obstacles(scene.obstacles, (k + 1) * scene.dt)
        for _ in range(scene.updates_per_step):
            s = strip.step(world)
        Q = s.configurations
        assert np.all(Q >= panda.lower) and np.all(Q <= panda.upper)
        at_limit |= bool(np.any((Q == panda.lower) | (Q == panda.upper)))
        assert s.status == "valid" and s.task_error <= 1e-3 and s.task_error_rot <= 1e-2
    assert at_limit, "a joint must sit on its limit"
    ep, er = frame_errors(panda, scene.task.frame, s.configurations, planned(scene, s.path_parameter))
    assert ep.max() <= 1e-3 and er.max() <= 1e-2
    assert_limits_and_collisions(scene, panda, [(2.0, s)])


def test_a_joint_limit_in_the_way_is_locked_and_the_task_re_solved_without_it(panda):
    """ee_panda with the hand's roll joint (panda_joint7) planned 0.047 rad above its lower limit
    and the ball's visit shortened. The elbow's null-space swing away from the ball wants joint 7
    to turn about 0.5 rad further down (ee_panda, planned at 0.785, does so). Here the servo stops
    it at its limit and re-solves the task with it locked, so the other joints keep the hand on
    its planned pose the whole time: never pressed past the limit, never suspended (a joint held
    on its limit by the clamp while the servo pushed used to cost 0.32 rad of hand orientation).
    Once the ball has gone, joint 7 returns to its plan."""
    data = json.loads(shipped_scenes()["ee_panda"].read_text())
    for q in data["path"]:
        q[6] = -2.85
    data["obstacles"][0]["motion"] = [
        [0.0, -0.17, 0.0, 1.1],
        [1.0, -0.17, 0.0, 0.875],
        [1.6, -0.17, 0.0, 0.875],
        [2.2, -0.17, 0.0, 1.2],
    ]
    data["duration"] = 3.6
    scene = parse_scene(data, name="ee_panda_joint_limit")
    j7 = panda.joint_names.index("panda_joint7")
    lower = panda.lower[j7]

    def no_obstacle_on_the_task_path(t, strip):
        assert not strip.servo.suspension.off.any(), f"t={t}: no obstacle is on the task path"

    _, _, _, states = run(scene, check=no_obstacle_on_the_task_path)
    assert all(s.valid for _, s in states), "the strip stays certified"
    frame = scene.task.frame
    pressed = [(t, s) for t, s in states if 0.5 <= t <= 1.6]  # the ball presses on the elbow
    for t, s in pressed:
        assert s.status == "valid", f"t={t}: the task is kept, not suspended"
        q7 = s.configurations[:, j7]
        assert np.all(q7 >= lower) and q7.min() - lower < 0.005, f"t={t}: joint 7 must stop at its limit"
        ep, er = frame_errors(panda, frame, s.configurations, planned(scene, s.path_parameter))
        assert ep.max() <= 1e-3 and er.max() <= 1e-2, f"t={t}: the hand must keep its planned pose"
        assert np.isclose(er.max(), s.task_error_rot)
    after = [(t, s) for t, s in states if t >= 3.2]
    for t, s in after:
        assert s.status == "valid", f"t={t}: the task must hold once the ball has gone"
        ep, er = frame_errors(panda, frame, s.configurations, planned(scene, s.path_parameter))
        assert ep.max() <= 1e-3 and er.max() <= 1e-2
        np.testing.assert_allclose(s.configurations[:, j7], -2.85, atol=1e-3)  # back on its plan
    assert_limits_and_collisions(scene, panda, states, every=1)  # every step


def test_result_files_keep_task_error_for_the_end_effector_task_only():
    """DESIGN: ``task_error`` is the end-effector task's, null otherwise; the base task's error
    is reported as ``base_error``."""
    from dataclasses import replace

    base = replace(load_scene(shipped_scenes()["base_transport"]), duration=0.3)
    result = run_scene(base)
    assert all(s["task_error"] is None for s in result["steps"])
    assert all(s["base_error"] is not None and s["base_error"] <= 1e-3 for s in result["steps"] if s["valid"])
    assert result["summary"]["task_error_max"] is None and result["summary"]["base_error_max"] <= 1e-3
    ee = replace(load_scene(shipped_scenes()["ee_elbow"]), duration=0.3)
    steps = run_scene(ee)["steps"]
    assert all(s["task_error"] is not None and s["base_error"] is None for s in steps)
