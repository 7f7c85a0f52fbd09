"""Alternative routes (issue: the strip never gets stuck): the switching rules, and the situations
where a strip used to stay caught — a ball that carries it off and stops beyond the path, a ball
dragged through the strip and away, an end-effector task whose path a wall blocks for a while."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from estrip_core import ObstacleSet, RouteOrigin, load_scene, run_scene, shipped_scenes
from estrip_core.routes import CREDIT_CAP, RouteCredit, back_to_plan, cheaper, off_route, shortcut_pairs, shortest_chain

from .judge import Judge


def segment_distance(Q: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distances of the rows of Q from the segment a-b (computed here, not by the library)."""
    d = b - a
    t = np.clip((Q - a) @ d / (d @ d), 0.0, 1.0)
    return np.linalg.norm(Q - (a + t[:, None] * d), axis=1)


# -- the rules ---------------------------------------------------------------------------------
def test_a_switch_pays_only_when_cheaper_by_both_the_hysteresis_and_the_gain():
    assert cheaper(8.0, 10.0, 0.1, 0.05)
    assert not cheaper(9.5, 10.0, 0.1, 0.05)  # 5 % shorter: within the hysteresis
    assert not cheaper(0.96, 1.0, 0.0, 0.05)  # 4 cm shorter: below the gain
    assert not cheaper(1.0, np.inf, 0.1, np.inf) and cheaper(1.0, np.inf, 0.1, 0.05)


def test_the_plan_is_returned_to_unless_it_is_longer_by_the_hysteresis():
    """The plan is the user's: the hysteresis protects it, not the detour (a detour a passing
    ball left is barely longer than the plan and was kept for good)."""
    assert back_to_plan(3.0, 3.02, 0.1) and back_to_plan(3.2, 3.0, 0.1)
    assert not back_to_plan(3.4, 3.0, 0.1)


def test_off_route_is_the_distance_from_the_polyline_not_along_it():
    W = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]])
    on = np.array([[0.0, 0.0], [0.3, 0.0], [1.0, 0.5], [1.0, 1.0]])
    assert off_route(on, W) == 0.0  # moving along the route is not leaving it
    assert np.isclose(off_route(np.array([[0.5, 0.3]]), W), 0.3)
    assert np.isclose(off_route(np.array([[2.0, -1.0]]), W), np.sqrt(2.0))  # beyond the corner
    assert np.isclose(off_route(np.array([[0.5, 0.5], [0.2, -0.1]]), W), 0.5)  # the largest


def test_the_shortest_chain_takes_certified_jumps_only():
    Q = np.array([[0.0, 0.0], [1.0, 1.0], [2.0, 0.0], [3.0, 1.0], [4.0, 0.0]])  # a zigzag
    i, j = shortcut_pairs(len(Q))
    assert set(zip(i.tolist(), j.tolist(), strict=True)) == {(0, 2), (0, 4), (1, 3), (2, 4)}
    ok = (i == 0) & (j == 2)
    np.testing.assert_array_equal(shortest_chain(len(Q), i, j, ok, Q), [0, 2, 3, 4])
    np.testing.assert_array_equal(shortest_chain(len(Q), i, j, np.ones_like(ok), Q), [0, 4])
    np.testing.assert_array_equal(shortest_chain(len(Q), i, j, np.zeros_like(ok), Q), [0, 1, 2, 3, 4])


def test_the_credit_funds_checks_from_a_share_of_the_update_time_and_forgives_a_spike():
    credit = RouteCredit(0.05)
    assert credit.affordable()  # nothing spent yet
    credit.spend(0.001)
    assert not credit.affordable()  # in debt
    for _ in range(19):
        credit.earn(0.001)  # 19 updates of 1 ms earn 0.95 ms: not yet the debt
    assert not credit.affordable()
    credit.earn(0.001)
    credit.earn(0.001)
    assert credit.affordable()  # repaid: a check runs, whatever its kind cost before
    credit.spend(5.0)  # one check took 5 s (a compile): the debt stays bounded ...
    assert credit.credit == -CREDIT_CAP
    updates = 0
    while not credit.affordable():
        credit.earn(0.001)
        updates += 1
    assert updates == pytest.approx(CREDIT_CAP / (0.05 * 0.001), abs=1)  # ... checks resume once it is repaid
    for _ in range(10_000):
        credit.earn(0.001)
    assert credit.credit == CREDIT_CAP  # nor does credit pile up


