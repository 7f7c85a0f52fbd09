"""Batched distances cross-checked against coal on thousands of random cases."""

import coal
import numpy as np
import pytest

from estrip_core import Obstacle, ObstacleSet
from estrip_core.closest import segment_box_distance
from estrip_core.distance import (
    nearest_clearance,
    point_clearance,
    point_distances,
    segment_distances,
    segment_segment_params,
    spine_distances,
)
from estrip_core.obstacles import SHAPES, wxyz_to_matrix

from .judge import coal_shape


def _random_obstacles(rng, n=40):
    out = []
    for i in range(n):
        out.append(
            Obstacle(
                name=f"o{i}",
                shape=SHAPES[i % 4],
                position=rng.uniform(-1, 1, 3),
                wxyz=rng.normal(size=4),
                radius=float(rng.uniform(0.05, 0.4)),
                size=rng.uniform(0.05, 0.8, 3),
                length=float(rng.uniform(0.05, 0.8)),
            )
        )
    return out


def _coal_distance(shape_a, Ta, o):
    req, res = coal.DistanceRequest(), coal.DistanceResult()
    To = coal.Transform3s(wxyz_to_matrix(o.wxyz), o.position)
    return coal.distance(shape_a, Ta, coal_shape(o), To, req, res)


def _coal_collide(shape_a, Ta, o):
    req, res = coal.CollisionRequest(), coal.CollisionResult()
    To = coal.Transform3s(wxyz_to_matrix(o.wxyz), o.position)
    return coal.collide(shape_a, Ta, coal_shape(o), To, req, res) > 0


def _local_depth(o, p):
    """Independent penetration depth of a point inside a convex primitive (positive inside)."""
    q = wxyz_to_matrix(o.wxyz).T @ (p - o.position)
    if o.shape == "sphere":
        return o.radius - np.linalg.norm(q)
    if o.shape == "box":
        return np.min(o.size / 2 - np.abs(q))
    if o.shape == "capsule":
        z = np.clip(q[2], -o.length / 2, o.length / 2)
        return o.radius - np.linalg.norm(q - [0, 0, z])
    return min(o.radius - np.hypot(q[0], q[1]), o.length / 2 - abs(q[2]))


def _capsule_transform(a, b):
    ab = b - a
    z = ab / np.linalg.norm(ab)
    v = np.cross([0.0, 0.0, 1.0], z)
    c = z[2]
    if np.linalg.norm(v) < 1e-9:
        R = np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    else:
        vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
        R = np.eye(3) + vx + vx @ vx / (1 + c)
    return coal.Transform3s(R, (a + b) / 2), float(np.linalg.norm(ab))


def test_points_against_coal():
    rng = np.random.default_rng(1)
    obs = _random_obstacles(rng)
    world = ObstacleSet.from_obstacles(obs)
    # Half the queries anywhere, half close to obstacle centres, so many penetrate.
    near = np.array([o.position for o in obs])[rng.integers(0, len(obs), 75)] + rng.normal(size=(75, 3)) * 0.1
    P = np.vstack([rng.uniform(-1.5, 1.5, (75, 3)), near])
    D = point_distances(P, world)
    tiny = coal.Sphere(1e-9)
    separated = penetrating = 0
    for n in range(len(P)):
        T = coal.Transform3s(np.eye(3), P[n])
        for m, o in enumerate(obs):
            d = D.distance[n, m]
            if d > 1e-6:
                assert _coal_distance(tiny, T, o) + 1e-9 == pytest.approx(d, abs=1e-6)
                separated += 1
            elif d < -1e-6:
                # coal's EPA depth is not minimal for cylinders; the sign must agree, and the depth
                # must equal an independent closed form.
                assert _coal_collide(tiny, T, o)
                assert -d == pytest.approx(_local_depth(o, P[n]), abs=1e-9)
                penetrating += 1
    assert separated > 3000 and penetrating > 50


def test_point_clearance_is_the_minimum():
    rng = np.random.default_rng(2)
    world = ObstacleSet.from_obstacles(_random_obstacles(rng, 12))
    P = rng.uniform(-1.5, 1.5, (500, 3))
    np.testing.assert_allclose(point_clearance(P, world), point_distances(P, world).distance.min(axis=1))


