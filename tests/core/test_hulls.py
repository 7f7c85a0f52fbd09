"""Protective hulls and connectedness: the rotation bound and the soundness of the certificate."""

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from estrip_core import ElasticStrip, Obstacle, ObstacleSet, StripParams, load_robot
from estrip_core.hulls import ProtectiveHulls, rotation_bound
from estrip_core.kinematics import MotionBound

from .judge import Judge


@pytest.mark.parametrize("robot_name", ["mobile_ur5", "panda"])
def test_spine_ends_stay_within_the_rotation_bound(robot_name, request):
    robot = request.getfixturevalue(robot_name)
    model, sp = robot.model, robot.spines
    data = model.createData()
    rng = np.random.default_rng(0)
    bound = MotionBound(robot, np.concatenate([sp.joint, sp.joint]), np.concatenate([sp.a, sp.b]))
    lo, hi = np.maximum(robot.lower, -3), np.minimum(robot.upper, 3)

    def ends(q):
        pin.forwardKinematics(model, data, q)
        return np.array(
            [data.oMi[int(j)].act(x) for j, x in zip(np.r_[sp.joint, sp.joint], np.r_[sp.a, sp.b], strict=True)]
        )

    for _ in range(30):
        q0 = rng.uniform(lo, hi)
        q1 = np.clip(q0 + rng.normal(size=model.nq) * rng.choice([0.05, 0.3, 1.0]), lo, hi)
        s = np.linspace(0, 1, 201)
        path = np.array([ends(q0 + si * (q1 - q0)) for si in s])  # (201, 2S, 3)
        L = bound.arc_length((q1 - q0)[None])[0]
        chord = np.linalg.norm(path[-1] - path[0], axis=-1)
        arc = np.linalg.norm(np.diff(path, axis=0), axis=-1).sum(axis=0)
        assert np.all(arc <= L + 1e-9), "the chain-length bound must bound the arc length"
        lin = path[0][None] + s[:, None, None] * (path[-1] - path[0])[None]
        deviation = np.linalg.norm(path - lin, axis=-1).max(axis=0)
        assert np.all(deviation <= rotation_bound(L, chord) + 1e-9)


@pytest.mark.parametrize("robot_name", ["mobile_ur5", "panda", "ur5"])
def test_the_lever_bound_holds_and_is_tighter_than_the_chain_lengths(robot_name, request):
    """chord_deviation with the end configurations' Jacobians (each joint's real lever) bounds
    every spine end's true deviation from its chord, and is never looser than the chain lengths."""
    from estrip_core.kinematics import BatchKinematics
    from estrip_core.spines import world_ends

    robot = request.getfixturevalue(robot_name)
    model, sp = robot.model, robot.spines
    data = model.createData()
    rng = np.random.default_rng(7)
    bound = MotionBound(robot, np.concatenate([sp.joint, sp.joint]), np.concatenate([sp.a, sp.b]))
    batch = BatchKinematics(robot, 2)
    lo, hi = np.maximum(robot.lower, -3), np.minimum(robot.upper, 3)
    tighter = []
    for _ in range(60):
        q0 = rng.uniform(lo, hi)
        q1 = np.clip(q0 + rng.normal(size=model.nq) * rng.choice([0.02, 0.1, 0.3, 1.0]), lo, hi)
        Q = np.stack([q0, q1])
        kin = batch.compute(Q, jacobians=True)
        A, B = world_ends(sp, kin.joint_pos, kin.joint_rot)
        X = np.concatenate([A, B], axis=1)
        tight = bound.chord_deviation(Q, X, np.array([0]), np.array([1]), kin.J)[0]
        loose = bound.chord_deviation(Q, X, np.array([0]), np.array([1]))[0]
        s = np.linspace(0, 1, 301)
        path = []
        for si in s:
            pin.forwardKinematics(model, data, q0 + si * (q1 - q0))
            path.append(
                [data.oMi[int(j)].act(x) for j, x in zip(np.r_[sp.joint, sp.joint], np.r_[sp.a, sp.b], strict=True)]
            )
        path = np.array(path)
        lin = path[0][None] + s[:, None, None] * (path[-1] - path[0])[None]
        deviation = np.linalg.norm(path - lin, axis=-1).max(axis=0)
        assert np.all(deviation <= tight + 1e-9), np.max(deviation - tight)
        assert np.all(tight <= loose + 1e-12)
        moved = loose > 1e-4
        tighter.append(np.median(tight[moved] / loose[moved]) if moved.any() else 1.0)
    assert np.median(tighter) < 0.8, "the levers must be a real improvement on the chain lengths"