@pytest.mark.parametrize("cost", [0.0001, 0.003, 0.015])
def test_the_checks_take_the_share_of_the_time_over_a_long_run(cost):
    """Checks of ``cost`` [s] whenever the credit allows, among 1 ms updates: what they take is
    the share of the update time, within one check (the last one's debt)."""
    share, update, updates = 0.05, 0.001, 20_000
    credit, spent = RouteCredit(share), 0.0
    for _ in range(updates):
        credit.earn(update)
        if credit.affordable():
            credit.spend(cost)
            spent += cost
    assert share * update * updates - CREDIT_CAP <= spent <= share * update * updates + cost


def test_the_plan_re_anchored_where_the_robot_s_route_maps_to_the_plan_s_end_still_reaches_the_goal(mobile_ur5):
    """A planner's route whose configurations all project onto the plan's end (the robot is off
    the plan, short of the goal): the re-anchored plan is the motion from the robot to the goal,
    not a one-waypoint path (which raised in blocked_corridor, at the end of the run)."""
    from types import SimpleNamespace

    from estrip_core import ElasticStrip
    from estrip_core.plan import PlannedPath, Route

    start, goal = np.zeros(9), np.zeros(9)
    goal[0] = 3.0
    strip = ElasticStrip(mobile_ur5, np.stack([start, goal]), 8)
    q = goal.copy()
    q[1] = 0.6  # beside the goal
    strip.route = Route(PlannedPath(mobile_ur5, np.stack([q, goal])), np.array([1.0, 1.0]), RouteOrigin.PLANNER)
    route = strip._plan_route(SimpleNamespace(Q=np.stack([q, goal]), u=np.array([0.0, 1.0])))
    np.testing.assert_array_equal(route.path.waypoints, np.stack([q, goal]))
    np.testing.assert_array_equal(route.u, [1.0, 1.0])
    assert route.origin == RouteOrigin.PLAN


# -- the situations ----------------------------------------------------------------------------
def test_a_ball_that_carries_the_strip_off_and_stops_beyond_leaves_it_on_the_plan(mobile_ur5):
    """sweep_stop: the strip, wrapped round the ball that stopped beside the path (a local
    minimum), switches back to the re-anchored plan once it is clear; every valid step free."""
    path = shipped_scenes()["sweep_stop"]
    scene = load_scene(path)
    result = run_scene(scene)
    summary, steps = result["summary"], result["steps"]
    assert summary["valid_fraction"] == 1.0 and summary["switches"] >= 1
    a, b = np.asarray(scene.path[0], float), np.asarray(scene.path[-1], float)
    widest = max(segment_distance(np.asarray(s["configurations"]), a, b).max() for s in steps)
    assert widest > 0.5, "the ball never carried the strip off: the scene shows nothing"
    final = np.asarray(steps[-1]["configurations"])
    assert segment_distance(final, a, b).max() < 0.03  # the judge's --recover 0.03
    assert steps[-1]["route"] == "plan"
    for k in range(0, len(steps), 25):
        s = steps[k]
        if s["valid"]:
            judge = Judge(mobile_ur5, list(scene.obstacles), s["t"])
            assert not judge.strip_collides(np.asarray(s["configurations"]), samples=3), f"step {k} collides"


def test_a_ball_dragged_through_the_strip_and_away_leaves_it_on_the_plan_soon():
    scene = load_scene(shipped_scenes()["crossing"])
    strip = scene.make_strip()
    ball = scene.obstacles[0]

    def at(position) -> ObstacleSet:
        return ObstacleSet.from_obstacles([dataclasses.replace(ball, position=np.array(position), motion=None)])

    for _ in range(50):
        s = strip.step(at((1.5, 1.5, 0.8)))
    straight = s.configurations.copy()
    through = at((1.5, 0.0, 0.8))  # right on the planned base path
    for _ in range(400):
        s = strip.step(through)
        if s.valid:
            break
    assert s.valid and s.min_clearance > 0.0, "the strip never got round the ball"
    a, b = straight[0], straight[-1]
    assert segment_distance(s.configurations, a, b).max() > 0.2
    away = at((1.5, -1.6, 0.8))  # at rest beyond the path, on the other side
    updates = 0
    while updates < 300:
        s, updates = strip.step(away), updates + 1
        if s.valid and segment_distance(s.configurations, a, b).max() < 0.03:
            break
    # Contraction alone took ~600 updates; the switch comes as soon as the credit pays for the
    # plan's certification (a share of the update time: a count that varies with the machine).
    assert updates <= 100, f"still off the plan after {updates} updates"
    assert s.route == RouteOrigin.PLAN