def test_segments_against_coal():
    rng = np.random.default_rng(3)
    obs = _random_obstacles(rng)
    world = ObstacleSet.from_obstacles(obs)
    near = np.array([o.position for o in obs])[rng.integers(0, len(obs), 60)] + rng.normal(size=(60, 3)) * 0.2
    A = np.vstack([rng.uniform(-1.5, 1.5, (60, 3)), near])
    B = A + rng.normal(size=(120, 3)) * 0.4
    D = segment_distances(A, B, world)
    separated = penetrating = 0
    for n in range(len(A)):
        T, length = _capsule_transform(A[n], B[n])
        seg = coal.Capsule(1e-9, length)
        for m, o in enumerate(obs):
            d = D.distance[n, m]
            if d > 1e-5:
                assert _coal_distance(seg, T, o) + 1e-9 == pytest.approx(d, abs=1e-5)
                separated += 1
            elif d < -1e-5:
                assert _coal_collide(seg, T, o)
                penetrating += 1
    assert separated > 3000 and penetrating > 50


def _box_signed(o, P):
    """Signed distance of points P (k, 3) to box ``o``, in closed form here (not the library's)."""
    q = np.abs((P - o.position) @ wxyz_to_matrix(o.wxyz)) - o.size / 2
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=1)
    return np.where(q.max(axis=1) > 0.0, outside, q.max(axis=1))


def _cylinder_signed(o, P):
    """Signed distance of points P (k, 3) to cylinder ``o``, in closed form here (not the library's)."""
    q = (P - o.position) @ wxyz_to_matrix(o.wxyz)
    e = np.stack([np.hypot(q[:, 0], q[:, 1]) - o.radius, np.abs(q[:, 2]) - o.length / 2], axis=1)
    outside = np.linalg.norm(np.maximum(e, 0.0), axis=1)
    return np.where(e.max(axis=1) > 0.0, outside, e.max(axis=1))


def _box_or_cylinder(shape, i, rng):
    aligned = i % 2 == 1  # every other one axis-aligned, for segments along its axes
    return Obstacle(
        name=f"{shape}{i}",
        shape=shape,
        position=rng.uniform(-0.5, 0.5, 3),
        wxyz=(1.0, 0.0, 0.0, 0.0) if aligned else rng.normal(size=4),
        size=rng.uniform(0.05, 0.8, 3),
        radius=float(rng.uniform(0.03, 0.4)),
        length=float(rng.uniform(0.05, 0.8)),
    )


# coal's GJK stops within ~1e-6 m on a cylinder's curved support (the golden-section search
# this replaced agreed with the root to 1e-15 and differed from coal as much).
@pytest.mark.parametrize("shape, signed, coal_tol", [("box", _box_signed, 1e-6), ("cylinder", _cylinder_signed, 1e-5)])
def test_segments_are_exact_where_they_miss_and_where_they_pierce(shape, signed, coal_tol):
    """Segment-box and segment-cylinder distances (outside the obstacle the root of the squared
    distance's slope, where a segment reaches it the signed minimum) against coal where they are
    apart and against the minimum over dense samples of the segment where they meet, for random,
    axis-parallel (for a cylinder: along its axis, where the distance is constant) and point
    segments, and segments through the obstacle."""
    rng = np.random.default_rng(11)
    obstacles = [_box_or_cylinder(shape, i, rng) for i in range(12)]
    world = ObstacleSet.from_obstacles(obstacles)
    A = rng.uniform(-1.2, 1.2, (300, 3))
    B = A + rng.normal(size=(300, 3)) * 0.5
    axis = np.arange(100, 200)
    B[axis] = A[axis] + np.eye(3)[axis % 3] * rng.uniform(-1.0, 1.0, (100, 1))  # along an axis
    B[200:220] = A[200:220]  # points
    centre = np.array([o.position for o in obstacles])[rng.integers(0, len(obstacles), 80)]
    A[220:], B[220:] = centre + rng.normal(size=(80, 3)) * 0.4, centre - rng.normal(size=(80, 3)) * 0.4  # through one
    D = segment_distances(A, B, world)
    s = np.linspace(0.0, 1.0, 4001)
    apart = met = 0
    for n in range(len(A)):
        P = A[n] + s[:, None] * (B[n] - A[n])
        for m, o in enumerate(obstacles):
            d = D.distance[n, m]
            sampled = signed(o, P).min()
            assert d <= sampled + 1e-9  # a minimum over the segment is at most any sample's
            if d > 1e-6 and np.linalg.norm(B[n] - A[n]) > 1e-9:
                T, length = _capsule_transform(A[n], B[n])
                assert _coal_distance(coal.Capsule(1e-9, length), T, o) + 1e-9 == pytest.approx(d, abs=coal_tol)
                apart += 1
            else:
                assert sampled - d <= 2e-3 * np.linalg.norm(B[n] - A[n]) + 1e-9
                met += d <= 0.0
    assert apart > 2000 and met > 50