def test_rotation_bound_is_zero_for_pure_translation(mobile_ur5):
    q0 = mobile_ur5.q_nominal.copy()
    q1 = q0.copy()
    q1[:2] += [0.3, -0.2]
    sp = mobile_ur5.spines
    L = MotionBound(mobile_ur5, sp.joint, sp.a).arc_length((q1 - q0)[None])[0]
    assert np.allclose(rotation_bound(L, np.full_like(L, np.hypot(0.3, 0.2))), 0.0)


def _one_spine_by_a_ball() -> ProtectiveHulls:
    """One spine in two configurations, far from a ball in the first and near it in the second."""
    A = np.array([[[0.0, 0, 0]], [[0.0, 0, 1.0]]])
    B = A + [1.0, 0, 0]
    world = ObstacleSet.from_obstacles(
        [Obstacle(name="ball", shape="sphere", radius=0.3, position=np.array([0.5, 0, 1.45]))]
    )
    hulls = ProtectiveHulls(A, B, np.array([0.05]), world)
    return hulls


def test_hull_levels_refine_only_near_obstacles():
    hulls = _one_spine_by_a_ball()
    every = np.arange(2)
    free, level = hulls.connected(every, every, np.zeros((2, 1)))
    assert free.all()
    assert level[0, 0] == 0 and level[1, 0] > 0  # few bubbles with clearance, more near the ball
    b = hulls.bubbles()
    assert np.sum(b.config == 0) == 1 and np.sum(b.config == 1) == 2 ** level[1, 0]


_ROBOT = "mobile_ur5"


def _case(robot, rng, scale: float, shapes: list[str]):
    """Two nearby configurations of the robot and obstacles 25-100 cm from its spines."""
    lo, hi = np.maximum(robot.lower, -2.5), np.minimum(robot.upper, 2.5)
    q0 = robot.q_nominal + rng.normal(size=robot.nq) * 0.3
    q0[:2] = rng.uniform(-0.3, 0.3, 2)
    q1 = np.clip(q0 + rng.normal(size=robot.nq) * scale, lo, hi)
    q0 = np.clip(q0, lo, hi)
    strip = ElasticStrip(robot, np.stack([q0, q1]), n_configs=2, params=StripParams(min_configs=2))
    spine_a = strip.spine_ends()[0][0]
    obstacles = []
    for k, shape in enumerate(shapes):
        direction = rng.normal(size=3)
        direction /= np.linalg.norm(direction)
        obstacles.append(
            Obstacle(
                name=f"o{k}",
                shape=shape,
                position=spine_a[rng.integers(len(spine_a))] + direction * rng.uniform(0.25, 1.0),
                wxyz=rng.normal(size=4),
                radius=float(rng.uniform(0.03, 0.25)),
                size=rng.uniform(0.05, 0.5, 3),
                length=float(rng.uniform(0.05, 0.5)),
            )
        )
    return strip, q0, q1, obstacles


def _check(robot, case) -> bool:
    """Certify the motion; when connected, the dense coal check must find no collision."""
    strip, q0, q1, obstacles = case
    connected = bool(strip.certify(ObstacleSet.from_obstacles(obstacles))[0])
    if connected:
        assert not Judge(robot, obstacles).segment_collides(q0, q1, samples=80), "certified but colliding"
    return connected


_SHAPES = st.lists(st.sampled_from(["sphere", "box", "capsule", "cylinder"]), min_size=1, max_size=4)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**32 - 1), scale=st.sampled_from([0.01, 0.03, 0.1, 0.3]), shapes=_SHAPES)
def test_connected_means_collision_free_under_dense_coal_check(seed, scale, shapes):
    """Soundness: whenever the certificate says "connected", no collision on the way, ever."""
    robot = load_robot("mobile_ur5")
    _check(robot, _case(robot, np.random.default_rng(seed), scale, shapes))


def test_soundness_on_seeded_cases_sees_both_answers(mobile_ur5):
    # The same check on a fixed set of cases, which must contain both answers in earnest.
    rng = np.random.default_rng(11)
    answers = []
    for k in range(200):
        shapes = list(rng.choice(["sphere", "box", "capsule", "cylinder"], size=1 + k % 4))
        answers.append(_check(mobile_ur5, _case(mobile_ur5, rng, [0.01, 0.03, 0.1, 0.3][k % 4], shapes)))
    assert 20 < sum(answers) < 190


