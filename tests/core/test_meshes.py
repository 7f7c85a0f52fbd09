"""Mesh and point-cloud obstacles: files read in memory, and distances that are lower bounds.

Every distance a certificate uses must never exceed the true one. Checked against coal (the
judge's own library) on the mesh's triangle surface and on the icosahedra the judge puts around
each point of a cloud, and against a brute-force distance to the points, on thousands of queries.
"""

import coal
import numpy as np
import pytest
import trimesh

from estrip_core import Obstacle, ObstacleSet, SceneError
from estrip_core.bvh import LEAF_SIZE, build, point_bound
from estrip_core.distance import CLEARANCE_TOLERANCE, SEGMENT_TOLERANCE, point_clearance, segment_distances
from estrip_core.meshes import MAX_FILE_BYTES, load_mesh, load_points, mesh_geometry, points_geometry
from estrip_core.obstacles import POINT_RADIUS_FACTOR, wxyz_to_matrix

from .judge import coal_shape
from .test_distance import _capsule_transform

EPS = 1e-9  # coal's distances are exact to ~1e-12 here


def _furniture() -> trimesh.Trimesh:
    """A concave, non-convex test mesh: a ring, a slab through it and a thin pole."""
    parts = [
        trimesh.creation.annulus(r_min=0.2, r_max=0.35, height=0.3),
        trimesh.creation.box((0.6, 0.08, 0.7)),
        trimesh.creation.cylinder(
            0.02, 1.0, sections=12, transform=trimesh.transformations.translation_matrix((0.3, 0.3, 0))
        ),
    ]
    return trimesh.util.concatenate(parts)


def _coal_point(shape, T, p):
    req, res = coal.DistanceRequest(), coal.DistanceResult()
    return coal.distance(coal.Sphere(1e-12), coal.Transform3s(np.eye(3), p), shape, T, req, res)


