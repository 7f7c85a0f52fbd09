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
