"""Capsule clearances carried from one certificate to the next in a world of meshes or points.

Against a mesh or a point cloud the certificate computes every configuration's capsule
distances, exact up to d0, as a hierarchy query per capsule and obstacle. From one update to the
next a configuration's spines move by millimetres: its previous clearances, less how far its
spines and the obstacles moved (:meth:`ObstacleSet.drift_from`,
:meth:`ProtectiveHulls.carried_bound`), bound the new ones from below, and a capsule known to be
beyond d0 is not queried. No capsule whose true clearance is within d0 may be skipped: the
forces and the capsule test read those."""

import dataclasses

import coal
import numpy as np
import pytest

from estrip_core import Obstacle, ObstacleSet, load_scene
from estrip_core.distance import spine_distances
from estrip_core.obstacles import POINT_RADIUS_FACTOR
from estrip_core.scene import shipped_scenes

from .judge import bvh
from .test_distance import _capsule_transform


def _turned(o: Obstacle, rng: np.random.Generator, step: float) -> Obstacle:
    """``o`` moved by up to ``step`` [m] and turned by up to ``step`` [rad] (its geometry kept)."""
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    half = 0.5 * rng.uniform(0.0, step)
    turn = np.concatenate([[np.cos(half)], np.sin(half) * axis])
    w1, v1, w2, v2 = turn[0], turn[1:], o.wxyz[0], o.wxyz[1:]
    wxyz = np.concatenate([[w1 * w2 - v1 @ v2], w1 * v2 + w2 * v1 + np.cross(v1, v2)])
    return dataclasses.replace(o, position=o.position + rng.uniform(-step, step, 3) / np.sqrt(3), wxyz=wxyz)


def _true_clearance(A, B, radius, world: ObstacleSet, obstacles: list[Obstacle]) -> np.ndarray:
    """Each capsule's (A[k], B[k], radius[k]) clearance to the nearest obstacle [m], shape (k,):
    exact, where the strip's own mesh and cloud distances are lower bounds within a tolerance
    (coal against a mesh's triangles, every point of a cloud, the kernel's own for primitives)."""
    out = np.full(len(A), np.inf)
    if len(A) == 0:
        return out
    for m, o in enumerate(obstacles):
        R, c = world.rot[m], world.centre[m]
        if o.shape == "points":
            P = o.geometry.vertices @ R.T + c  # (V, 3)
            ab = B - A
            t = np.clip(np.einsum("vx,kx->kv", P, ab) - np.einsum("kx,kx->k", A, ab)[:, None], 0, None)
            t = np.minimum(t / np.maximum(np.einsum("kx,kx->k", ab, ab), 1e-18)[:, None], 1.0)
            gap = np.linalg.norm(A[:, None] + t[..., None] * ab[:, None] - P[None], axis=2).min(axis=1)
            d = gap - POINT_RADIUS_FACTOR * o.radius - radius
        elif o.shape == "mesh":
            mesh, To = bvh(o.geometry.vertices, o.geometry.faces), coal.Transform3s(R, c)
            d = np.empty(len(A))
            for k in range(len(A)):
                if np.linalg.norm(B[k] - A[k]) > 1e-9:
                    T, length = _capsule_transform(A[k], B[k])
                else:  # a ball
                    T, length = coal.Transform3s(np.eye(3), 0.5 * (A[k] + B[k])), 0.0
                req, res = coal.DistanceRequest(), coal.DistanceResult()
                d[k] = coal.distance(coal.Capsule(radius[k], max(length, 1e-9)), T, mesh, To, req, res)
        else:
            one = ObstacleSet.from_obstacles([dataclasses.replace(o, motion=None, position=c)])
            d = spine_distances(A[:, None], B[:, None], np.zeros(1), one).clearance[:, 0, 0] - radius
        out = np.minimum(out, d)
    return out


