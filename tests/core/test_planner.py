"""The planner (a bidirectional RRT certified by the strip's certificate) and replanning in the
blocked corridor, judged with coal."""

import numpy as np
import pinocchio as pin
import pytest

from estrip_core import ElasticStrip, Obstacle, ObstacleSet, StripParams, load_scene, run_scene, shipped_scenes
from estrip_core import planner as planner_module
from estrip_core.certificate import Certifier
from estrip_core.planner import EDGE_DEPTH, FAILED, FOUND, PLANNING, RRTConnect, _Tree
from estrip_core.selfcollision import Anchors

from .judge import Judge
from .test_execution import assert_executed_motion_is_free

WALL = Obstacle(name="wall", shape="box", size=np.array([0.3, 2.0, 1.5]), position=np.array([1.5, 0.0, 0.75]))


def _plan(robot, world, start, goal, slice_s=0.02, budget=30.0, **kw):
    planner = RRTConnect(Certifier(robot), world, start, goal, StripParams(replan_budget=budget), **kw)
    slices = 0
    while planner.advance(slice_s) == PLANNING:
        slices += 1
    return planner, slices


def test_rrt_connect_plans_around_a_wall_in_slices(mobile_ur5):
    q0 = mobile_ur5.q_nominal
    goal = q0 + np.array([3.0, 0, 0, 0, 0, 0, 0, 0, 0])
    world = ObstacleSet.from_obstacles([WALL])
    planner, slices = _plan(mobile_ur5, world, q0, goal, slice_s=0.002, seed=1)
    assert planner.status == FOUND and slices > 1, "planning runs in several slices"
    path = planner.path
    np.testing.assert_array_equal(path[0], q0)
    np.testing.assert_array_equal(path[-1], goal)
    assert np.all(path >= mobile_ur5.lower) and np.all(path <= mobile_ur5.upper)
    judge = Judge(mobile_ur5, [WALL])
    assert judge.strip_collides(np.stack([q0, goal]), samples=20), "the straight path must be blocked"
    for a, b in zip(path[:-1], path[1:], strict=True):  # dense check of the real geometry
        n = int(np.ceil(np.linalg.norm(b - a) / 0.01))
        assert not judge.segment_collides(a, b, samples=n)
    # The path is a certified strip as it stands: the strip's own certificate connects every pair.
    cert = Certifier(mobile_ur5).certify(path, np.linspace(0, 1, len(path)), world, StripParams(insert_rounds=0))
    assert cert.valid
    s = planner.summary()
    assert s["status"] == "found" and s["time_to_path_s"] <= s["planning_s"] and s["nodes"] >= 2


def test_planner_reports_failure(mobile_ur5):
    q0 = mobile_ur5.q_nominal
    goal = q0 + np.array([3.0, 0, 0, 0, 0, 0, 0, 0, 0])
    on_goal = Obstacle(name="b", shape="sphere", radius=0.5, position=np.array([3.3, 0.0, 0.6]))
    planner, _ = _plan(mobile_ur5, ObstacleSet.from_obstacles([on_goal]), q0, goal)
    assert planner.status == FAILED and "goal" in planner.reason
    # A goal walled in on every side within the sampled region: the budget runs out.
    box = [
        Obstacle(name=f"w{i}", shape="box", size=np.array(s), position=np.array(p))
        for i, (s, p) in enumerate(
            [
                ([0.2, 3.0, 2], [2.2, 0, 1]),
                ([0.2, 3.0, 2], [4.2, 0, 1]),
                ([2.2, 0.2, 2], [3.2, 1.4, 1]),
                ([2.2, 0.2, 2], [3.2, -1.4, 1]),
            ]
        )
    ]
    planner, _ = _plan(mobile_ur5, ObstacleSet.from_obstacles(box), q0, goal, budget=0.3)
    assert planner.status == FAILED and "no path" in planner.reason and planner.elapsed >= 0.3


