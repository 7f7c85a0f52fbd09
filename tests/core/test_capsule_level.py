"""The certificate's capsule level: in a world with a mesh or point cloud, a motion is first
tested with its spine capsules' clearances (``d_i + d_j > L``, the exact level's test with
lower bounds), which the strip's forces need anyway. It must decide no motion differently from
the bubbles and exact level alone, spare bubble queries, and hand the forces exactly the
distances they would have computed themselves."""

import numpy as np
import pytest
import trimesh

from estrip_core import ElasticStrip, Obstacle, ObstacleSet, StripParams
from estrip_core.certificate import Certifier
from estrip_core.distance import spine_distances
from estrip_core.meshes import mesh_geometry, points_geometry


def _mesh_world(robot, q, rng) -> ObstacleSet:
    """A box mesh and a small point cloud 0-25 cm from the robot's spines at q (both may touch
    the capsules; some cases put them through the real geometry)."""
    strip = ElasticStrip(robot, np.stack([q, q]), n_configs=2, params=StripParams(min_configs=2))
    A, B = strip.spine_ends()
    mids = 0.5 * (A[0] + B[0])
    box = trimesh.creation.box(rng.uniform(0.05, 0.3, 3))
    cloud = rng.normal(size=(200, 3)) * 0.05
    out = []
    for name, geometry in (("board", mesh_geometry(box.vertices, box.faces)), ("cloud", points_geometry(cloud))):
        s = rng.integers(len(mids))
        direction = rng.normal(size=3)
        direction /= np.linalg.norm(direction)
        position = mids[s] + direction * (robot.spines.radius[s] + rng.uniform(0.0, 0.25) + 0.1)
        shape = "mesh" if name == "board" else "points"
        out.append(Obstacle(name, shape, position=position, radius=0.01, geometry=geometry))
    return ObstacleSet.from_obstacles(out)


def _case(robot, rng):
    """A 6-configuration motion with steps of 0.5-5 cm / mrad and a mesh world near it."""
    lo, hi = np.maximum(robot.lower, -2.5), np.minimum(robot.upper, 2.5)
    q0 = np.clip(robot.q_nominal + rng.normal(size=robot.nq) * 0.3, lo, hi)
    steps = rng.normal(size=(5, robot.nq)) * rng.choice([0.005, 0.02, 0.05])
    Q = np.clip(q0 + np.vstack([np.zeros(robot.nq), np.cumsum(steps, axis=0)]), lo, hi)
    return Q, _mesh_world(robot, Q[2], rng)


@pytest.mark.parametrize("name", ["mobile_ur5", "panda"])
def test_the_capsule_level_decides_no_motion_differently_and_spares_bubbles(name, request):
    robot = request.getfixturevalue(name)
    certifier = Certifier(robot)
    rng = np.random.default_rng(5)
    params = StripParams(min_configs=2, insert_rounds=0)
    u = np.linspace(0.0, 1.0, 6)
    radii = {True: 0, False: 0}
    answers = {True: 0, False: 0}
    for _ in range(40):
        Q, world = _case(robot, rng)
        with_caps = certifier.certify(Q, u, world, params, capsules=True)
        without = certifier.certify(Q, u, world, params, capsules=False)
        np.testing.assert_array_equal(with_caps.connected, without.connected)
        rows = np.arange(len(Q))
        np.testing.assert_array_equal(certifier.free(with_caps, rows), certifier.free(without, rows))
        np.testing.assert_array_equal(
            certifier.connected(with_caps, rows[:-2], rows[2:], 0.01),
            certifier.connected(without, rows[:-2], rows[2:], 0.01),
        )
        for caps, cert in ((True, with_caps), (False, without)):
            radii[caps] += int(np.isfinite(cert.hulls._store).sum())  # bubble radii computed
            answers[caps] += int(cert.connected.sum())
    assert 0 < answers[True] < 40 * 5, answers  # both outcomes occur
    assert radii[True] < 0.7 * radii[False], radii


def test_the_forces_get_the_distances_they_would_compute_themselves(mobile_ur5):
    """A strip through a mesh world, with insertions and removals: every update's evaluation
    (the next update's forces) holds the capsule distances of the configurations it reports, row
    by row, as computing them afresh gives."""
    robot = mobile_ur5
    q0 = robot.q_nominal.copy()
    q1 = q0.copy()
    q1[0] = 2.0
    shelf = trimesh.creation.box((0.4, 0.6, 1.2))
    cloud = np.random.default_rng(2).normal(size=(300, 3)) * [0.1, 0.1, 0.3]
    strip = ElasticStrip(robot, np.stack([q0, q1]), n_configs=10, params=StripParams(d0=0.3))
    inserted = 0
    for k in range(40):
        y = 0.9 - 0.015 * k  # both close in on the drive from the side
        world = ObstacleSet.from_obstacles(
            [
                Obstacle("shelf", "mesh", position=[0.8, y, 0.6], geometry=mesh_geometry(shelf.vertices, shelf.faces)),
                Obstacle("cloud", "points", position=[1.4, -y, 0.5], radius=0.01, geometry=points_geometry(cloud)),
            ]
        )
        state = strip.step(world)
        inserted += state.insertions
        ev = strip._eval
        assert ev is not None and ev.clearance is not None
        fresh = spine_distances(state.spine_a, state.spine_b, robot.spines.radius, world, 0.3)
        within = fresh.clearance <= 0.3
        np.testing.assert_array_equal(ev.clearance <= 0.3, within)
        np.testing.assert_allclose(ev.clearance[within], fresh.clearance[within], rtol=0, atol=1e-12)
        np.testing.assert_allclose(ev.normal[within], fresh.normal[within], rtol=0, atol=1e-12)
        assert state.min_clearance == pytest.approx(float(fresh.clearance.min()), abs=1e-12)
    assert inserted > 0
