"""The swept-hull level of the certificate: second-order chord deviations and the hull of a body
at both ends of a motion (estrip_core.swept)."""

import coal
import numpy as np
import pinocchio as pin
import pytest

from estrip_core import ElasticStrip, Obstacle, ObstacleSet, StripParams
from estrip_core.certificate import Certifier

from .clutter import certified_sizes, falling_world
from .judge import Judge
from .test_exact import _surface_points


def _vertex_paths(robot, certifier, q0, q1, s, samples):
    """World positions of body s's hull vertices along q0 -> q1, shape (samples, V, 3)."""
    V = certifier.swept.V[certifier.swept.offsets[s] : certifier.swept.offsets[s + 1]]
    model, data = robot.model, robot.model.createData()
    j = int(robot.spines.joint[s])
    out = []
    for t in np.linspace(0.0, 1.0, samples):
        pin.forwardKinematics(model, data, q0 + t * (q1 - q0))
        M = data.oMi[j]
        out.append(V @ np.asarray(M.rotation).T + np.asarray(M.translation))
    return np.array(out)


@pytest.mark.parametrize("name", ["mobile_ur5", "panda"])
def test_deviation_bounds_every_vertex_path_and_is_second_order(name, request):
    """Every hull vertex stays within the bound of its chord along the motion (dense samples),
    for steps of 0.005-0.5 rad per joint; and the bound is quadratic in the step (halving the
    step quarters it), which is what lets the swept hull certify long chords."""
    robot = request.getfixturevalue(name)
    certifier = Certifier(robot)
    rng = np.random.default_rng(3)
    lo, hi = np.maximum(robot.lower, -2.5), np.minimum(robot.upper, 2.5)
    bodies = [s for s in range(robot.spines.count) if certifier.swept.offsets[s + 1] > certifier.swept.offsets[s]]
    checked = 0
    for k in range(40):
        q0 = np.clip(robot.q_nominal + rng.normal(size=robot.nq) * 0.5, lo, hi)
        step = rng.normal(size=robot.nq) * [0.005, 0.05, 0.5][k % 3]
        q1 = q0 + step
        Q = np.stack([q0, q1, q0 + 0.5 * step])
        for s in bodies[k % len(bodies) :: 3]:
            P = _vertex_paths(robot, certifier, q0, q1, s, 65)
            t = np.linspace(0.0, 1.0, 65)[:, None, None]
            seen = np.linalg.norm(P - ((1.0 - t) * P[0] + t * P[-1]), axis=2).max()
            bound = certifier.swept.deviation(Q, np.array([0]), np.array([1]), np.array([s]))[0]
            assert seen <= bound + 1e-12, (name, s, seen, bound)
            half = certifier.swept.deviation(Q, np.array([0]), np.array([2]), np.array([s]))[0]
            assert half == pytest.approx(bound / 4.0, rel=1e-9)
            checked += 1
    assert checked > 60


def _near_motion(robot, rng, shapes):
    """A configuration, a step of 1-8 cm of hand travel, and an obstacle 3-20 mm outside the real
    geometry at the start, not touching it anywhere along the motion (dense coal check)."""
    lo, hi = np.maximum(robot.lower, -2.5), np.minimum(robot.upper, 2.5)
    q0 = np.clip(robot.q_nominal + rng.normal(size=robot.nq) * 0.3, lo, hi)
    q1 = np.clip(q0 + rng.normal(size=robot.nq) * rng.choice([0.01, 0.03, 0.06]), lo, hi)
    for _ in range(50):
        p = _surface_points(robot, q0, rng, 1)[0]
        direction = rng.normal(size=3)
        direction /= np.linalg.norm(direction)
        shape = str(rng.choice(shapes))
        r = float(rng.uniform(0.02, 0.08))
        o = Obstacle(
            name="o",
            shape=shape,
            radius=r,
            size=np.full(3, 2.0 * r),
            length=2.0 * r,
            wxyz=rng.normal(size=4),
            position=p + direction * (r * (1.8 if shape == "box" else 1.0) + rng.uniform(0.003, 0.02)),
        )
        if not Judge(robot, [o]).collides(q0):
            return q0, q1, o
    return None


def _real_clearance_along(robot, q0, q1, o, s, samples=80):
    """coal's distance of body s's real collision geometry to obstacle o, least over dense
    samples of the motion [m]."""
    model, gm = robot.model, robot.collision_model
    data, gd = model.createData(), pin.GeometryData(gm)
    world = ObstacleSet.from_obstacles([o])
    shape, place = world.coal_geometry(0), pin.SE3(np.array(world.rot[0]), np.array(world.centre[0]))
    least = np.inf
    for t in np.linspace(0.0, 1.0, samples):
        pin.forwardKinematics(model, data, q0 + t * (q1 - q0))
        pin.updateGeometryPlacements(model, data, gm, gd)
        d = coal.distance(
            gm.geometryObjects[s].geometry, gd.oMg[s], shape, place, coal.DistanceRequest(), coal.DistanceResult()
        )
        least = min(least, d)
    return least