@pytest.fixture(scope="module")
def corridor_run():
    scene = load_scene(shipped_scenes()["blocked_corridor"])
    return scene, run_scene(scene)


def test_blocked_corridor_replans_and_reaches_the_goal_collision_free(mobile_ur5, corridor_run):
    scene, result = corridor_run
    summary, steps = result["summary"], result["steps"]
    assert summary["replans"] >= 1
    statuses = [s["status"] for s in steps]
    # The wall comes down on the strip (it lands at t = 0.5 s) and the planner runs at once (the strip runs through
    # the wall). A step records its last update: the planner may have found its path and the strip
    # taken it within the step (a few updates of 20 ms slices), else the steps in between say
    # replanning; never valid on the blocked plan.
    k = next(i for i, s in enumerate(steps) if s["planner"] != "idle")
    assert 0.3 <= steps[k]["t"] <= 0.7, steps[k]["t"]
    found = next(i for i in range(k, len(steps)) if statuses[i] == "valid" and steps[i]["route"] == "planner")
    assert all(s == "replanning" for s in statuses[k:found]) and found - k <= 5
    assert all(s == "valid" for s in statuses[:k])
    assert summary["reached_goal"] is True
    np.testing.assert_allclose(steps[-1]["robot_q"], scene.path[-1], atol=1e-9)
    assert_executed_motion_is_free(scene, mobile_ur5, result, samples=6)
    log = summary["replanning"]
    assert log and log[-1]["status"] == "found" and log[-1]["planning_s"] > 0


def test_strip_says_when_replanning_fails_and_keeps_holding(mobile_ur5):
    q0 = mobile_ur5.q_nominal
    goal = q0 + np.array([2.0, 0, 0, 0, 0, 0, 0, 0, 0])
    params = StripParams(min_configs=6, replan_after=2, replan_slice=0.01)
    strip = ElasticStrip(mobile_ur5, np.stack([q0, goal]), 6, params)
    on_goal = Obstacle(name="b", shape="sphere", radius=0.4, position=np.array([2.3, 0.0, 0.6]))
    world = ObstacleSet.from_obstacles([on_goal])
    states = [strip.step(world) for _ in range(6)]
    # The goal is in collision: the planner cannot start, and says so at once; the strip holds.
    assert all(s.status == "invalid" for s in states)
    assert states[1].planner == "failed" and all(s.planner == "failed" for s in states[1:])
    assert strip.replan_failures == 1 and strip.replans == 0  # and it backs off before trying again
    assert "goal" in strip.plan_log[0]["reason"]
    np.testing.assert_array_equal(strip.advance(0.1), q0)  # the robot holds


def test_planner_shrinks_its_margin_next_to_an_obstacle(mobile_ur5):
    q0 = mobile_ur5.q_nominal
    goal = q0 + np.array([1.0, 0, 0, 0, 0, 0, 0, 0, 0])
    ball = Obstacle(name="b", shape="sphere", radius=0.2, position=np.array([0.154, 0.016, 1.06]))  # over the elbow
    for world, touching in (
        (ObstacleSet.from_obstacles([ball]), False),
        (ObstacleSet.from_obstacles([ball.moved(ball.position - [0, 0, 0.1])]), True),
    ):
        planner, _ = _plan(mobile_ur5, world, q0, goal, budget=0.5)
        clear = planner._clearance(q0[None])[0]
        assert planner.margin <= max(clear, 0.0) / 2 + 1e-12
        if touching:  # the robot's own geometry overlaps the ball: nothing to plan from
            assert clear < 0 and planner.status == FAILED and "start" in planner.reason
        else:
            assert 0 < clear < 0.02 and planner.status == FOUND
            judge = Judge(mobile_ur5, [ball])
            edges = zip(planner.path[:-1], planner.path[1:], strict=True)
            assert not any(judge.segment_collides(a, b, 30) for a, b in edges)


