"""The elastic strip's behaviour: the paper's Fig. 7 as a test, insertion/removal, invalid worlds."""

import dataclasses

import numpy as np
import pytest

from estrip_core import ElasticStrip, Obstacle, ObstacleSet, StripParams, load_scene
from estrip_core.scene import shipped_scenes

from .judge import Judge, joint_points

PLAN = np.array([[0, 0, 0, 0, -1.2, 1.5, -0.3, 1.57, 0], [3, 0, 0, 0, -1.2, 1.5, -0.3, 1.57, 0]], dtype=float)


def _deviation_from_plan(robot, strip_Q, plan_path):
    """Largest distance of a joint frame of the strip from the planned sweep of that frame [m]."""
    s = np.linspace(0, 1, 301)
    dense = plan_path[0] + s[:, None] * (plan_path[-1] - plan_path[0])
    plan_pts = joint_points(robot, dense)  # (301, J, 3)
    pts = joint_points(robot, strip_Q)  # (n, J, 3)
    return float(np.max([np.min(np.max(np.linalg.norm(plan_pts - p, axis=2), axis=1)) for p in pts]))


@pytest.fixture(scope="module")
def crossing_run(mobile_ur5):
    """The shipped crossing scene, stepped as ``estrip run`` does; every state kept."""
    scene = load_scene(shipped_scenes()["crossing"])
    strip = ElasticStrip(mobile_ur5, scene.path, scene.n_configs, scene.params)
    states, worlds = [], []
    for k in range(int(round(scene.duration / scene.dt))):
        t = (k + 1) * scene.dt
        world = ObstacleSet.from_obstacles(scene.obstacles, t)
        for _ in range(scene.updates_per_step):
            state = strip.step(world)
        states.append(state)
        worlds.append(t)
    return scene, states, worlds


def test_crossing_deforms_away_stays_valid_and_recovers(mobile_ur5, crossing_run):
    scene, states, times = crossing_run
    assert all(s.valid and s.status == "valid" for s in states), "the strip must stay valid at every step"
    planned_collides = 0
    for k in range(0, len(states), 5):
        judge = Judge(mobile_ur5, list(scene.obstacles), times[k])
        Q = states[k].configurations
        assert not judge.strip_collides(Q, samples=4), f"step {k}: a valid strip collides"
        if judge.strip_collides(np.linspace(PLAN[0], PLAN[1], scene.n_configs), samples=2):
            planned_collides += 1
    assert planned_collides >= 5, "the original path must collide while the ball crosses it"
    peak = max(_deviation_from_plan(mobile_ur5, states[k].configurations, PLAN) for k in range(100, 250, 10))
    assert peak > 0.15, f"the strip must deform away from the ball (peak deviation {peak:.3f} m)"
    final = _deviation_from_plan(mobile_ur5, states[-1].configurations, PLAN)
    assert final < 0.02, f"after the ball left, the strip must return within 2 cm (got {final:.4f} m)"


def test_start_and_goal_are_held(crossing_run):
    _, states, _ = crossing_run
    for s in states[::25]:
        np.testing.assert_array_equal(s.configurations[0], PLAN[0])
        np.testing.assert_array_equal(s.configurations[-1], PLAN[1])


def test_state_is_frozen(crossing_run):
    state = crossing_run[1][-1]
    with pytest.raises(ValueError):
        state.configurations[0, 0] = 1.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        state.valid = False
    assert state.bubbles.centre.flags.writeable is False
    assert state.connected.shape == (state.n_configs - 1,)
    assert state.joint_positions.shape == (state.n_configs, 9, 3)


def test_no_obstacles_leave_the_plan_alone(mobile_ur5):
    strip = ElasticStrip(mobile_ur5, PLAN, 16)
    world = ObstacleSet.from_obstacles([])
    for _ in range(50):
        state = strip.step(world)
    assert state.valid and state.n_configs == 16
    np.testing.assert_allclose(state.configurations, np.linspace(PLAN[0], PLAN[1], 16), atol=1e-12)
    assert state.min_clearance == np.inf