@pytest.mark.parametrize("name", ["mobile_ur5", "panda"])
def test_swept_clearance_is_a_lower_bound_along_the_motion_and_beats_the_first_order_test(name, request):
    """Motions that pass 3-20 mm from spheres, boxes, capsules and cylinders: the swept-hull
    clearance of each body is at most the real geometry's least distance over dense samples of
    the motion, and it certifies (> 0) many motions that ``d_i + d_j > L`` refuses."""
    robot = request.getfixturevalue(name)
    certifier = Certifier(robot)
    rng = np.random.default_rng(8)
    bounded = first_order_refused = swept_certified = 0
    for _ in range(60):
        case = _near_motion(robot, rng, ["sphere", "box", "capsule", "cylinder"])
        if case is None:
            continue
        q0, q1, o = case
        world = ObstacleSet.from_obstacles([o])
        Q = np.stack([q0, q1])
        kin = certifier.kin.compute(Q, jacobians=True)
        A, B = certifier.spine_ends(kin)
        S = robot.spines.count
        every = np.arange(S)
        _, arc = certifier.motion.bounds(Q, np.concatenate([A, B], axis=1), np.array([0]), np.array([1]), kin.J)
        turn = np.abs(Q[1] - Q[0]) @ certifier._turns.T.astype(float)
        L = np.maximum(arc[0, :S], arc[0, S:]) + robot.spines.radius * turn
        zeros, ones = np.zeros(S, dtype=int), np.ones(S, dtype=int)
        swept = certifier.swept.motion_clearance(Q, kin.joint_pos, kin.joint_rot, A, B, zeros, ones, every, L, world)
        d0 = certifier.exact.distances(kin.joint_pos, kin.joint_rot, A, B, zeros, every, world)
        d1 = certifier.exact.distances(kin.joint_pos, kin.joint_rot, A, B, ones, every, world)
        for s in every.tolist():
            if swept[s] > 0.05:
                continue  # far from the obstacle: nothing to learn here
            real = _real_clearance_along(robot, q0, q1, o, s)
            assert swept[s] <= max(real, 0.0) + 1e-9, (name, o.shape, s, swept[s], real)
            bounded += 1
            if swept[s] > 0.0 and d0[s] + d1[s] <= L[s]:
                first_order_refused += 1
            swept_certified += swept[s] > 0.0
    assert bounded > 40 and swept_certified > 20 and first_order_refused > 10, (
        bounded,
        swept_certified,
        first_order_refused,
    )


# A layout of issue 13's clutter family (bench/reaction.py, seed 0, layout 8): the Panda's start
# is 0.6 mm from a sphere and both ends' capsules are 2-3 cm inside spheres, so the bubbles certify
# nothing near them and the first-order test needs a configuration every centimetre there.
START = np.array([0.3415, -0.8517, -0.0913, -2.2673, 0.1313, 1.6989, 0.4532, 0.001, 0.0])
GOAL = np.array([2.0032, -0.2663, -0.3523, -1.8449, 0.0996, 2.2875, -0.0965, 0.001, 0.0])
SPHERES = (  # radius [m], centre [m]
    (0.0964, (0.2749, 0.1954, 0.7855)),
    (0.0948, (0.163, 0.2743, 0.7462)),
    (0.096, (0.4082, -0.0238, 0.7941)),
    (0.0817, (0.6238, -0.3749, 0.0565)),
    (0.1221, (0.2826, 0.251, 0.7718)),
    (0.1086, (-0.6156, 0.2707, 0.0569)),
    (0.0731, (-0.5699, 0.3982, 0.7522)),
    (0.0929, (-0.5812, 0.2619, 0.8375)),
)
FALLING = (0.1, (0.198, 0.2092, 1.6))  # descends 1 cm per frame


def _sizes(robot, swept: bool, frames: int = 40) -> list[int]:
    strip = ElasticStrip(robot, np.stack([START, GOAL]), 24, StripParams(min_configs=24), swept_hulls=swept)
    return certified_sizes(robot, strip, SPHERES, FALLING, frames, max_updates=60)


def test_a_strip_near_contact_needs_far_fewer_configurations_with_swept_hulls(panda):
    """Measured: 144 configurations with the first-order test (the planner's path it took is
    longer than max_configs, and nothing could be removed), 34 with the swept hulls; certified
    in every frame and free under the judge either way."""
    judge = Judge(panda, falling_world(SPHERES, FALLING, 0))
    assert not judge.collides(START) and not judge.collides(GOAL)
    first_order = _sizes(panda, swept=False)
    swept = _sizes(panda, swept=True)
    assert np.mean(swept[10:]) < 0.6 * np.mean(first_order[10:]), (np.mean(swept[10:]), np.mean(first_order[10:]))