def test_a_requested_replan_runs_on_a_valid_strip_and_reinitialises_it(mobile_ur5):
    """The app's "replan" button: a plan asked for while the strip is certified is not cancelled."""
    q0 = mobile_ur5.q_nominal.copy()
    q1 = q0.copy()
    q1[0] += 2.0
    strip = ElasticStrip(mobile_ur5, np.stack([q0, q1]), 16)
    world = ObstacleSet.from_obstacles(
        [Obstacle(name="ball", shape="sphere", radius=0.2, position=np.array([1.0, 1.5, 0.8]))]
    )
    assert strip.step(world).valid
    assert strip.replan(world)
    assert not strip.replan(world)  # one planner at a time
    states = [strip.step(world) for _ in range(400)]
    assert any(s.planner == "planning" and s.valid for s in states)
    assert strip.replans == 1 and states[-1].valid
    np.testing.assert_allclose(states[-1].configurations[0], q0)
    np.testing.assert_allclose(states[-1].configurations[-1], q1)


def test_connection_walk_certifies_past_the_first_motion_only_where_it_is_free(mobile_ur5):
    """The greedy connection certifies each chain's first motion, then the rest only of the
    chains whose first motion is certified (a connection blocked at once costs one motion). What
    it returns is each chain's certified prefix, motion by motion, judged free with coal."""
    q0 = mobile_ur5.q_nominal
    world = ObstacleSet.from_obstacles([WALL])  # the arm reaches the wall from base x = 0.8 to 1.9 m
    goal = q0 + np.array([3.0, 0, 0, 0, 0, 0, 0, 0, 0])
    # 1 cm of margin: the nominal arm has self-collision pairs within the default 4 cm.
    planner = RRTConnect(Certifier(mobile_ur5), world, q0, goal, StripParams(replan_margin=0.01))

    def chain(*x):
        Q = np.tile(q0, (len(x), 1))
        Q[:, 0] = x
        return Q

    chains = [chain(-0.6, -0.4, -0.2, 0.0), chain(0.6, 1.0, 1.2, 1.4), chain(0.0, 0.2, 0.4, 1.0)]
    calls = []
    certify = planner._certify_chains

    def counted(chains, anchors, depth=EDGE_DEPTH):
        calls.append([len(c) for c in chains])
        return certify(chains, anchors, depth)

    planner._certify_chains = counted
    sc = planner.certifier.self_collision
    walks = planner._walk(chains, Anchors.none(3, sc.count, sc._rel_joint.shape[1]))
    assert calls == [[2, 2, 2], [3, 3]], "first motions of all three, then the rest of the two free ones"
    assert [len(w) for w in walks] == [3, 0, 2]
    judge = Judge(mobile_ur5, [WALL])
    for Q, motions in zip(chains, walks, strict=True):
        at = Q[0]
        for k, (segment, _, anchor_d) in enumerate(motions):
            np.testing.assert_array_equal(segment[-1], Q[k + 1])  # each motion ends at the chain's next node
            assert anchor_d.shape == (sc.count,)
            for a, b in zip(np.vstack([at, segment])[:-1], segment, strict=True):
                assert not judge.segment_collides(a, b, samples=int(np.ceil(np.linalg.norm(b - a) / 0.01)) + 1)
            at = segment[-1]


