"""The exact level of the certificate: convex-hull clearances where the bubbles are too coarse."""

import numpy as np
import pinocchio as pin
import pytest

from estrip_core import Obstacle, ObstacleSet, StripParams
from estrip_core.certificate import Certifier

from .judge import Judge


def _surface_points(robot, q, rng, k):
    """k random vertices of the robot's collision meshes (or primitive surfaces) at q [m]."""
    model, gm = robot.model, robot.collision_model
    data, gd = model.createData(), pin.GeometryData(gm)
    pin.forwardKinematics(model, data, q)
    pin.updateGeometryPlacements(model, data, gm, gd)
    out = []
    while len(out) < k:
        g = int(rng.integers(gm.ngeoms))
        geom = gm.geometryObjects[g].geometry
        if hasattr(geom, "vertices"):
            v = np.asarray(geom.vertices())
            local = v[rng.integers(len(v))] * np.asarray(gm.geometryObjects[g].meshScale)
        elif type(geom).__name__ == "Box":
            local = np.asarray(geom.halfSide) * rng.choice([-1.0, 1.0], 3)
        else:
            continue
        out.append(gd.oMg[g].act(local))
    return np.array(out)


def _near_contact_case(robot, rng):
    """A configuration, a small step, and a small ball 1-5 cm outside the real geometry."""
    lo, hi = np.maximum(robot.lower, -2.5), np.minimum(robot.upper, 2.5)
    q0 = np.clip(robot.q_nominal + rng.normal(size=robot.nq) * 0.3, lo, hi)
    q1 = np.clip(q0 + rng.normal(size=robot.nq) * rng.choice([0.002, 0.01, 0.03]), lo, hi)
    for _ in range(50):
        p = _surface_points(robot, q0, rng, 1)[0]
        direction = rng.normal(size=3)
        direction /= np.linalg.norm(direction)
        r = float(rng.uniform(0.02, 0.08))
        ball = Obstacle(name="ball", shape="sphere", radius=r, position=p + direction * (r + rng.uniform(0.01, 0.05)))
        if not Judge(robot, [ball]).collides(q0):
            return q0, q1, ball
    return None


@pytest.mark.parametrize("name", ["mobile_ur5", "panda"])
def test_exact_clearances_are_lower_bounds_of_the_real_distance(name, request):
    """Every exact clearance is at most coal's distance between the real collision geometry and
    the obstacle (a convex hull contains its mesh)."""
    import coal

    robot = request.getfixturevalue(name)
    certifier = Certifier(robot)
    rng = np.random.default_rng(5)
    gm = robot.collision_model
    model, data, gd = robot.model, robot.model.createData(), pin.GeometryData(gm)
    checked = 0
    for _ in range(20):
        case = _near_contact_case(robot, rng)
        if case is None:
            continue
        q0, _, ball = case
        world = ObstacleSet.from_obstacles([ball])
        kin = certifier.kin.compute(q0[None], jacobians=False)
        A, B = certifier.spine_ends(kin)
        every = np.arange(robot.spines.count)
        exact = certifier.exact.distances(q0[None], A, B, np.zeros_like(every), every, world)
        pin.forwardKinematics(model, data, q0)
        pin.updateGeometryPlacements(model, data, gm, gd)
        sphere, place = coal.Sphere(ball.radius), pin.SE3(np.eye(3), ball.position)
        for s in every.tolist():
            real = coal.distance(
                gm.geometryObjects[s].geometry, gd.oMg[s], sphere, place, coal.DistanceRequest(), coal.DistanceResult()
            )
            assert exact[s] <= real + 1e-9, (name, s, exact[s], real)
            checked += 1
    assert checked > 100


@pytest.mark.parametrize("name", ["mobile_ur5", "panda"])
def test_near_contact_motions_are_certified_by_the_exact_level_and_never_collide(name, request):
    """Balls 1-5 cm outside the real geometry, inside the capsules: the bubbles alone cannot
    certify these motions, the exact level does, and every certified motion is free under a
    dense coal check of the real meshes."""
    robot = request.getfixturevalue(name)
    certifier = Certifier(robot)
    rng = np.random.default_rng(9)
    params = StripParams(min_configs=2, insert_rounds=0)
    exact_only, certified = 0, 0
    for _ in range(80):
        case = _near_contact_case(robot, rng)
        if case is None:
            continue
        q0, q1, ball = case
        world = ObstacleSet.from_obstacles([ball])
        Q = np.stack([q0, q1])
        cert = certifier.certify(Q, np.array([0.0, 1.0]), world, params)
        if not cert.connected[0]:
            continue
        certified += 1
        assert not Judge(robot, [ball]).segment_collides(q0, q1, samples=60), "certified but colliding"
        dev = certifier.motion.chord_deviation(Q, np.concatenate([cert.A, cert.B], axis=1), [0], [1], cert.kin.J)
        S = cert.A.shape[1]
        bubbles_alone, _ = cert.hulls.connected(np.array([0]), np.array([1]), np.maximum(dev[:, :S], dev[:, S:]))
        exact_only += not bubbles_alone[0]
    assert certified > 10 and exact_only > 5, (certified, exact_only)