def test_configurations_are_inserted_near_obstacles_and_removed_after(mobile_ur5):
    # Few configurations: a ball brought close disconnects consecutive hulls, so the strip
    # inserts configurations; when it leaves, the redundant ones are removed again.
    params = StripParams(min_configs=4)
    strip = ElasticStrip(mobile_ur5, PLAN, 4, params)
    ball = Obstacle(name="ball", shape="sphere", radius=0.15, position=np.array([1.5, 0.6, 0.6]))
    inserted = 0
    for _ in range(40):
        state = strip.step(ObstacleSet.from_obstacles([ball]))
        inserted += state.insertions
    assert inserted > 0 and state.n_configs > 4 and state.valid
    judge = Judge(mobile_ur5, [ball])
    assert not judge.strip_collides(state.configurations, samples=6)
    removed = 0
    for _ in range(200):
        state = strip.step(ObstacleSet.from_obstacles([]))
        removed += state.removals
    assert removed > 0 and state.n_configs == 4 and state.valid


def test_obstacle_inside_the_held_start_makes_the_strip_invalid_without_raising(mobile_ur5):
    strip = ElasticStrip(mobile_ur5, PLAN, 12)
    block = Obstacle(name="block", shape="box", size=np.array([0.4, 0.4, 0.4]), position=np.array([0.0, 0.0, 0.5]))
    for _ in range(5):
        state = strip.step(ObstacleSet.from_obstacles([block]))
        assert not state.valid and state.status == "invalid"
        assert state.min_clearance < 0
    state = strip.step(ObstacleSet.from_obstacles([]))
    assert state.valid, "the strip is certified again once the obstacle is gone"


def test_non_finite_world_is_never_certified(mobile_ur5):
    strip = ElasticStrip(mobile_ur5, PLAN, 8)
    world = ObstacleSet.from_obstacles(
        [Obstacle(name="b", shape="sphere", radius=0.1, position=np.array([1.0, 1.0, 1.0]))]
    )
    bad = dataclasses.replace(world, centre=np.array([[np.nan, 0.0, 0.0]]))
    before = strip.configurations
    state = strip.step(bad)
    assert not state.valid and state.status == "invalid"
    np.testing.assert_array_equal(state.configurations, before)
    assert strip.step(world).valid


def test_deformed_strip_never_leaves_joint_limits(ur5):
    scene = load_scene(shipped_scenes()["arm_only"])
    strip = ElasticStrip(ur5, scene.path, scene.n_configs, scene.params)
    for k in range(150):
        state = strip.step(ObstacleSet.from_obstacles(scene.obstacles, 0.03 * k))
        assert np.all(state.configurations >= ur5.lower) and np.all(state.configurations <= ur5.upper)


def test_spacing_is_rederived_from_the_plan_after_insertion(mobile_ur5):
    from estrip_core import forces

    strip = ElasticStrip(mobile_ur5, PLAN, 4, StripParams(min_configs=4))
    ball = Obstacle(name="ball", shape="sphere", radius=0.15, position=np.array([1.5, 0.6, 0.6]))
    for _ in range(5):
        state = strip.step(ObstacleSet.from_obstacles([ball]))
    assert state.n_configs > 4
    u = state.path_parameter
    assert np.all(np.diff(u) > 0)
    expected_pts = joint_points(mobile_ur5, strip.plan_at(u))
    d = strip._plan_spacing(u)
    np.testing.assert_allclose(d[:, : expected_pts.shape[1]], forces.plan_spacing(expected_pts), atol=1e-12)


@pytest.mark.parametrize("mode", ["free", "end_effector"])
def test_the_reference_kept_row_by_row_equals_a_fresh_one(mobile_ur5, mode):
    """The plan's reference (spacing, posture, task) is computed only for the path parameters the
    last one did not have: through insertions and removals it equals one computed afresh, bit
    for bit, with both kept and new rows in most updates that change the strip's size."""
    strip = ElasticStrip(mobile_ur5, PLAN, 4, StripParams(min_configs=4), task=mode)
    ball = Obstacle(name="ball", shape="sphere", radius=0.15, position=np.array([1.5, 0.6, 0.6]))
    sizes = []
    for k in range(60):
        state = strip.step(ObstacleSet.from_obstacles([ball] if k < 30 else []))
        sizes.append(state.n_configs)
        kept = strip._reference(strip._r)
        cache, strip._ref_cache = strip._ref_cache, None
        fresh = strip._reference(strip._r)
        strip._ref_cache = cache
        np.testing.assert_array_equal(kept.u, fresh.u)
        np.testing.assert_array_equal(kept.spacing, fresh.spacing)
        np.testing.assert_array_equal(kept.posture, fresh.posture)
        for f in dataclasses.fields(kept.task):
            np.testing.assert_array_equal(getattr(kept.task, f.name), getattr(fresh.task, f.name))
    assert max(sizes) > 4 and sizes[-1] == 4  # insertions, then removals