def test_touching_cases_are_zero():
    rng = np.random.default_rng(4)
    obs = _random_obstacles(rng, 16)
    world = ObstacleSet.from_obstacles(obs)
    # Project random points onto each obstacle's surface: the distance there is 0.
    P = rng.uniform(-1.5, 1.5, (60, 3))
    D = point_distances(P, world)
    on_surface = D.closest.reshape(-1, 3)
    again = point_distances(on_surface, world).distance.reshape(60, 16, 16)
    for m in range(16):
        np.testing.assert_allclose(again[:, m, m], 0.0, atol=1e-9)


def test_closest_points_and_normals_are_consistent():
    rng = np.random.default_rng(5)
    world = ObstacleSet.from_obstacles(_random_obstacles(rng, 20))
    A = rng.uniform(-1.5, 1.5, (200, 3))
    B = A + rng.normal(size=(200, 3)) * 0.4
    for D, Q in ((point_distances(A, world), A[:, None, :]), (segment_distances(A, B, world), None)):
        q = Q if Q is not None else D.point
        np.testing.assert_allclose(np.linalg.norm(D.normal, axis=-1), 1.0, atol=1e-12)
        np.testing.assert_allclose(
            D.closest + D.distance[..., None] * D.normal, np.broadcast_to(q, D.closest.shape), atol=1e-9
        )


def test_segment_distance_is_the_minimum_along_the_segment():
    rng = np.random.default_rng(6)
    world = ObstacleSet.from_obstacles(_random_obstacles(rng, 16))
    A = rng.uniform(-1.5, 1.5, (80, 3))
    B = A + rng.normal(size=(80, 3)) * 0.5
    D = segment_distances(A, B, world)
    s = np.linspace(0, 1, 501)
    samples = point_distances((A[:, None] + s[None, :, None] * (B - A)[:, None]).reshape(-1, 3), world)
    brute = samples.distance.reshape(80, 501, 16).min(axis=1)
    assert np.all(D.distance <= brute + 1e-9)
    assert np.all(brute - D.distance < 2e-3)  # the sampling step bounds the gap


def test_segment_segment_params_are_the_closest_pair():
    rng = np.random.default_rng(7)
    A, C = rng.normal(size=(400, 3)), rng.normal(size=(400, 3))
    B, D = A + rng.normal(size=(400, 3)), C + rng.normal(size=(400, 3))
    D[:100] = C[:100] + (B[:100] - A[:100]) * rng.uniform(-2, 2, (100, 1))  # parallel
    B[100:150] = A[100:150]  # a point
    s, t = segment_segment_params(A, B, C, D)
    d = np.linalg.norm(A + s[:, None] * (B - A) - (C + t[:, None] * (D - C)), axis=1)
    best = np.full(400, np.inf)
    for g in np.linspace(0, 1, 401):
        P = A + g * (B - A)
        cd = D - C
        tt = np.clip(np.einsum("ij,ij->i", P - C, cd) / np.maximum(np.einsum("ij,ij->i", cd, cd), 1e-18), 0, 1)
        best = np.minimum(best, np.linalg.norm(P - (C + tt[:, None] * cd), axis=1))
    assert np.all(d <= best + 1e-12)
    assert np.all(best - d < 1e-4)


