"""The exact level of the certificate: convex-hull clearances where the bubbles are too coarse."""

import numpy as np
import pinocchio as pin
import pytest

from estrip_core import Obstacle, ObstacleSet, StripParams, load_robot
from estrip_core.certificate import Certifier
from estrip_core.distance import nearest_clearance
from estrip_core.meshes import mesh_geometry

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
def test_exact_clearances_are_lower_bounds_and_tight(name, request):
    """Every exact clearance (GJK on the bodies' convex hulls) is at most coal's distance between
    the real collision geometry and the obstacle, and within 0.1 mm of coal's distance between
    the convex hull and the obstacle: spheres, boxes, capsules and cylinders, posed at random
    1-10 cm from the robot."""
    import coal

    robot = request.getfixturevalue(name)
    certifier = Certifier(robot)
    rng = np.random.default_rng(5)
    gm, hulls = robot.collision_model, certifier.self_collision.hull_model
    model, data = robot.model, robot.model.createData()
    gd, hd = pin.GeometryData(gm), pin.GeometryData(hulls)
    lo, hi = np.maximum(robot.lower, -2.5), np.minimum(robot.upper, 2.5)
    checked = {"sphere": 0, "box": 0, "capsule": 0, "cylinder": 0}
    for k in range(160):
        q = np.clip(robot.q_nominal + rng.normal(size=robot.nq) * 0.3, lo, hi)
        shape = list(checked)[k % 4]
        p = _surface_points(robot, q, rng, 1)[0]
        direction = rng.normal(size=3)
        o = Obstacle(
            name="o",
            shape=shape,
            position=p + direction / np.linalg.norm(direction) * rng.uniform(0.08, 0.2),
            wxyz=rng.normal(size=4),
            radius=float(rng.uniform(0.02, 0.06)),
            size=rng.uniform(0.03, 0.12, 3),
            length=float(rng.uniform(0.03, 0.12)),
        )
        world = ObstacleSet.from_obstacles([o])
        kin = certifier.kin.compute(q[None], jacobians=False)
        A, B = certifier.spine_ends(kin)
        every = np.arange(robot.spines.count)
        exact = certifier.exact.distances(kin.joint_pos, kin.joint_rot, A, B, np.zeros_like(every), every, world)
        pin.forwardKinematics(model, data, q)
        pin.updateGeometryPlacements(model, data, gm, gd)
        pin.updateGeometryPlacements(model, data, hulls, hd)
        shape_g, place = world.coal_geometry(0), pin.SE3(np.array(world.rot[0]), np.array(world.centre[0]))
        for s in every.tolist():
            real = coal.distance(
                gm.geometryObjects[s].geometry, gd.oMg[s], shape_g, place, coal.DistanceRequest(), coal.DistanceResult()
            )
            hull = coal.distance(
                hulls.geometryObjects[s].geometry,
                hd.oMg[s],
                shape_g,
                place,
                coal.DistanceRequest(),
                coal.DistanceResult(),
            )
            assert exact[s] <= max(real, 0.0) + 1e-9, (name, shape, s, exact[s], real)  # <= 0 when touching
            if certifier.exact.offsets[s + 1] > certifier.exact.offsets[s] and 0.0 < hull < 0.5:
                assert exact[s] >= hull - 1e-4, (name, shape, s, exact[s], hull)  # GJK converged
                checked[shape] += 1
    assert all(v > 20 for v in checked.values()), checked


