"""Self-collision certificates: pruned pairs really never collide; certified motions never self-collide."""

import numpy as np
import pinocchio as pin
import pytest

from estrip_core import ElasticStrip, ObstacleSet, StripParams, load_robot
from estrip_core.selfcollision import SelfCollision

from .judge import Judge


@pytest.mark.parametrize("name", ["mobile_ur5", "ur5", "z1"])
def test_pruned_pairs_never_collide_over_their_joint_range(name):
    robot = load_robot(name)
    sc = SelfCollision(robot)
    assert sc.pruned, "these robots have single-joint pairs that the sweep certifies"
    gm = robot.collision_model
    names = [g.name for g in gm.geometryObjects]
    model, data = robot.model, robot.model.createData()
    gd = pin.GeometryData(gm)
    index = {(names[p.first], names[p.second]): k for k, p in enumerate(gm.collisionPairs)}
    rng = np.random.default_rng(0)
    for pair in sc.pruned:
        k = index[pair]
        for _ in range(300):
            q = rng.uniform(np.maximum(robot.lower, -np.pi), np.minimum(robot.upper, np.pi))
            pin.forwardKinematics(model, data, q)
            pin.updateGeometryPlacements(model, data, gm, gd)
            assert pin.computeDistance(gm, gd, k).min_distance > 0.0, f"{name}: {pair} collides at {q}"


@pytest.mark.parametrize("name", ["mobile_ur5", "panda", "mobile_panda"])
def test_certified_motions_never_self_collide(name):
    robot = load_robot(name)
    rng = np.random.default_rng(1)
    judge = Judge(robot, [])
    empty = ObstacleSet.from_obstacles([])
    lo, hi = np.maximum(robot.lower, -3.0), np.minimum(robot.upper, 3.0)
    certified = 0
    for _ in range(120):
        q0 = np.clip(robot.q_nominal + rng.normal(size=robot.nq) * 0.8, lo, hi)
        q1 = np.clip(q0 + rng.normal(size=robot.nq) * rng.choice([0.05, 0.2, 0.6]), lo, hi)
        strip = ElasticStrip(robot, np.stack([q0, q1]), 2, StripParams(min_configs=2))
        if strip.certify(empty)[0]:
            certified += 1
            assert not judge.segment_collides(q0, q1, samples=60)
    assert certified > 20


def _disc_and_post_robot(n_joints: int = 2):
    """A revolute disc whose spine starts at its joint origin, and a tiny post on its rim's path."""
    import coal

    from estrip_core.robot import Robot
    from estrip_core.spines import build_spines

    model = pin.Model()
    j1 = model.addJoint(0, pin.JointModelRX(), pin.SE3.Identity(), "j1")
    model.appendBodyToJoint(j1, pin.Inertia(1.0, np.zeros(3), np.eye(3) * 1e-2), pin.SE3.Identity())
    if n_joints == 2:
        j2 = model.addJoint(j1, pin.JointModelRY(), pin.SE3(np.eye(3), np.array([0, 0, 0.05])), "j2")
        model.appendBodyToJoint(j2, pin.Inertia(0.1, np.zeros(3), np.eye(3) * 1e-3), pin.SE3.Identity())
    model.lowerPositionLimit = -np.ones(n_joints) * 3.0
    model.upperPositionLimit = np.ones(n_joints) * 3.0
    model.addFrame(pin.Frame("tool", j1, 0, pin.SE3.Identity(), pin.FrameType.OP_FRAME))
    gm = pin.GeometryModel()
    radius, length = 0.05, 0.01  # a wide, short disc from the joint origin along +z
    disc = pin.GeometryObject(
        "disc", j1, pin.SE3(np.eye(3), np.array([0, 0, length / 2])), coal.Cylinder(radius, length)
    )
    gm.addGeometryObject(disc)
    rim = np.array([0, radius, length])
    half, penetration = 0.002, 0.0005
    post_at = rim / np.linalg.norm(rim) * (np.linalg.norm(rim) + half - penetration)
    gm.addGeometryObject(pin.GeometryObject("post", 0, pin.SE3(np.eye(3), post_at), coal.Box(*(3 * [2 * half]))))
    gm.addCollisionPair(pin.CollisionPair(0, 1))
    q_nominal = np.full(n_joints, 0.5) if n_joints == 1 else np.array([0.5, 0.0])
    return Robot("disc", model, gm, gm, build_spines(gm), "tool", q_nominal)