def test_empty_world_is_infinitely_far():
    world = ObstacleSet.from_obstacles([])
    assert np.all(np.isinf(point_clearance(np.zeros((3, 3)), world)))
    assert segment_distances(np.zeros((2, 3)), np.ones((2, 3)), world).distance.shape == (2, 0)


def test_cutoff_is_exact_inside_and_a_lower_bound_outside():
    rng = np.random.default_rng(8)
    world = ObstacleSet.from_obstacles(_random_obstacles(rng, 16))
    A = rng.uniform(-2.5, 2.5, (300, 3))
    B = A + rng.normal(size=(300, 3)) * 0.4
    exact = segment_distances(A, B, world)
    cut = segment_distances(A, B, world, cutoff=0.3)
    inside = cut.distance <= 0.3
    np.testing.assert_allclose(cut.distance[inside], exact.distance[inside], atol=1e-12)
    assert np.all(cut.distance[~inside] <= exact.distance[~inside] + 1e-12)
    assert np.all(exact.distance[~inside] > 0.3)
    assert inside.sum() > 50 and (~inside).sum() > 100


def test_a_cutoff_per_segment_is_each_segments_own():
    """spine_distances gives each spine its own cutoff (margin + its radius): a thin spine is
    not searched as far as the widest one. Each segment: exact within its cutoff, a lower bound
    above it beyond."""
    rng = np.random.default_rng(11)
    world = ObstacleSet.from_obstacles(_random_obstacles(rng, 16))
    A = rng.uniform(-2.5, 2.5, (300, 3))
    B = A + rng.normal(size=(300, 3)) * 0.4
    cutoff = rng.choice([0.05, 0.3, 0.8], 300)
    exact = segment_distances(A, B, world)
    cut = segment_distances(A, B, world, cutoff=cutoff)
    inside = cut.distance <= cutoff[:, None]
    np.testing.assert_allclose(cut.distance[inside], exact.distance[inside], atol=1e-12)
    assert np.all(cut.distance[~inside] <= exact.distance[~inside] + 1e-12)
    assert np.all(exact.distance > np.where(inside, -np.inf, cutoff[:, None]))
    for c in (0.05, 0.8):  # both ends of the range resolve some pairs and bound others
        rows = cutoff == c
        assert inside[rows].sum() >= 5 and (~inside[rows]).sum() > 100
    # The spines of a capsule model: exact clearances up to the margin, each with its radius.
    radius = np.array([0.3, 0.05])
    sd = spine_distances(A[:150].reshape(75, 2, 3), B[:150].reshape(75, 2, 3), radius, world, 0.1)
    full = exact.distance[:150].reshape(75, 2, -1) - radius[None, :, None]
    near = full <= 0.1
    np.testing.assert_allclose(sd.clearance[near], full[near], atol=1e-12)
    assert np.all(sd.clearance[~near] > 0.1) and np.all(sd.clearance <= full + 1e-12)


def test_nan_obstacles_give_nan_never_a_large_distance():
    """A NaN in what defines an obstacle must not read as "far" (a clearance of inf would certify)."""
    near = {
        "box": Obstacle(name="near", shape="box", size=[0.2, 0.2, 0.2], position=[0.0, 0.0, 0.0]),
        "sphere": Obstacle(name="near", shape="sphere", radius=0.1, position=[0.0, 0.0, 0.0]),
        "cylinder": Obstacle(name="near", shape="cylinder", radius=0.1, length=0.3, position=[0.0, 0.0, 0.0]),
    }
    cases = [("box", "centre"), ("box", "rot"), ("box", "half"), ("sphere", "radius"), ("cylinder", "half_length")]
    for shape, field in cases:
        far = Obstacle(name="far", shape="sphere", radius=0.1, position=[5.0, 0.0, 0.0])
        world = ObstacleSet.from_obstacles([far, near[shape]])
        arrays = {
            k: np.array(getattr(world, k), dtype=float) for k in ("centre", "rot", "radius", "half", "half_length")
        }
        arrays[field][1] = np.nan
        bad = ObstacleSet(world.names, world.kind, **arrays)
        P = np.array([[0.5, 0.0, 0.0], [-3.0, 1.0, 0.0]])
        assert np.isnan(point_clearance(P, bad)).all(), (shape, field)
        seg = segment_distances(P, P + 0.1, bad)  # (beyond a cutoff, the bounding sphere's bound
        assert np.isnan(seg.distance[:, 1]).all(), (shape, field)  # ignores a NaN rotation, soundly)