def _levels_without_pruning(hulls: ProtectiveHulls, i, j, delta, margin) -> np.ndarray:
    """Condition (2) level by level, every level tried (the statement the kernel shortens)."""
    P, S = delta.shape
    out = np.full((P, S), -1)
    for p in range(P):
        for s in range(S):
            for L in range(hulls.max_level + 1):
                ri, rj = hulls.rho(L, i[p : p + 1], np.array([s]))[0], hulls.rho(L, j[p : p + 1], np.array([s]))[0]
                D = np.linalg.norm(
                    hulls.centres(L, j[p : p + 1], np.array([s]))[0] - hulls.centres(L, i[p : p + 1], np.array([s]))[0],
                    axis=1,
                )
                need = 2.0 * (hulls.r[s] + delta[p, s] + hulls.length[s] / 2 ** (L + 1) + margin)
                if np.all(ri + rj - D > need):
                    out[p, s] = L
                    break
    return out


def test_skipping_the_levels_that_cannot_certify_changes_no_answer():
    """The kernel stops refining a spine once a failed cell's Lipschitz bound shows that no finer
    level can pass: on random spines beside a ball, a box, a mesh and a point cloud its answers are
    those of trying every level, and it did skip levels."""
    from estrip_core.meshes import mesh_geometry, points_geometry

    rng = np.random.default_rng(7)
    tri = mesh_geometry(
        np.array([[0, 0, 0], [0.6, 0, 0], [0, 0.6, 0], [0, 0, 0.6]]),
        np.array([[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3]]),
    )
    cloud = points_geometry(rng.uniform(-0.3, 0.3, (400, 3)))
    skipped = compared = 0
    for case in range(60):
        world = ObstacleSet.from_obstacles(
            [
                Obstacle(name="ball", shape="sphere", radius=0.2, position=rng.uniform(-1, 1, 3)),
                Obstacle(name="box", shape="box", size=np.array([0.3, 0.2, 0.4]), position=rng.uniform(-1, 1, 3)),
                Obstacle(name="mesh", shape="mesh", position=rng.uniform(-1, 1, 3), geometry=tri),
                Obstacle(name="cloud", shape="points", radius=0.01, position=rng.uniform(-1, 1, 3), geometry=cloud),
            ]
        )
        n, S = 6, 4
        A = rng.uniform(-1.2, 1.2, (1, S, 3)) + rng.normal(0, 0.05, (n, S, 3))
        B = A + rng.normal(0, 0.3, (1, S, 3))
        B = A + (B - A) / np.linalg.norm(B - A, axis=-1, keepdims=True)[:1] * rng.uniform(0.2, 0.8, S)[None, :, None]
        B[1:] = A[1:] + (B[0] - A[0])  # rigid spines: the same length in every configuration
        r = rng.uniform(0.0, 0.08, S)
        i, j = np.arange(n - 1), np.arange(1, n)
        delta = rng.uniform(0.0, 0.05, (n - 1, S))
        margin = float(rng.choice([0.0, 0.02]))
        hulls = ProtectiveHulls(A, B, r, world)
        _, level = hulls.connected(i, j, delta, margin)
        expected = _levels_without_pruning(ProtectiveHulls(A, B, r, world), i, j, delta, margin)
        np.testing.assert_array_equal(level, expected, err_msg=f"case {case}")
        compared += level.size
        failed = expected < 0
        # A spine that failed everywhere without having asked for its finest bubbles was skipped.
        skipped += int(np.sum(failed & (hulls.level[i] < hulls.max_level) & (hulls.level[j] < hulls.max_level)))
    assert skipped > 10 and compared == 60 * 5 * 4, (skipped, compared)


def test_lazy_bubbles_are_the_hulls_bubbles_as_they_stood():
    """A strip state's bubbles are computed when first read, from a copy of the hulls: later
    refinement of the hulls (finer levels, appended rows) does not change them, and they are
    read-only, like the rest of a state."""
    hulls = _one_spine_by_a_ball()
    A, B = hulls.A.copy(), hulls.B.copy()
    every = np.arange(2)
    hulls.connected(every, every, np.zeros((2, 1)))
    eager = hulls.bubbles()
    lazy = hulls.lazy_bubbles()
    # Refine afterwards: a wider capsule asks for finer levels; then append a configuration.
    hulls.connected(every, every, np.zeros((2, 1)), margin=0.12)
    hulls.append(A[:1] + [0.0, 0.0, 2.0], B[:1] + [0.0, 0.0, 2.0])
    assert len(hulls.bubbles().radius) > len(eager.radius)
    for field in ("centre", "radius", "config", "spine"):
        np.testing.assert_array_equal(getattr(lazy, field), getattr(eager, field))
        assert not getattr(lazy, field).flags.writeable