def test_incremental_insertion_certifies_what_a_fresh_certificate_does(mobile_ur5):
    """Midpoints inserted round by round (only their kinematics, hulls and bounds computed) give
    the connectedness a certificate of the final sequence computed from scratch gives."""
    from estrip_core.certificate import Certifier

    robot = mobile_ur5
    q0 = robot.q_nominal.copy()
    q1 = q0.copy()
    q1[0] += 2.0
    q1[3] += 1.2
    ball = Obstacle(name="ball", shape="sphere", radius=0.25, position=np.array([1.0, 0.55, 0.6]))
    world = ObstacleSet.from_obstacles([ball])
    u = np.linspace(0, 1, 6)
    Q = q0 + u[:, None] * (q1 - q0)
    certifier = Certifier(robot)
    grown = certifier.certify(Q, u, world, StripParams(min_configs=2, insert_rounds=4))
    assert grown.insertions > 0, "the case must insert"
    fresh = Certifier(robot).certify(grown.Q, grown.u, world, StripParams(min_configs=2, insert_rounds=0))
    np.testing.assert_array_equal(grown.connected, fresh.connected)
    np.testing.assert_allclose(grown.A, fresh.A, atol=1e-12)
    np.testing.assert_allclose(grown.kin.J, fresh.kin.J, atol=1e-12)


def test_recertifying_the_configurations_put_back_answers_as_a_fresh_certificate(mobile_ur5):
    """A partial deformation puts some configurations back and certifies only them and their
    pairs (``Certifier.recertify``): every pair's answer, the kinematics and the spine ends are
    those of a certificate of the whole new strip computed from scratch with the same prior,
    whether the changed configurations connect or not; ``before_insertions`` of a certificate
    that inserted is the certificate of the given strip alone."""
    from estrip_core.certificate import Certifier

    robot = mobile_ur5
    q0 = robot.q_nominal.copy()
    q1 = q0.copy()
    q1[0] += 2.0
    q1[3] += 1.2
    world = ObstacleSet.from_obstacles(
        [
            Obstacle(name="ball", shape="sphere", radius=0.2, position=np.array([1.0, 0.6, 0.6])),
            Obstacle(name="box", shape="box", size=np.array([0.3, 0.3, 0.8]), position=np.array([1.6, 1.4, 0.4])),
        ]
    )
    u = np.linspace(0, 1, 12)
    Q = q0 + u[:, None] * (q1 - q0)
    rng = np.random.default_rng(3)
    once = StripParams(min_configs=2, insert_rounds=0)
    certifier, fresh = Certifier(robot), Certifier(robot)
    prior = certifier.certify(Q, u, world, StripParams(min_configs=2, insert_rounds=3))
    assert prior.insertions > 0, "the case must insert"
    base = prior.before_insertions()
    alone = fresh.certify(Q, u, world, once, prior=prior)
    np.testing.assert_array_equal(base.connected, alone.connected)
    np.testing.assert_allclose(base.A, alone.A, atol=1e-12)
    outcomes = set()
    # The changed configurations come from a detour clear of the ball or from the blocked strip
    # again, so pairs connect and disconnect as they change.
    detour = Q.copy()
    detour[1:-1, 1] -= 0.4
    for _ in range(16):
        changed = np.sort(rng.choice(np.arange(1, len(Q) - 1), size=int(rng.integers(1, 4)), replace=False))
        step = base.Q.copy()
        step[changed] = np.where(rng.random(len(changed))[:, None] < 0.5, detour[changed], Q[changed])
        step[changed] += rng.normal(0.0, 0.02, (len(changed), robot.model.nq))
        got = certifier.recertify(base, step, changed, world, prior=prior)
        want = fresh.certify(step, u, world, once, prior=prior)
        np.testing.assert_array_equal(got.connected, want.connected)
        np.testing.assert_allclose(got.A, want.A, atol=1e-12)
        np.testing.assert_allclose(got.B, want.B, atol=1e-12)
        np.testing.assert_allclose(got.kin.J, want.kin.J, atol=1e-12)
        np.testing.assert_array_equal(got.Q, step)
        touched = np.unique(np.concatenate([changed - 1, changed]))
        outcomes.update(bool(c) for c in got.connected[touched])
        base = got
    assert outcomes == {True, False}, "the changes must both connect and disconnect pairs"