def test_segment_box_distance_of_a_hierarchy_node_is_the_exact_distance():
    """The bound a mesh hierarchy prunes segments with: the exact distance of a segment to an
    axis-aligned box [lo, hi] (0 where they meet), against coal and dense samples."""
    rng = np.random.default_rng(12)
    met = 0
    for _ in range(400):
        lo = rng.uniform(-0.5, 0.5, 3)
        hi = lo + rng.uniform(0.01, 0.6, 3)
        a = rng.uniform(-1.0, 1.0, 3)
        # most segments anywhere, some through the box's centre (they meet it)
        b = a + rng.normal(size=3) * 0.5 if rng.random() < 0.8 else (lo + hi) - a
        d = segment_box_distance(tuple(a), tuple(b), tuple(lo), tuple(hi))
        P = a + np.linspace(0.0, 1.0, 4001)[:, None] * (b - a)
        sampled = np.linalg.norm(P - np.clip(P, lo, hi), axis=1).min()
        assert d <= sampled + 1e-12
        assert sampled - d <= 2e-3 * np.linalg.norm(b - a) + 1e-12
        if d > 1e-6:
            box = Obstacle(name="node", shape="box", size=hi - lo, position=(lo + hi) / 2)
            T, length = _capsule_transform(a, b)
            assert _coal_distance(coal.Capsule(1e-9, length), T, box) + 1e-9 == pytest.approx(d, abs=1e-6)
        else:
            met += 1
    assert met > 20


@pytest.mark.parametrize("shape", [(44, 6, 2), (3, 4, 1), (5, 2, 0), (7, 3, 9)])
def test_nearest_obstacle_is_numpys_minimum_nan_included(shape):
    """The capsules' nearest clearance equals ``min(axis=2)``, +inf without obstacles, and a NaN
    clearance makes the capsule's NaN (so that no capsule test passes on it)."""
    from estrip_core.distance import nearest_obstacle

    c = np.random.default_rng(1).normal(size=shape)
    if c.size:
        c[0, 0, -1], c[1, 1, 0] = np.nan, np.inf
    expected = c.min(axis=2) if shape[2] else np.full(shape[:2], np.inf)
    np.testing.assert_array_equal(nearest_obstacle(c), expected)
    if c.size:
        assert np.isnan(nearest_obstacle(c)[0, 0])


@pytest.mark.parametrize("margin", [0.0, 0.3, np.inf])
def test_nearest_clearance_is_the_spine_distances_minimum(margin):
    """The compiled minimum equals spine_distances(...).nearest() bit for bit (within the margin
    exact, beyond it the same lower bound), NaN where an obstacle is NaN, +inf with nothing."""
    rng = np.random.default_rng(21)
    world = ObstacleSet.from_obstacles(_random_obstacles(rng, 12))
    A = rng.uniform(-2.5, 2.5, (50, 4, 3))
    B = A + rng.normal(size=(50, 4, 3)) * 0.4
    radius = np.array([0.05, 0.1, 0.0, 0.2])
    want = spine_distances(A, B, radius, world, margin).nearest()
    got = nearest_clearance(A, B, radius, world, margin)
    np.testing.assert_array_equal(got, want)
    assert np.sum(want < 0.3) > 5 and np.sum(want > 0.3) > 5  # near and far configurations both
    arrays = {k: np.array(getattr(world, k), dtype=float) for k in ("centre", "rot", "radius", "half", "half_length")}
    arrays["centre"][3] = np.nan
    bad = ObstacleSet(world.names, world.kind, **arrays)
    assert np.isnan(nearest_clearance(A, B, radius, bad, margin)).all()
    empty = ObstacleSet.from_obstacles([])
    assert np.all(np.isinf(nearest_clearance(A, B, radius, empty, margin)))
    assert np.all(np.isinf(nearest_clearance(A[:, :0], B[:, :0], radius[:0], world, margin)))