def _queries(rng, centre, n, spread):
    """Half uniform in a box around the obstacle, half close to its surface."""
    return centre + np.vstack(
        [rng.uniform(-spread, spread, (n // 2, 3)), rng.normal(scale=spread / 6, size=(n - n // 2, 3))]
    )


@pytest.fixture(scope="module")
def mesh_world():
    rng = np.random.default_rng(3)
    m = _furniture()
    o = Obstacle(
        "f",
        "mesh",
        position=np.array([0.4, -0.2, 0.9]),
        wxyz=rng.normal(size=4),
        geometry=mesh_geometry(m.vertices, m.faces),
    )
    T = coal.Transform3s(wxyz_to_matrix(o.wxyz), o.position)
    return o, ObstacleSet.from_obstacles([o]), coal_shape(o), T


def test_mesh_point_clearance_is_a_lower_bound_within_the_tolerance(mesh_world):
    o, world, shape, T = mesh_world
    rng = np.random.default_rng(0)
    P = _queries(rng, o.position, 4000, 0.9)
    ours = point_clearance(P, world)
    exact = np.array([_coal_point(shape, T, p) for p in P])
    assert np.all(ours <= exact + EPS), f"above coal by {np.max(ours - exact):.2e} m"
    assert np.all(ours >= exact / (1 + CLEARANCE_TOLERANCE) - EPS)
    assert np.mean(exact < 0.05) > 0.1  # many queries close to the surface


def test_mesh_segment_distance_never_exceeds_coal(mesh_world):
    o, world, shape, T = mesh_world
    rng = np.random.default_rng(1)
    A = _queries(rng, o.position, 3000, 0.9)
    B = A + rng.normal(scale=0.15, size=A.shape)
    D = segment_distances(A, B, world)
    exact = []
    for a, b in zip(A, B, strict=True):
        Tc, L = _capsule_transform(a, b)
        req, res = coal.DistanceRequest(), coal.DistanceResult()
        exact.append(max(coal.distance(coal.Capsule(1e-12, L), Tc, shape, T, req, res), 0.0))  # coal: < 0 crossing
    exact = np.array(exact)
    d = D.distance[:, 0]
    assert np.all(d <= exact + EPS), f"above coal by {np.max(d - exact):.2e} m"
    assert np.all(d >= exact / (1 + SEGMENT_TOLERANCE) - EPS)
    assert np.sum(exact == 0) > 50  # segments crossing the surface give 0
    # The closest point is on the segment at t, and the normal is a unit vector.
    np.testing.assert_allclose(D.point[:, 0], A + D.t[:, 0, None] * (B - A), atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(D.normal[:, 0], axis=1), 1.0, atol=1e-9)


def test_exact_hierarchy_query_equals_brute_force():
    rng = np.random.default_rng(2)
    pts = rng.normal(size=(3000, 3))
    nodes, order = build(pts, pts, LEAF_SIZE)
    prims = pts[order].copy()
    assert sorted(order.tolist()) == list(range(len(pts)))
    for q in rng.normal(scale=2.0, size=(300, 3)):
        brute = np.sqrt(((pts - q) ** 2).sum(axis=1)).min()
        assert point_bound(nodes, prims, 0, 0, 1, tuple(q), np.inf, 0.0, 0.0) == pytest.approx(brute, abs=1e-12)
        # An upper bound the caller already has is returned when nothing is nearer.
        assert point_bound(nodes, prims, 0, 0, 1, tuple(q), 0.5 * brute, 0.0, 0.0) == 0.5 * brute


@pytest.fixture(scope="module")
def cloud():
    rng = np.random.default_rng(4)
    pts = np.vstack(
        [rng.normal(scale=0.3, size=(1500, 3)), np.column_stack([rng.uniform(-1, 1, (1500, 2)), np.zeros(1500)])]
    )
    return Obstacle(
        "c",
        "points",
        position=np.array([0.2, 0.1, 0.5]),
        wxyz=rng.normal(size=4),
        radius=0.02,
        geometry=points_geometry(pts),
    )


def test_point_cloud_clearance_is_a_lower_bound_of_the_judges_icosahedra_and_the_balls(cloud):
    world = ObstacleSet.from_obstacles([cloud])
    rng = np.random.default_rng(5)
    P = _queries(rng, cloud.position, 3000, 1.2)
    ours = point_clearance(P, world)
    R = wxyz_to_matrix(cloud.wxyz)
    world_pts = cloud.geometry.vertices @ R.T + cloud.position
    nearest = np.array([np.sqrt(((world_pts - p) ** 2).sum(axis=1)).min() for p in P])
    r = POINT_RADIUS_FACTOR * cloud.radius
    assert np.all(ours <= nearest - r + EPS)  # the balls it keeps clear of
    outside = nearest > r
    assert np.all(ours[outside] >= (nearest[outside] - r) / (1 + CLEARANCE_TOLERANCE) - EPS)
    assert np.all(ours[~outside] <= 0)  # inside a ball: not free
    # The judge checks an icosahedron around each point's ball; ours contains each icosahedron.
    shape, T = coal_shape(cloud), coal.Transform3s(R, cloud.position)
    sub = rng.choice(len(P), 1000, replace=False)
    judge = np.array([max(_coal_point(shape, T, P[k]), 0.0) for k in sub])
    assert np.all(np.maximum(ours[sub], 0.0) <= judge + EPS)


def test_point_cloud_segment_distance_never_exceeds_the_true_one(cloud):
    world = ObstacleSet.from_obstacles([cloud])
    rng = np.random.default_rng(6)
    A = _queries(rng, cloud.position, 2000, 1.2)
    B = A + rng.normal(scale=0.2, size=A.shape)
    d = segment_distances(A, B, world).distance[:, 0]
    R = wxyz_to_matrix(cloud.wxyz)
    X = cloud.geometry.vertices @ R.T + cloud.position
    r = POINT_RADIUS_FACTOR * cloud.radius
    for k in range(len(A)):
        ab = B[k] - A[k]
        t = np.clip((X - A[k]) @ ab / (ab @ ab), 0, 1)
        true = np.sqrt(((A[k] + t[:, None] * ab - X) ** 2).sum(axis=1)).min() - r
        assert d[k] <= true + EPS
        assert true <= 0 or d[k] >= true / (1 + SEGMENT_TOLERANCE) - EPS


def test_a_world_of_several_meshes_and_clouds_matches_each_alone(mesh_world, cloud):
    o = mesh_world[0]
    rng = np.random.default_rng(7)
    box = Obstacle("b", "box", position=np.array([-0.5, 0.5, 0.2]), size=np.array([0.2, 0.3, 0.4]))
    second = o.moved(o.position + [0.5, 0.0, 0.0])
    second = Obstacle("f2", "mesh", position=second.position, wxyz=second.wxyz, geometry=o.geometry)
    parts = [o, box, cloud, second]
    world = ObstacleSet.from_obstacles(parts)
    P = rng.uniform(-1.5, 1.5, (500, 3))
    alone = np.stack([point_clearance(P, ObstacleSet.from_obstacles([x])) for x in parts], axis=1)
    np.testing.assert_allclose(point_clearance(P, world), alone.min(axis=1), atol=0, rtol=0.07)
    seg = segment_distances(P, P + 0.1, world).distance
    for k, x in enumerate(parts):
        np.testing.assert_array_equal(
            seg[:, k], segment_distances(P, P + 0.1, ObstacleSet.from_obstacles([x])).distance[:, 0]
        )


def test_moving_a_mesh_copies_no_geometry(mesh_world):
    o, world, _, _ = mesh_world
    moved = ObstacleSet.from_obstacles([o.moved(o.position + 0.1)])
    assert moved.packed[1] is o.geometry.nodes and moved.packed[2] is o.geometry.prims
    assert not moved.same_as(world) and world.same_as(ObstacleSet.from_obstacles([o]))
    assert world.finite and all(not a.flags.writeable for a in world.packed)


def test_nan_query_is_nan_not_far(mesh_world, cloud):
    for o in (mesh_world[0], cloud):
        d = point_clearance(np.array([[np.nan, 0.0, 0.0], [0.0, 0.0, 0.0]]), ObstacleSet.from_obstacles([o]))
        assert np.isnan(d[0]) and np.isfinite(d[1])


def test_degenerate_triangles_are_their_edges():
    v = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 0, 0.0]])
    g = mesh_geometry(v, np.array([[0, 1, 2], [0, 3, 1]]))  # a straight "triangle" and a repeated vertex
    world = ObstacleSet.from_obstacles([Obstacle("d", "mesh", position=np.zeros(3), geometry=g)])
    d = point_clearance(np.array([[1.5, 0.3, 0.0], [-0.4, 0.0, 0.3], [3.0, 0.0, 0.0]]), world)
    np.testing.assert_allclose(d, [0.3, 0.5, 1.0], rtol=CLEARANCE_TOLERANCE)
    assert np.all(d <= [0.3, 0.5, 1.0])