def test_chains_are_certified_in_bounded_calls_with_the_answers_of_one_call(mobile_ur5, monkeypatch):
    """A search certifies its motions in calls of at most CERTIFY_CONFIGS configurations (its
    transient memory is bounded; the app's RSS keeps the largest call's), and the grouped calls
    answer as one call does: the same certified prefixes, the same configurations, anchors
    whose rows hold the same distances."""
    q0 = mobile_ur5.q_nominal
    world = ObstacleSet.from_obstacles([WALL])
    goal = q0 + np.array([3.0, 0, 0, 0, 0, 0, 0, 0, 0])
    planner = RRTConnect(Certifier(mobile_ur5), world, q0, goal, StripParams(replan_margin=0.01))
    rng = np.random.default_rng(3)
    chains = []
    for _ in range(12):  # motions toward, along and through the wall, 1-3 per chain
        Q = np.tile(q0, (int(rng.integers(2, 5)), 1))
        Q[:, 0] = np.sort(rng.uniform(-0.6, 1.6, len(Q)))
        Q[:, 4:] += rng.normal(0.0, 0.15, (len(Q), 5))
        chains.append(Q)
    sc = planner.certifier.self_collision
    anchors = Anchors.none(len(chains), sc.count, sc._rel_joint.shape[1])
    sizes: list[int] = []
    certify = planner.certifier.certify

    def counted(Q, *args, **kwargs):
        cert = certify(Q, *args, **kwargs)
        sizes.append(len(cert.Q))
        return cert

    monkeypatch.setattr(planner.certifier, "certify", counted)
    monkeypatch.setattr(planner_module, "CERTIFY_CONFIGS", 10**6)
    one, a_one = planner._certify_chains(chains, anchors)
    assert len(sizes) == 1
    cap = 40  # 2 motions of depth 4 (17 configurations each) and a start: a few chains a call
    monkeypatch.setattr(planner_module, "CERTIFY_CONFIGS", cap)
    sizes.clear()
    grouped, a_grouped = planner._certify_chains(chains, anchors)
    assert len(sizes) > 3 and max(sizes) <= cap, sizes
    assert sum(r for r, _ in one) > 0 and sum(r for r, _ in one) < sum(len(c) - 1 for c in chains)
    for (r1, m1), (r2, m2) in zip(one, grouped, strict=True):
        assert r1 == r2
        for (Q1, row1), (Q2, row2) in zip(m1, m2, strict=True):
            np.testing.assert_array_equal(Q1, Q2)
            np.testing.assert_allclose(a_grouped.d[row2], a_one.d[row1], atol=1e-5)
            np.testing.assert_allclose(a_grouped.q[row2], a_one.q[row1], atol=1e-9)


def test_a_handover_search_offers_its_first_path_before_shortening_it(mobile_ur5):
    """With ``handover`` the search stops its slice when the trees meet: the first path is there
    (certified as the strip's own certificate has it, and free under coal) while the shortcut
    round is still to come; the path it ends with is no longer than the first."""
    q0 = mobile_ur5.q_nominal
    goal = q0 + np.array([3.0, 0, 0, 0, 0, 0, 0, 0, 0])
    world = ObstacleSet.from_obstacles([WALL])
    planner = RRTConnect(Certifier(mobile_ur5), world, q0, goal, StripParams(), seed=1, shortcuts=1, handover=True)
    while planner.first_path is None:
        assert planner.advance(1.0) == PLANNING
    first = planner.first_path
    assert planner.status == PLANNING and planner.path is None, "the shortcut round is still due"
    while planner.advance(1.0) == PLANNING:
        pass
    assert planner.status == FOUND
    cert = Certifier(mobile_ur5).certify(first, np.linspace(0, 1, len(first)), world, StripParams(insert_rounds=0))
    assert cert.valid
    judge = Judge(mobile_ur5, [WALL])
    for a, b in zip(first[:-1], first[1:], strict=True):
        assert not judge.segment_collides(a, b, samples=int(np.ceil(np.linalg.norm(b - a) / 0.01)) + 1)

    def length(P):
        return float(np.linalg.norm(np.diff(P, axis=0), axis=1).sum())

    assert length(planner.path) <= length(first) + 1e-9
    np.testing.assert_array_equal(planner.path[[0, -1]], first[[0, -1]])