def test_an_end_effector_task_is_kept_across_a_blocked_stretch_and_resumed(ur5):
    """ee_replan: the wall blocks the planned tool path for a while; the task is measured against
    the scene's plan throughout, the blocked configurations say task_suspended, and once the wall
    has gone the whole strip is back on the planned tool path."""
    scene = load_scene(shipped_scenes()["ee_replan"])
    result = run_scene(scene)
    summary, steps = result["summary"], result["steps"]
    assert summary["valid_fraction"] == 1.0
    statuses = [s["status"] for s in steps]
    assert "task_suspended" in statuses, "the wall never blocked the task: the scene shows nothing"
    assert max(s["task_error"] for s in steps) > 0.01  # the tool had to leave its path ...
    for s in steps:  # ... and only where it said so
        if s["status"] == "valid":
            assert s["task_error"] <= 0.002
    last = steps[-1]
    assert last["status"] == "valid" and last["task_error"] <= 0.002 and last["route"] == "plan"


def test_in_a_static_clutter_the_tension_keeps_a_detour_short_and_certified(panda):
    """clutter_panda: the planner's detour (~2.8 rad of joint travel) was drawn out to ~4.9 rad
    by the repulsions in 100 updates and kept there (the wrist's and the arm's self-motions,
    which no control point sees, drift under them). With the joint-space tension it stays
    within ~1.5x of it; every valid step free under the judge."""
    scene = load_scene(shipped_scenes()["clutter_panda"])

    def final_length(k_tension: float) -> tuple[float, dict]:
        s = dataclasses.replace(scene, params=scene.params.replace(k_tension=k_tension))
        result = run_scene(s)
        Q = np.asarray(result["steps"][-1]["configurations"])
        return float(np.linalg.norm(np.diff(Q, axis=0), axis=1).sum()), result

    slack, _ = final_length(0.0)
    taut, result = final_length(scene.params.k_tension)
    assert scene.params.k_tension > 0.0
    assert taut < 0.85 * slack, f"tension: {taut:.2f} rad, without: {slack:.2f} rad"
    steps = result["steps"]
    assert steps[-1]["valid"] and result["summary"]["valid_fraction"] >= 0.99
    for k in range(0, len(steps), 20):
        st = steps[k]
        if st["valid"]:
            judge = Judge(panda, list(scene.obstacles), st["t"])
            assert not judge.strip_collides(np.asarray(st["configurations"]), samples=3), f"step {k} collides"


def test_after_a_replan_in_end_effector_mode_the_tool_is_back_on_the_plan_while_the_ball_stays(mobile_ur5):
    """ee_planner: a ball dropped onto the elbow's sweep makes the strip collide; the planner's
    joint-space path is adopted (its tool 15-30 cm off the planned tool path). Projected onto the
    task where the null space allows, and resumed where the projection is clear, the strip has
    its tool back on the plan within ~0.3 s while the ball is still there (it stayed 10 cm off,
    task_suspended, for the 2 s the ball stayed: 108 of 300 steps). Measured against the scene's
    plan throughout; every valid step free under the judge."""
    scene = load_scene(shipped_scenes()["ee_planner"])
    result = run_scene(scene)
    summary, steps = result["summary"], result["steps"]
    assert summary["replans"] >= 1 and any(s["route"] == "planner" for s in steps)
    suspended = [k for k, s in enumerate(steps) if s["status"] == "task_suspended"]
    assert suspended and len(suspended) <= 40, f"{len(suspended)} steps task_suspended"
    ball_there = [s for s in steps if 1.5 <= s["t"] <= 2.9]  # the ball rests on the elbow's sweep
    assert all(s["valid"] and s["task_error"] <= 0.002 for s in ball_there)
    for s in steps:
        if s["status"] == "valid":
            assert s["task_error"] <= 0.002
    last = steps[-1]
    assert last["status"] == "valid" and last["route"] == "plan" and last["task_error"] <= 0.002
    for k in range(0, len(steps), 25):
        s = steps[k]
        if s["valid"]:
            judge = Judge(mobile_ur5, list(scene.obstacles), s["t"])
            assert not judge.strip_collides(np.asarray(s["configurations"]), samples=3), f"step {k} collides"