def test_the_drift_bounds_how_far_every_point_of_an_obstacle_moved():
    scene = load_scene(shipped_scenes()["workshop"])
    rng = np.random.default_rng(3)
    before = list(scene.obstacles)
    after = [_turned(o, rng, 0.05) for o in before]
    a, b = ObstacleSet.from_obstacles(before), ObstacleSet.from_obstacles(after)
    drift = b.drift_from(a)
    assert drift is not None and drift.shape == (a.count,) and (drift > 0).all()
    for i, o in enumerate(before):
        if o.geometry is not None:  # every vertex of the mesh, in the obstacle's frame
            local = o.geometry.vertices
        else:  # points of a primitive's bounding ball
            x = rng.normal(size=(2000, 3))
            local = x / np.linalg.norm(x, axis=1, keepdims=True) * a.bounding_radius[i] * rng.uniform(0, 1, (2000, 1))
        p0 = local @ a.rot[i].T + a.centre[i]  # the poses the sets hold (a ball's from its motion)
        p1 = local @ b.rot[i].T + b.centre[i]
        assert np.linalg.norm(p1 - p0, axis=1).max() <= drift[i] + 1e-12
    np.testing.assert_array_equal(a.drift_from(a), np.zeros(a.count))
    # Other obstacles: no drift to speak of.
    renamed = ObstacleSet.from_obstacles([dataclasses.replace(before[0], name="other"), *before[1:]])
    assert renamed.drift_from(a) is None
    ball = next(k for k, o in enumerate(before) if o.shape == "sphere")
    grown = [dataclasses.replace(o, radius=o.radius * 2) if k == ball else o for k, o in enumerate(before)]
    assert ObstacleSet.from_obstacles(grown).drift_from(a) is None
    assert ObstacleSet.from_obstacles(before[:-1]).drift_from(a) is None


@pytest.mark.parametrize("name", ["workshop", "point_cloud", "so101_shelf"])
def test_carried_clearances_are_lower_bounds_and_change_nothing_within_d0(name):
    """Stepped with every mesh and cloud moving and turning a little each update, the adopted
    certificate's carried capsule clearances stay below the exact ones and beyond d0, the
    queried ones equal a fresh query bit for bit, and most capsules are carried (the test is
    not vacuous)."""
    scene = load_scene(shipped_scenes()[name])
    strip = scene.make_strip()
    rng = np.random.default_rng(5)
    obstacles = list(scene.obstacles)
    carried = total = 0
    for k in range(60):
        obstacles = [_turned(o, rng, 0.002) if o.geometry is not None else o for o in obstacles]
        world = ObstacleSet.from_obstacles(obstacles, (k + 1) * scene.dt)
        strip.step(world)
        cert = strip._cert
        assert cert is not None and cert.hulls.obstacles is world and cert.hulls.capsule_margin is not None
        d0 = cert.hulls.capsule_margin
        kept = cert.hulls.capsules()
        carry = cert.hulls._cap_known > d0  # (n, S) the capsules not queried
        if k % 6 == 0:
            c, s = np.nonzero(carry)
            true = _true_clearance(cert.A[c, s], cert.B[c, s], strip._radius[s], world, obstacles)
            assert (kept.clearance[c, s].min(axis=1) <= true + 1e-9).all()
        # The capsules queried are as a fresh query has them, bit for bit; the carried ones are
        # beyond d0 (and below the truth, above). A fresh query of a carried capsule may say
        # d0 or less: mesh and cloud distances are lower bounds within SEGMENT_TOLERANCE.
        fresh = spine_distances(cert.A, cert.B, strip._radius, world, d0)
        queried = ~carry
        for a, b in ((kept.clearance, fresh.clearance), (kept.normal, fresh.normal), (kept.point, fresh.point)):
            np.testing.assert_array_equal(a[queried], b[queried])
        assert (kept.clearance[carry] > d0).all()
        carried += int(carry.sum())
        total += cert.hulls._cap_known.size
    assert carried > 0.3 * total, f"{carried} of {total} capsules carried"


def test_nothing_is_carried_into_a_world_of_other_obstacles():
    scene = load_scene(shipped_scenes()["workshop"])
    strip = scene.make_strip()
    strip.step(ObstacleSet.from_obstacles(scene.obstacles, scene.dt))
    world = ObstacleSet.from_obstacles([dataclasses.replace(o, name=o.name + "2") for o in scene.obstacles], scene.dt)
    strip.step(world)
    assert np.isnan(strip._cert.hulls._cap_known).all()