def test_a_shortcut_round_is_certified_a_chunk_at_a_time_with_the_answers_of_one_call(mobile_ur5, monkeypatch):
    """A short slice certifies one shortcut pair of a round, not the whole round (the round of
    49 pairs had held a live strip 13-43 ms on a 4 ms slice): two searches alike up to their
    first path, one shortening in slices far shorter than a pair's certificate and one in long
    slices, end with the same path; the first certified one pair's motion a call, the other
    the round's pairs together."""
    q0 = mobile_ur5.q_nominal
    goal = q0 + np.array([3.0, 0, 0, 0, 0, 0, 0, 0, 0])
    world = ObstacleSet.from_obstacles([WALL])
    searches = [
        RRTConnect(Certifier(mobile_ur5), world, q0, goal, StripParams(), seed=1, shortcuts=2, handover=True)
        for _ in range(2)
    ]
    for planner in searches:
        while planner.first_path is None:
            assert planner.advance(1.0) == PLANNING
    np.testing.assert_array_equal(searches[0].first_path, searches[1].first_path)
    sizes: dict[int, list[int]] = {0: [], 1: []}
    for k, planner in enumerate(searches):
        certify = planner.certifier.certify

        def counted(Q, *args, _certify=certify, _sizes=sizes[k], **kwargs):
            _sizes.append(len(Q))
            return _certify(Q, *args, **kwargs)

        monkeypatch.setattr(planner.certifier, "certify", counted)
    slices = [0, 0]
    for k, budget in ((0, 1e-5), (1, 10.0)):
        while searches[k].advance(budget) == PLANNING:
            slices[k] += 1
    assert [s.status for s in searches] == [FOUND, FOUND]
    np.testing.assert_array_equal(searches[0].path, searches[1].path)
    assert max(sizes[0]) == 2, "one pair's motion (its two ends) a call"
    assert max(sizes[1]) > 2 and len(sizes[0]) > len(sizes[1])
    assert slices[0] > 2 * slices[1] + 2, slices


def test_a_lazy_search_certifies_the_motions_of_its_path_and_drops_those_that_fail(mobile_ur5):
    """The lazy search grows its trees with motions checked by their configurations only and
    certifies them on a path between the trees: some fail there (this seed meets the wall's
    edge), and those leave the search with their subtrees. The path it returns is certified as
    the strip's own certificate has it and free under coal; the eager search, on the same
    problem, gives the same guarantees."""
    q0 = mobile_ur5.q_nominal
    goal = q0 + np.array([3.0, 0, 0, 0, 0, 0, 0, 0, 0])
    world = ObstacleSet.from_obstacles([WALL])
    judge = Judge(mobile_ur5, [WALL])
    for lazy in (True, False):
        planner, _ = _plan(mobile_ur5, world, q0, goal, seed=0, lazy=lazy)
        assert planner.status == FOUND and planner.lazy is lazy
        dead = sum(int((~tree.alive[: tree.n]).sum()) for tree in planner.trees)
        assert (dead > 0) is lazy, "motions failed their certificate on a path (lazy), or none was unchecked (eager)"
        summary = planner.summary()
        assert summary["lazy"] is lazy and (summary["motions_dropped"] > 0) is lazy
        path = planner.path
        np.testing.assert_array_equal(path[[0, -1]], np.stack([q0, goal]))
        cert = Certifier(mobile_ur5).certify(path, np.linspace(0, 1, len(path)), world, StripParams(insert_rounds=0))
        assert cert.valid
        for a, b in zip(path[:-1], path[1:], strict=True):
            assert not judge.segment_collides(a, b, samples=int(np.ceil(np.linalg.norm(b - a) / 0.01)) + 1)
        if lazy:  # every live node's motion on the path was certified; dead nodes are never nearest
            for tree in planner.trees:
                assert all(tree.alive[tree.parent[j]] for j in range(tree.n) if tree.alive[j] and tree.parent[j] >= 0)
                probe = tree.X[np.flatnonzero(~tree.alive[: tree.n])]
                if len(probe):
                    assert tree.alive[tree.nearest(probe)].all()