@pytest.mark.parametrize("n_joints", [1, 2])
def test_rim_of_a_body_whose_spine_starts_at_its_joint_is_bounded(n_joints):
    # Regression: the rim of the disc moves at radius x speed even though the spine end sits on
    # the axis; the motion q0 -> q1 sweeps the rim through the post and must not be certified.
    robot = _disc_and_post_robot(n_joints)
    q0, q1 = np.full(n_joints, -0.3), np.full(n_joints, 0.3)
    if n_joints == 2:
        q0[1] = q1[1] = 0.0
    judge = Judge(robot, [])
    assert not judge.collides(q0) and not judge.collides(q1)
    assert judge.segment_collides(q0, q1, samples=400)
    strip = ElasticStrip(robot, np.stack([q0, q1]), 2, StripParams(min_configs=2))
    assert not strip.certify(ObstacleSet.from_obstacles([]))[0]


@pytest.mark.parametrize("name", ["mobile_ur5", "panda"])
def test_anchored_bounds_stay_below_the_real_distance(name):
    """d(q') - rel . |q - q'| (an anchor's exact distance reused at a nearby configuration) never
    exceeds coal's distance between the real meshes at q, and near q' it is nearly as tight as a
    fresh computation."""
    from estrip_core.kinematics import BatchKinematics
    from estrip_core.selfcollision import Anchors
    from estrip_core.spines import world_ends

    robot = load_robot(name)
    sc = SelfCollision(robot)
    gm = robot.collision_model
    model, data, gd = robot.model, robot.model.createData(), pin.GeometryData(gm)
    index = [gm.findCollisionPair(pin.CollisionPair(int(a), int(b))) for a, b in sc.pairs]
    rng = np.random.default_rng(3)
    lo, hi = np.maximum(robot.lower, -3.0), np.minimum(robot.upper, 3.0)
    kin = BatchKinematics(robot, 8)
    every, row = np.arange(sc.count), np.zeros(sc.count, dtype=int)
    tight, checked = 0, 0
    for _ in range(25):
        q0 = rng.uniform(lo, hi)[None]
        exact0 = sc.exact(q0, row, every)
        anchors = Anchors(sc.anchor_joints(q0, row, every)[None], exact0[None])
        for scale in (0.002, 0.02, 0.2, 1.0):
            q = np.clip(q0 + rng.normal(size=q0.shape) * scale, lo, hi)
            k = kin.compute(q, jacobians=False)
            A, B = world_ends(robot.spines, k.joint_pos, k.joint_rot)
            bound = sc.distances(q, A, B, anchors).d[0]
            pin.forwardKinematics(model, data, q[0])
            pin.updateGeometryPlacements(model, data, gm, gd)
            real = np.array([pin.computeDistance(gm, gd, k).min_distance for k in index])
            assert np.all(bound <= real + 1e-9), (name, scale, np.max(bound - real))
            checked += len(real)
            if scale == 0.002:
                tight += int(np.sum((bound > 0) & (np.abs(bound - exact0) < 0.02)))
    assert checked > 1000 and tight > 100  # the bound is used, not vacuous


@pytest.mark.parametrize("name", ["mobile_ur5", "panda"])
def test_the_tight_relative_motion_bounds_how_far_a_pair_closes_in(name):
    """Along the straight motion q0 -> q1 the distance of a pair's bodies (coal, real meshes)
    never drops below its value at either end minus the Jacobian-lever bound of their relative
    motion, which is never looser than the chain-length bound and usually much tighter."""
    from estrip_core.kinematics import BatchKinematics
    from estrip_core.spines import world_ends

    robot = load_robot(name)
    sc = SelfCollision(robot)
    gm = robot.collision_model
    model, data, gd = robot.model, robot.model.createData(), pin.GeometryData(gm)
    index = [gm.findCollisionPair(pin.CollisionPair(int(a), int(b))) for a, b in sc.pairs]
    rng = np.random.default_rng(8)
    lo, hi = np.maximum(robot.lower, -3.0), np.minimum(robot.upper, 3.0)
    batch = BatchKinematics(robot, 2)
    ratios = []
    for _ in range(20):
        q0 = rng.uniform(lo, hi)
        q1 = np.clip(q0 + rng.normal(size=robot.nq) * rng.choice([0.02, 0.1, 0.3]), lo, hi)
        Q = np.stack([q0, q1])
        kin = batch.compute(Q, jacobians=True)
        A, B = world_ends(robot.spines, kin.joint_pos, kin.joint_rot)
        X = np.concatenate([A, B], axis=1)
        every = np.arange(sc.count)
        tight = sc.relative_motion_at(Q, kin.J, X, np.zeros_like(every), np.ones_like(every), every)
        loose = sc.relative_motion((q1 - q0)[None])[0]
        assert np.all(tight <= loose + 1e-12)
        d = []
        for s in np.linspace(0.0, 1.0, 41):
            pin.forwardKinematics(model, data, q0 + s * (q1 - q0))
            pin.updateGeometryPlacements(model, data, gm, gd)
            d.append([pin.computeDistance(gm, gd, k).min_distance for k in index])
        d = np.array(d)  # (41, P)
        floor = np.maximum(d[0] - tight, d[-1] - tight)
        assert np.all(d.min(axis=0) >= floor - 1e-6), np.max(floor - d.min(axis=0))
        moved = loose > 1e-4
        ratios.append(np.median(tight[moved] / loose[moved]))
    assert np.median(ratios) < 0.8