def test_the_carried_bound_holds_for_spines_and_obstacles_moved_far():
    """Configurations moved by centimetres and obstacles moved and turned: the carried bound stays
    below every capsule's true clearance (and would not without either term)."""
    from estrip_core.hulls import ProtectiveHulls

    scene = load_scene(shipped_scenes()["workshop"])
    strip = scene.make_strip()
    rng = np.random.default_rng(8)
    before = list(scene.obstacles)
    w1 = ObstacleSet.from_obstacles(before)
    certifier = strip.certifier
    Q1 = strip.configurations
    Q2 = np.clip(Q1 + rng.normal(size=Q1.shape) * 0.04, strip.robot.lower, strip.robot.upper)
    A1, B1 = certifier.spine_ends(certifier.kin.compute(Q1, jacobians=False))
    A2, B2 = certifier.spine_ends(certifier.kin.compute(Q2, jacobians=False))
    after = [_turned(o, rng, 0.03) for o in before]
    w2 = ObstacleSet.from_obstacles(after)
    hulls = ProtectiveHulls(A1, B1, strip._radius, w1, capsule_margin=np.inf)
    hulls.capsules()
    drift = w2.drift_from(w1)
    u = np.linspace(0.0, 1.0, len(Q1))
    bound = hulls.carried_bound(u, u, A2, B2, drift)
    n, S = bound.shape
    true = _true_clearance(A2.reshape(-1, 3), B2.reshape(-1, 3), np.tile(strip._radius, n), w2, after).reshape(n, S)
    assert (bound <= true + 1e-9).all()
    other = u.copy()
    other[3] += 1e-9  # a parameter no configuration of the hulls has: no bound
    assert np.isnan(hulls.carried_bound(u, other, A2, B2, drift)[3]).all()
    near = true < 0.3
    assert near.sum() > 10  # the test looks at capsules near the table and the shelf


def test_the_drift_is_kept_for_the_last_world_only_and_holds_it_weakly():
    """Asked again for the same earlier world (each certificate of an update asks), the drift is
    the one computed; and a world does not keep the one it drifted from alive (a chain of
    worlds, one per update, would grow for days)."""
    import gc
    import weakref

    scene = load_scene(shipped_scenes()["workshop"])
    rng = np.random.default_rng(4)
    a = ObstacleSet.from_obstacles(scene.obstacles)
    b = ObstacleSet.from_obstacles([_turned(o, rng, 0.01) for o in scene.obstacles])
    first = b.drift_from(a)
    assert b.drift_from(a) is first and not first.flags.writeable
    c = ObstacleSet.from_obstacles([_turned(o, rng, 0.2) for o in scene.obstacles])
    assert (b.drift_from(c) > first).any()  # another world: computed afresh
    gone = weakref.ref(c)
    del c
    gc.collect()
    assert gone() is None


def test_rows_moved_appended_or_never_computed_carry_nothing():
    """Only a configuration's own capsule distances carry: rows whose spines were replaced
    (``moved``, as recertify does), appended rows (their arrays uninitialised) and rows never
    computed give no bound, and neither does a NaN spine end."""
    from estrip_core.hulls import ProtectiveHulls

    scene = load_scene(shipped_scenes()["workshop"])
    strip = scene.make_strip()
    world = ObstacleSet.from_obstacles(scene.obstacles)
    certifier = strip.certifier
    Q = strip.configurations
    A, B = certifier.spine_ends(certifier.kin.compute(Q, jacobians=False))
    n, S = A.shape[:2]
    u = np.linspace(0.0, 1.0, n)
    far = np.full((n, S), 50.0)  # known beyond any margin: a row that kept it would skip every query
    hulls = ProtectiveHulls(A, B, strip._radius, world, capsule_margin=0.3, capsule_known=far)
    hulls.capsule_clearance(np.arange(n // 2))  # the first half computed (from the known bound)
    zero = np.zeros(world.count)
    bound = hulls.carried_bound(u, u, A, B, zero)
    np.testing.assert_array_equal(bound[: n // 2], far[: n // 2])
    assert np.isnan(bound[n // 2 :]).all()
    for k in range(2):  # a NaN start, then a NaN end
        ends = [A.copy(), B.copy()]
        ends[k][0, 0, 1] = np.nan
        assert np.isnan(hulls.carried_bound(u, u, ends[0], ends[1], zero)[0, 0])
    hulls.capsules()
    fresh = spine_distances(A, B, strip._radius, world, 0.3)
    moved = hulls.moved(np.array([1]), A[1:2], B[1:2])
    assert np.isnan(moved.carried_bound(u, u, A, B, zero)[1]).all()  # its old distances are stale
    np.testing.assert_array_equal(moved.capsules().clearance[1], fresh.clearance[1])  # queried again
    rows = hulls.append(A[:3], B[:3])
    np.testing.assert_array_equal(hulls.capsules().clearance[rows], fresh.clearance[:3])
