"""The forces' capsule distances skip the capsules a bubble already puts beyond d0.

A certificate against primitives computes the bubble at every spine's midpoint; its radius less
half the spine's length and the capsule's radius bounds the capsule's clearance to every
obstacle from below (:meth:`ProtectiveHulls.clearance_bound`). The strip's evaluation passes
those bounds to :func:`spine_distances`, which then resolves no obstacle for a capsule known to
be beyond d0. Nothing within d0 may change: the forces read only those pairs."""

import numpy as np
import pytest

from estrip_core import ElasticStrip, Obstacle, ObstacleSet, StripParams
from estrip_core.certificate import Certifier
from estrip_core.distance import spine_distances


def _world(robot, Q, rng, count=6) -> ObstacleSet:
    """Spheres and boxes 0-40 cm from random spines of the configurations Q."""
    strip = ElasticStrip(robot, Q[[0, -1]], n_configs=2, params=StripParams(min_configs=2))
    out = []
    for k in range(count):
        c = rng.integers(len(Q))
        A, B = strip.certifier.spine_ends(strip.certifier.kin.compute(Q[c : c + 1], jacobians=False))
        s = rng.integers(A.shape[1])
        direction = rng.normal(size=3)
        direction /= np.linalg.norm(direction)
        size = rng.uniform(0.03, 0.12)
        position = 0.5 * (A[0, s] + B[0, s]) + direction * (robot.spines.radius[s] + size + rng.uniform(0.0, 0.4))
        if k % 2:
            out.append(Obstacle(f"b{k}", "box", position=position, size=np.full(3, 1.5 * size)))
        else:
            out.append(Obstacle(f"s{k}", "sphere", position=position, radius=size))
    return ObstacleSet.from_obstacles(out)


@pytest.mark.parametrize("name", ["mobile_ur5", "panda"])
def test_the_bubble_bound_is_a_lower_bound_and_changes_nothing_within_the_margin(name, request):
    robot = request.getfixturevalue(name)
    certifier = Certifier(robot)
    rng = np.random.default_rng(11)
    d0 = 0.3
    skipped = resolved = 0
    for _ in range(20):
        q0 = np.clip(robot.q_nominal + rng.normal(size=robot.nq) * 0.4, robot.lower, robot.upper)
        Q = np.clip(q0 + np.cumsum(rng.normal(size=(8, robot.nq)) * 0.05, axis=0), robot.lower, robot.upper)
        world = _world(robot, Q, rng)
        cert = certifier.certify(Q, np.linspace(0, 1, len(Q)), world, StripParams(insert_rounds=0))
        known = cert.hulls.clearance_bound()
        assert np.isfinite(known).all()  # every configuration's level-0 bubbles were computed
        exact = spine_distances(cert.A, cert.B, robot.spines.radius, world)  # every pair resolved
        assert (known <= exact.clearance.min(axis=2) + 1e-12).all()  # a lower bound on every obstacle
        plain = spine_distances(cert.A, cert.B, robot.spines.radius, world, d0)
        fast = spine_distances(cert.A, cert.B, robot.spines.radius, world, d0, known)
        within = plain.clearance <= d0
        np.testing.assert_array_equal(fast.clearance <= d0, within)
        for a, b in ((fast.clearance, plain.clearance), (fast.normal, plain.normal), (fast.point, plain.point)):
            np.testing.assert_array_equal(a[within], b[within])
        # Beyond d0 both are lower bounds above it; the skipped capsules report the bubble's.
        beyond = ~within
        assert (fast.clearance[beyond] > d0).all()
        assert (fast.clearance <= exact.clearance + 1e-12).all()
        skip = known > d0
        bound = np.broadcast_to(known[..., None], fast.clearance.shape)
        np.testing.assert_array_equal(fast.clearance[skip], bound[skip])
        skipped += int(skip.sum())
        resolved += int((~skip).sum())
    assert skipped > 0 and resolved > 0, (skipped, resolved)


def test_a_bound_below_the_margin_or_unknown_skips_nothing(panda):
    robot = panda
    rng = np.random.default_rng(3)
    Q = np.clip(robot.q_nominal + rng.normal(size=(4, robot.nq)) * 0.3, robot.lower, robot.upper)
    world = _world(robot, Q, rng)
    certifier = Certifier(robot)
    A, B = certifier.spine_ends(certifier.kin.compute(Q, jacobians=False))
    plain = spine_distances(A, B, robot.spines.radius, world, 0.3)
    for known in (np.full(A.shape[:2], 0.3), np.full(A.shape[:2], np.nan), np.full(A.shape[:2], -1.0)):
        same = spine_distances(A, B, robot.spines.radius, world, 0.3, known)
        np.testing.assert_array_equal(same.clearance, plain.clearance)
        np.testing.assert_array_equal(same.normal, plain.normal)


def test_the_strips_forces_are_those_of_fully_resolved_distances(mobile_ur5):
    """A strip among primitives close to its sweep, over updates with insertions: the evaluation
    that the next update's forces use holds, for every pair within d0, exactly the distances a
    fresh computation gives, and the displacement it yields is the one those give."""
    robot = mobile_ur5
    q0 = robot.q_nominal.copy()
    q1 = q0.copy()
    q1[0] = 2.0
    strip = ElasticStrip(robot, np.stack([q0, q1]), n_configs=12, params=StripParams(d0=0.3))
    inserted = skipped = 0
    for k in range(40):
        y = 0.85 - 0.012 * k  # a ball and a box close in on the drive from both sides
        world = ObstacleSet.from_obstacles(
            [
                Obstacle("ball", "sphere", position=[0.8, y, 0.5], radius=0.15),
                Obstacle("crate", "box", position=[1.4, -y, 0.4], size=[0.3, 0.3, 0.5]),
            ]
        )
        state = strip.step(world)
        inserted += state.insertions
        ev = strip._eval
        assert ev is not None and ev.clearance is not None and ev.normal is not None and ev.point is not None
        fresh = spine_distances(state.spine_a, state.spine_b, robot.spines.radius, world, 0.3)
        within = fresh.clearance <= 0.3
        np.testing.assert_array_equal(ev.clearance <= 0.3, within)
        for a, b in ((ev.clearance, fresh.clearance), (ev.normal, fresh.normal), (ev.point, fresh.point)):
            np.testing.assert_array_equal(a[within], b[within])
        skipped += int((ev.clearance != fresh.clearance).any(axis=2).sum())
        resolved_ev = type(ev)(
            ev.Q, ev.world, ev.d0, ev.kin, fresh.clearance, fresh.normal, fresh.point, ev.self_d, ev.self_pa, ev.self_pb
        )
        np.testing.assert_array_equal(
            strip._displacement(ev, strip._r, strip.params), strip._displacement(resolved_ev, strip._r, strip.params)
        )
    assert inserted > 0 and skipped > 0, (inserted, skipped)