def _removal_tests(strip: ElasticStrip) -> dict[float, list[int]]:
    """The updates at which each configuration (by path parameter) is tested for removal, filled
    as the strip steps (a removal test certifies pairs (k-1, k+1) at ``removal_margin``)."""
    tested: dict[float, list[int]] = {}
    connected = strip.certifier.connected

    def recording(cert, i, j, margin=0.0):
        if margin == strip.params.removal_margin and len(i) and np.all(j - i == 2):
            for k in i + 1:
                tested.setdefault(float(cert.u[k]), []).append(strip._updates)
        return connected(cert, i, j, margin)

    strip.certifier.connected = recording
    return tested


def test_a_needed_configuration_is_tested_for_removal_less_and_less_often(mobile_ur5):
    """A configuration whose removal keeps failing (an obstacle stays beside the strip) is tested
    REMOVAL_RETRY updates later, then twice as late after each failure in a row, up to
    REMOVAL_BACKOFF doublings; once the obstacle has gone the strip is back to its size."""
    from estrip_core.strip import REMOVAL_BACKOFF, REMOVAL_RETRY

    params = StripParams(min_configs=4)
    strip = ElasticStrip(mobile_ur5, PLAN, 4, params)
    ball = Obstacle(name="ball", shape="sphere", radius=0.15, position=np.array([1.5, 0.6, 0.6]))
    tested = _removal_tests(strip)
    sizes = [strip.step(ObstacleSet.from_obstacles([ball] if k < 300 else [])).n_configs for k in range(340)]
    waits = [REMOVAL_RETRY << min(f, REMOVAL_BACKOFF) for f in range(6)]  # 8, 16, 32, 64, 64, 64
    kept = [np.diff(t).tolist() for t in tested.values() if len(t) >= 7]
    assert kept, f"no configuration was kept by the ball: {tested}"
    for gaps in kept:
        assert gaps[:6] == waits, gaps
    assert max(sizes[:300]) > 4 and sizes[-1] == 4


def _strip_beside_a_ball(robot) -> tuple[ElasticStrip, Obstacle, Obstacle]:
    """A 4-configuration strip, the ball that makes it insert, and a small sphere 4 m away."""
    strip = ElasticStrip(robot, PLAN, 4, StripParams(min_configs=4))
    ball = Obstacle(name="ball", shape="sphere", radius=0.15, position=np.array([1.5, 0.6, 0.6]))
    far = Obstacle(name="far", shape="sphere", radius=0.05, position=np.array([1.5, 5.0, 0.6]))
    return strip, ball, far


def test_obstacles_coming_and_going_every_update_retry_removals_no_more_than_every_retry_wait(mobile_ur5):
    """A world whose obstacles differ every update (a feed in which one flickers) retries the
    configurations kept by the ball at most once every REMOVAL_RETRY updates, not every update."""
    from estrip_core.strip import REMOVAL_RETRY

    strip, ball, far = _strip_beside_a_ball(mobile_ur5)
    tested = _removal_tests(strip)
    for k in range(200):
        strip.step(ObstacleSet.from_obstacles([ball] if k % 2 else [ball, far]))
    kept = [t for t in tested.values() if len(t) >= 3]
    assert kept, tested
    for t in kept:  # every update would be 200 tests; the fixed wait's 25, its own failures as many
        assert len(t) <= 2 * 200 // REMOVAL_RETRY + 2, t


def test_an_obstacle_added_retries_at_once_the_configurations_kept_waiting(mobile_ur5):
    strip, ball, other = _strip_beside_a_ball(mobile_ur5)
    tested = _removal_tests(strip)
    for _ in range(100):
        strip.step(ObstacleSet.from_obstacles([ball]))
    change = strip._updates + 1
    for _ in range(10):
        strip.step(ObstacleSet.from_obstacles([ball, other]))
    waiting = [t for t in tested.values() if len(t) >= 4]  # in the longest wait when the obstacle came
    assert waiting, tested
    for t in waiting:
        assert change in t, (change, t)