def test_a_tree_drops_a_failed_motion_with_its_subtree():
    """Killing node k removes k and every descendant (children come after their parents), no
    other node."""
    sc_anchors = Anchors.none(1, 2, 1)
    tree = _Tree(np.zeros((1, 2)), sc_anchors)
    # 0 - 1 - 2 - 4, 0 - 3 - 5
    for q, parent in (((1, 0), 0), ((2, 0), 1), ((0, 1), 0), ((3, 0), 2), ((0, 2), 3)):
        tree.add(np.array(q, float), parent, np.array([q], float), sc_anchors.q[0], sc_anchors.d[0], certified=False)
    tree.kill(2)
    np.testing.assert_array_equal(tree.alive[: tree.n], [True, True, False, True, False, True])
    assert tree.nearest(np.array([[2.5, 0.0]]))[0] == 1, "the nearest live node, not the dead 2 or 4"
    tree.kill(3)
    np.testing.assert_array_equal(tree.alive[: tree.n], [True, True, False, False, False, False])


def test_a_configuration_is_free_with_a_margin_only_when_its_bodies_keep_it(mobile_ur5):
    """``Certifier.free`` with a margin: the nominal robot beside a ball is free with a margin
    below its clearance (the judge's exact distance) and not with one above it."""
    q0 = mobile_ur5.q_nominal
    ball = Obstacle(name="b", shape="sphere", radius=0.1, position=np.array([0.0, 1.0, 0.5]))
    world = ObstacleSet.from_obstacles([ball])
    certifier = Certifier(mobile_ur5)
    cert = certifier.certify(q0[None], np.zeros(1), world, StripParams(insert_rounds=0))
    d = Judge(mobile_ur5, [ball]).obstacle_distance(q0)
    assert 0.05 < d < 0.8, d
    assert certifier.free(cert, np.array([0]), 0.0)[0]
    assert certifier.free(cert, np.array([0]), 0.5 * d)[0], "the exact distances keep most of the clearance"
    assert not certifier.free(cert, np.array([0]), d + 0.005)[0], "no lower bound exceeds the true clearance"


def test_the_configuration_test_answers_as_a_certificate_of_each_configuration(mobile_ur5):
    """``Certifier.configurations_free`` (capsules first, bubbles and exact distances for the
    rest, self-collision for all) gives the answer of ``free`` on a certificate of the same
    configurations, with and without a margin, on random configurations around a ball and a
    box, some colliding, some within the margin, some clear."""
    rng = np.random.default_rng(3)
    q0 = mobile_ur5.q_nominal
    Q = q0 + rng.normal(scale=[0.3, 0.3, 0.5, 1.0, 1.0, 1.0, 1.5, 1.5, 1.5], size=(60, 9))
    Q = np.clip(Q, mobile_ur5.lower, mobile_ur5.upper)
    world = ObstacleSet.from_obstacles(
        [
            Obstacle(name="ball", shape="sphere", radius=0.15, position=np.array([0.4, 0.3, 0.6])),
            Obstacle(name="box", shape="box", size=np.array([0.3, 0.3, 0.3]), position=np.array([0.1, -0.6, 0.5])),
        ]
    )
    certifier = Certifier(mobile_ur5)
    rows = np.arange(len(Q))
    seen = set()
    for margin in (0.0, 0.04):
        fast, anchors = certifier.configurations_free(Q, world, margin)
        cert = certifier.certify(Q, rows.astype(float), world, StripParams(insert_rounds=0))
        np.testing.assert_array_equal(fast, certifier.free(cert, rows, margin))
        assert anchors.d.shape == (len(Q), certifier.self_collision.count)
        seen |= set(fast.tolist())
    assert seen == {True, False}, "the sample holds free and blocked configurations"