# -- files ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("suffix", [".stl", ".obj", ".ply", ".glb"])
def test_mesh_files_read_as_trimesh_reads_them(tmp_path, suffix):
    m = _furniture()
    path = tmp_path / f"thing{suffix}"
    m.export(path)
    g = load_mesh(path, (2.0, 1.0, 0.5))
    ref = trimesh.load(path, force="mesh")  # the judge's way: from the path
    np.testing.assert_array_equal(g.vertices, np.asarray(ref.vertices) * [2.0, 1.0, 0.5])
    np.testing.assert_array_equal(g.faces, ref.faces)
    assert load_mesh(path, (2.0, 1.0, 0.5)) is g  # cached
    assert load_mesh(path) is not g


def test_an_edited_mesh_file_is_read_again(tmp_path):
    path = tmp_path / "box.stl"
    trimesh.creation.box((1, 1, 1)).export(path)
    first = load_mesh(path)
    trimesh.creation.box((2, 1, 1)).export(path)
    assert load_mesh(path).bound > first.bound


def test_point_files(tmp_path):
    rng = np.random.default_rng(8)
    pts = rng.normal(size=(100, 3)).astype(np.float32)
    np.save(tmp_path / "p.npy", pts)
    np.testing.assert_array_equal(load_points(tmp_path / "p.npy").vertices, pts.astype(float))
    trimesh.PointCloud(pts.astype(float)).export(tmp_path / "p.ply")
    np.testing.assert_allclose(load_points(tmp_path / "p.ply").vertices, pts, atol=1e-6)


def _sparse(path, size):
    with open(path, "wb") as f:
        f.truncate(size)


BAD_FILES = {
    "not a mesh": ("bad.stl", b"solid nothing\nendsolid\n", "mesh"),
    "garbage": ("bad.glb", b"\x00\x01garbage" * 10, "bad.glb"),
    "unknown format": ("thing.dae", b"<COLLADA/>", "unknown format"),
    "points not Nx3": ("p.npy", None, "N x 3"),
    "pickled points": ("p.npy", "pickle", "p.npy"),
    "points not finite": ("p.npy", "nan", "finite"),
    "points not a file": ("p.txt", b"1 2 3", "unknown format"),
}


@pytest.mark.parametrize("case", sorted(BAD_FILES))
def test_bad_files_are_one_clear_scene_error(tmp_path, case):
    name, content, needle = BAD_FILES[case]
    path = tmp_path / name
    if content is None:
        np.save(path, np.zeros((4, 2)))
    elif content == "pickle":
        np.save(path, np.array([{"a": 1}], dtype=object), allow_pickle=True)
    elif content == "nan":
        np.save(path, np.array([[0.0, np.nan, 1.0]]))
    else:
        path.write_bytes(content)
    loader = load_points if name.startswith("p.") else load_mesh
    with pytest.raises(SceneError) as err:
        loader(path)
    assert needle in str(err.value) and "\n" not in str(err.value)


def test_a_file_over_the_cap_is_refused_and_a_missing_one_named(tmp_path):
    path = tmp_path / "huge.stl"
    _sparse(path, MAX_FILE_BYTES + 1)  # sparse: takes no disk space
    with pytest.raises(SceneError, match="larger than 16 MiB"):
        load_mesh(path)
    with pytest.raises(SceneError, match="missing.stl"):
        load_mesh(tmp_path / "missing.stl")