@pytest.mark.parametrize("name", ["mobile_ur5", "panda", "panda_collision"])
def test_the_compiled_pair_distances_are_coals_lower_bounds(name):
    """With the configurations' joint placements, the pairs of two vertex sets get GJK's
    separating-plane bound (compiled) instead of coal's distance: never above coal's distance of
    the same convex hulls (nor the real meshes'), within 1e-4 m of it where they are apart, and
    not positive where they touch; pairs with a curved primitive fall back to coal."""
    from estrip_core.kinematics import BatchKinematics

    robot = load_robot(name)
    sc = SelfCollision(robot)
    kin = BatchKinematics(robot, 64)
    rng = np.random.default_rng(11)
    lo, hi = np.maximum(robot.lower, -3.0), np.minimum(robot.upper, 3.0)
    Q = rng.uniform(lo, hi, size=(64, robot.model.nq))
    k = kin.compute(Q, jacobians=False)
    ci = np.repeat(np.arange(len(Q)), sc.count)
    pi = np.tile(np.arange(sc.count), len(Q))
    coal = sc.exact(Q, ci, pi)  # no placements: coal, one call per entry
    compiled = sc.exact(Q, ci, pi, (k.joint_pos, k.joint_rot))
    assert np.isfinite(compiled).all()
    assert np.all(compiled <= np.maximum(coal, 0.0) + 1e-9), np.max(compiled - coal)
    apart = coal > 1e-3
    assert apart.sum() > 100 and np.max(coal[apart] - compiled[apart]) < 1e-4
    assert np.all(compiled[coal <= 0.0] <= 0.0)
    curved = np.diff(sc._offsets)[sc.pairs].min(axis=1) == 0  # panda_collision's capsules: all of them
    np.testing.assert_array_equal(compiled[curved[pi]], coal[curved[pi]])
    if name != "panda_collision":
        assert not curved.any() and (coal <= 0.0).any()  # the overlap branch is exercised too


@pytest.mark.parametrize("name", ["mobile_ur5", "panda"])
def test_the_compiled_first_order_test_is_the_chain_length_bound(name):
    """first_order's bounds are relative_motion's, and its answers and count the test
    d_i + d_j - 2 margin > L, on motions that pass and fail."""
    robot = load_robot(name)
    sc = SelfCollision(robot)
    rng = np.random.default_rng(4)
    lo, hi = np.maximum(robot.lower, -3.0), np.minimum(robot.upper, 3.0)
    Q = rng.uniform(lo, hi, (12, robot.nq))
    d = rng.uniform(-0.05, 0.6, (12, sc.count))
    i, j = np.arange(11), np.arange(1, 12)
    for margin in (0.0, 0.02):
        L, ok, failed = sc.first_order(Q, i, j, d, margin)
        want_L = sc.relative_motion(Q[j] - Q[i])
        np.testing.assert_allclose(L, want_L, rtol=1e-12, atol=1e-15)
        want = d[i] + d[j] - 2.0 * margin > want_L
        near = np.abs(d[i] + d[j] - 2.0 * margin - want_L) < 1e-9  # rounding may decide there
        np.testing.assert_array_equal(ok[~near], want[~near])
        assert failed == int((~ok).sum()) and 0 < failed < ok.size