def _ball_above_hand(panda, q, clear) -> Obstacle:
    """A ball 25 cm above the Panda's hand at ``q``, its radius grown (bisection) while
    ``clear(ball)`` holds: as close to the hand as that test allows."""
    judge0 = Judge(panda, [])
    pin.framesForwardKinematics(judge0.model, judge0.data, q)
    centre = judge0.data.oMf[judge0.model.getFrameId("panda_hand")].translation + np.array([0.0, 0.0, 0.25])
    lo, hi = 0.05, 0.6
    for _ in range(50):
        r = 0.5 * (lo + hi)
        lo, hi = (r, hi) if clear(Obstacle(name="ball", shape="sphere", radius=r, position=centre)) else (lo, r)
    return Obstacle(name="ball", shape="sphere", radius=lo, position=centre)


def _assert_certified_and_free(panda, path, world, judge, resolution) -> None:
    """The path is certified with no insertions, and coal finds no collision every
    ``resolution`` [rad] along it."""
    cert = Certifier(panda).certify(path, np.linspace(0, 1, len(path)), world, StripParams(insert_rounds=0))
    assert cert.valid
    for a, b in zip(path[:-1], path[1:], strict=True):
        assert not judge.segment_collides(a, b, samples=int(np.ceil(np.linalg.norm(b - a) / resolution)) + 1)


@pytest.mark.parametrize("root_floor", ["default", "ordinary"])
def test_a_lazy_search_reaches_a_goal_a_twentieth_of_a_millimetre_from_a_ball(panda, monkeypatch, root_floor):
    """A goal whose hand's hull is 0.05 mm from a ball (a reaction-bench layout had one): the
    goal tree's root steps shrink below the ordinary floor and the search gets out of it; with
    the ordinary floor for the root too, it does not within the same budget."""
    from estrip_core import planner as planning

    if root_floor == "ordinary":
        monkeypatch.setattr(planning, "ROOT_STEP_FLOOR", planning.STEP_FLOOR)
    goal = panda.q_nominal.copy()
    certifier = Certifier(panda)  # the hull's clearance, what the certificate sees
    ball = _ball_above_hand(
        panda, goal, lambda b: certifier.configurations_free(goal[None], ObstacleSet.from_obstacles([b]), 5e-5)[0][0]
    )
    judge = Judge(panda, [ball])
    assert 0.0 < judge.obstacle_distance(goal) < 1e-3
    world = ObstacleSet.from_obstacles([ball])
    start = goal - np.array([1.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])[: panda.nq]
    planner, _ = _plan(panda, world, start, goal, budget=6.0, seed=0, lazy=True)
    if root_floor == "ordinary":
        assert planner.status == FAILED and planner.trees[1].scale[0] == pytest.approx(planning.STEP_FLOOR)
        return
    assert planner.status == FOUND, planner.summary()
    assert planner.trees[1].scale[0] < planning.STEP_FLOOR, "the goal's steps went below the ordinary floor"
    _assert_certified_and_free(panda, planner.path, world, judge, 0.002)


def test_a_lazy_search_leaves_a_tight_start_in_shorter_steps(panda):
    """A start whose hand is about a millimetre from a ball: no full step out of it certifies
    (the motion must keep the hand inside bubbles of about its clearance), so the steps from the
    start halve where motions fail and the search gets out; the path is certified and free
    under coal, its first motion shorter than a full step."""
    q0 = panda.q_nominal.copy()
    ball = _ball_above_hand(panda, q0, lambda b: Judge(panda, [b]).obstacle_distance(q0) > 0.001)
    judge = Judge(panda, [ball])
    assert 0.0005 < judge.obstacle_distance(q0) < 0.002
    world = ObstacleSet.from_obstacles([ball])
    goal = q0 + np.array([1.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])[: panda.nq]
    planner, _ = _plan(panda, world, q0, goal, budget=30.0, seed=0, lazy=True)
    assert planner.status == FOUND, planner.summary()
    assert planner.trees[0].scale[0] < 1.0, "the steps from the start were shortened"
    path = planner.path
    assert np.linalg.norm(path[1] - path[0]) < planner.step
    _assert_certified_and_free(panda, path, world, judge, 0.005)