@pytest.mark.parametrize("name", ["mobile_ur5", "panda"])
def test_a_body_s_clearance_among_many_obstacles_is_the_least_of_its_clearances_to_each(name, request):
    """With several obstacles (every primitive, and a mesh, which only its capsule clearance
    bounds), the exact level refines only the obstacles that could be the nearest: its answer
    is the least of the answers for each obstacle alone, and never below the least capsule
    clearance (where one obstacle touches, both are <= 0)."""
    import trimesh

    robot = request.getfixturevalue(name)
    certifier = Certifier(robot)
    rng = np.random.default_rng(7)
    lo, hi = np.maximum(robot.lower, -2.5), np.minimum(robot.upper, 2.5)
    box = trimesh.creation.box((0.1, 0.2, 0.15))
    mesh = mesh_geometry(np.asarray(box.vertices), np.asarray(box.faces))
    refined = 0
    for _ in range(12):
        q = np.clip(robot.q_nominal + rng.normal(size=robot.nq) * 0.3, lo, hi)
        obstacles = []
        for k, shape in enumerate(["sphere", "box", "capsule", "cylinder", "mesh", "sphere", "box"]):
            p = _surface_points(robot, q, rng, 1)[0]
            direction = rng.normal(size=3)
            at = p + direction / np.linalg.norm(direction) * rng.uniform(0.0, 0.3)
            obstacles.append(
                Obstacle(f"m{k}", "mesh", position=at, geometry=mesh)
                if shape == "mesh"
                else Obstacle(
                    name=f"o{k}",
                    shape=shape,
                    position=at,
                    wxyz=rng.normal(size=4),
                    radius=float(rng.uniform(0.02, 0.06)),
                    size=rng.uniform(0.03, 0.12, 3),
                    length=float(rng.uniform(0.03, 0.12)),
                )
            )
        kin = certifier.kin.compute(q[None], jacobians=False)
        A, B = certifier.spine_ends(kin)
        every = np.arange(robot.spines.count)
        zero = np.zeros_like(every)

        args = (kin.joint_pos, kin.joint_rot, A, B, zero, every)
        together = certifier.exact.distances(*args, ObstacleSet.from_obstacles(obstacles))
        alone = np.min([certifier.exact.distances(*args, ObstacleSet.from_obstacles([o])) for o in obstacles], axis=0)
        capsule = nearest_clearance(
            A[0][:, None], B[0][:, None], robot.spines.radius, ObstacleSet.from_obstacles(obstacles)
        )
        both_touch = (together <= 0.0) & (alone <= 0.0)
        np.testing.assert_array_equal(together[~both_touch], alone[~both_touch])
        assert np.all(together >= capsule)
        refined += int(np.sum(together > capsule))
    assert refined > 10  # the convex hulls, not only the capsules, answered


@pytest.mark.parametrize("name", ["mobile_ur5", "panda"])
def test_the_path_length_bound_is_the_ends_larger_bound_plus_the_radius_times_the_turn(name, request):
    """L of the first-order motion test, (P, S): the larger of a spine's two ends' path-length
    bounds plus its radius times the summed rates of the revolute joints that turn it; NaN
    where an end's bound is NaN (written here with arrays, against the compiled pass)."""
    robot = request.getfixturevalue(name)
    certifier = Certifier(robot)
    rng = np.random.default_rng(3)
    S, n = robot.spines.count, 12
    Q = rng.normal(size=(n, robot.nq))
    i, j = rng.integers(n, size=40), rng.integers(n, size=40)
    arc = rng.uniform(0.0, 0.5, (40, 2 * S))
    arc[5, 1] = np.nan
    arc[7, S + 2] = np.nan
    turns = certifier._turns.astype(float)  # (S, nv): the revolute joints moving each body
    want = np.maximum(arc[:, :S], arc[:, S:]) + robot.spines.radius[None, :] * (np.abs(Q[j] - Q[i]) @ turns.T)
    got = certifier._path_length(Q, arc, i, j)
    np.testing.assert_allclose(got, want, rtol=1e-15, atol=0.0)
    assert np.isnan(got[5, 1]) and np.isnan(got[7, 2]) and np.isfinite(np.delete(got, [5, 7], axis=0)).all()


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


@pytest.mark.parametrize("name", ["mobile_ur5", "panda", "z1"])
def test_the_hull_graph_climb_finds_every_support_a_scan_finds(name):
    """GJK's supports climb each hull's vertex graph (coal's neighbour lists) instead of scanning
    its vertices (4880 on an SO-101 link, 6877 on z1's): every mesh body gets a graph, and from
    any start the climb reaches a vertex exactly as far along a random direction as the scan's."""
    from estrip_core.exact import body_graph, body_vertices
    from estrip_core.gjk import _farthest
    from estrip_core.selfcollision import SelfCollision

    robot = load_robot(name)
    sc = SelfCollision(robot)
    V, offsets = body_vertices(robot, sc.hull_model)
    graph = body_graph(sc.hull_model, V, offsets)
    adj_off = graph[0]
    rng = np.random.default_rng(5)
    for s, geom in enumerate(sc.hull_model.geometryObjects):
        first, last = int(offsets[s]), int(offsets[s + 1])
        is_hull = type(geom.geometry).__name__ == "Convex"
        assert (adj_off[last] > adj_off[first]) == is_hull, geom.name  # boxes and primitives: scanned
        for _ in range(200):
            d = rng.normal(size=3)
            start = int(rng.integers(first, last)) if rng.random() < 0.5 and last > first else -1
            k = _farthest(V, graph, first, last, start, d[0], d[1], d[2])
            if last > first:
                assert first <= k < last and V[k] @ d == pytest.approx(np.max(V[first:last] @ d), abs=1e-15)


def test_a_hull_graph_that_does_not_find_the_supports_is_dropped():
    """The check that guards the climb: a graph missing edges (each vertex keeps only its first
    neighbour) is refused, so its body is scanned; the real graph passes."""
    from estrip_core.exact import _axis_extremes, _coal_neighbours, _csr, _fibonacci_sphere, _graph_agrees
    from estrip_core.selfcollision import SelfCollision
    from estrip_core.spines import geometry_points

    sc = SelfCollision(load_robot("panda"))
    geom = next(g for g in sc.hull_model.geometryObjects if type(g.geometry).__name__ == "Convex")
    P = np.ascontiguousarray(geometry_points(geom))
    local = _coal_neighbours(geom.geometry, len(P))
    assert local is not None
    dirs, axes = _fibonacci_sphere(512), _axis_extremes(P)[None]
    assert _graph_agrees(P, *_csr([np.asarray(nb) for nb in local]), axes, dirs)
    assert not _graph_agrees(P, *_csr([np.asarray(nb[:1]) for nb in local]), axes, dirs)


@pytest.mark.parametrize("name", ["panda", "z1"])
def test_climbed_and_scanned_supports_give_the_same_lower_bounds(name):
    """GJK with climbed supports against GJK with scanned ones (the vertex graph emptied), on
    self-collision pairs and on bodies beside spheres and boxes: both stay below coal's
    distance and agree within GJK's tolerance (ties may pick another vertex of equal support)."""
    from estrip_core.exact import ExactClearance
    from estrip_core.kinematics import BatchKinematics
    from estrip_core.selfcollision import GJK_TOLERANCE, SelfCollision

    robot = load_robot(name)
    sc = SelfCollision(robot)
    V, offsets, graph = sc.hull_bodies
    scan = (np.zeros_like(graph[0]), np.zeros(0, dtype=np.int64), graph[2])
    rng = np.random.default_rng(8)
    Q = rng.uniform(np.maximum(robot.lower, -3.0), np.minimum(robot.upper, 3.0), size=(32, robot.nq))
    k = BatchKinematics(robot, len(Q)).compute(Q, jacobians=False)
    ci, pi = np.repeat(np.arange(len(Q)), sc.count), np.tile(np.arange(sc.count), len(Q))
    coal = sc.exact(Q, ci, pi)
    climbed = sc.exact(Q, ci, pi, (k.joint_pos, k.joint_rot))
    sc._graph = scan
    scanned = sc.exact(Q, ci, pi, (k.joint_pos, k.joint_rot))
    # coal's own distances vary by ~1e-6 m with its warm starts (z1's cylinders go to coal).
    assert np.all(climbed <= np.maximum(coal, 0.0) + 1e-6)
    np.testing.assert_allclose(climbed, scanned, atol=2 * GJK_TOLERANCE)

    def centre():
        return rng.uniform(-0.5, 0.5, 3) + [0.0, 0.0, 0.4]

    world = ObstacleSet.from_obstacles(
        [Obstacle(name=f"s{i}", shape="sphere", radius=0.05, position=centre()) for i in range(4)]
        + [Obstacle(name=f"b{i}", shape="box", size=[0.1, 0.2, 0.16], position=centre()) for i in range(4)]
    )
    A, B = Certifier(robot).spine_ends(k)
    si = np.tile(np.arange(len(offsets) - 1), len(Q))
    cj = np.repeat(np.arange(len(Q)), len(offsets) - 1)
    climb_ex = ExactClearance(robot, sc.hull_model, (V, offsets, graph))
    scan_ex = ExactClearance(robot, sc.hull_model, (V, offsets, scan))
    a = climb_ex.distances(k.joint_pos, k.joint_rot, A, B, cj, si, world)
    b = scan_ex.distances(k.joint_pos, k.joint_rot, A, B, cj, si, world)
    np.testing.assert_allclose(a, b, atol=2 * GJK_TOLERANCE)
    assert np.isfinite(a).all() and (a < 0.05).any()  # some bodies are near the obstacles
