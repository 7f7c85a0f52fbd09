"""Display geometry: quaternions of rotation matrices, no memory growth per frame, and how meshes
and point clouds are drawn and dragged."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pinocchio as pin

from estrip_app.drawing import GREEN, RED, bubble_instances
from estrip_app.geometry import (
    MAX_DRAWN_POINTS,
    drawn_points,
    gizmo_pose,
    matrix_to_wxyz,
    obstacle_mesh,
    obstacle_pose,
    placements,
    shape_pivot,
)
from estrip_core import Obstacle, load_mesh
from estrip_core.obstacles import wxyz_to_matrix


def _rss_mb() -> float:
    with open("/proc/self/status") as f:
        return next(int(line.split()[1]) / 1024 for line in f if line.startswith("VmRSS:"))


def test_matrix_to_wxyz_matches_pinocchio_including_half_turns():
    rng = np.random.default_rng(0)
    R = [pin.exp3(rng.normal(size=3) * s) for s in (1e-4, 1.0, 3.0) for _ in range(200)]
    R += [np.eye(3), np.diag([1.0, -1, -1]), np.diag([-1.0, 1, -1]), np.diag([-1.0, -1, 1])]
    q = matrix_to_wxyz(np.array(R))
    assert q.shape == (len(R), 4)
    assert np.allclose(np.linalg.norm(q, axis=1), 1.0) and (q[:, 0] >= 0).all()
    for qk, Rk in zip(q, R, strict=True):
        assert np.allclose(pin.Quaternion(*qk).matrix(), Rk, atol=1e-12)  # pin.Quaternion(w, x, y, z)
    assert matrix_to_wxyz(np.array(R[:6]).reshape(2, 3, 3, 3)).shape == (2, 3, 4)


def test_placements_do_not_grow_memory(mobile_ur5):
    """Regression: pin.Quaternion(matrix) leaked ~70 B per call, 10 MB per 3000 frames."""
    r = mobile_ur5
    data, gdata = r.model.createData(), r.collision_model.createData()
    Q = np.tile(r.q_nominal, (5, 1))
    for _ in range(200):  # warm up allocator pools
        placements(r.model, r.collision_model, Q, data, gdata)
    before = _rss_mb()
    for k in range(3000):
        placements(r.model, r.collision_model, Q + 1e-4 * (k % 7), data, gdata)
    assert _rss_mb() - before < 3.0


# -- meshes and point clouds ---------------------------------------------------------------------
ENVIRONMENTS = Path(__file__).resolve().parents[2] / "static" / "environments"


def _table(**pose) -> Obstacle:
    return Obstacle(name="table", shape="mesh", geometry=load_mesh(ENVIRONMENTS / "table.stl"), **pose)


def test_a_mesh_obstacle_is_drawn_with_its_own_triangles():
    o = _table(position=np.array([1.4, 0.8, 0.0]))
    vertices, faces = obstacle_mesh(o)
    np.testing.assert_array_equal(vertices, o.geometry.vertices.astype(np.float32))
    np.testing.assert_array_equal(faces, o.geometry.faces)
    assert vertices.dtype == np.float32 and faces.dtype == np.uint32 and len(faces) == o.geometry.count == 396
    scaled = load_mesh(ENVIRONMENTS / "shelf.glb", (0.35, 0.35, 0.35))
    v, _ = obstacle_mesh(Obstacle(name="s", shape="mesh", position=np.zeros(3), geometry=scaled))
    assert np.isclose(v[:, 2].max(), 0.35 * 1.6, atol=1e-6)  # drawn at the scale the scene read it with


def test_a_cloud_is_drawn_whole_up_to_the_cap_and_evenly_thinned_beyond():
    rng = np.random.default_rng(1)
    few = rng.normal(size=(500, 3))
    np.testing.assert_array_equal(drawn_points(few), few.astype(np.float32))
    many = np.stack(
        [np.arange(MAX_DRAWN_POINTS * 3, dtype=float), np.zeros(MAX_DRAWN_POINTS * 3), np.ones(MAX_DRAWN_POINTS * 3)], 1
    )
    drawn = drawn_points(many)
    assert drawn.shape == (MAX_DRAWN_POINTS, 3) and drawn.dtype == np.float32
    assert len(np.unique(drawn[:, 0])) == MAX_DRAWN_POINTS  # no point twice
    assert drawn[0, 0] == 0 and drawn[-1, 0] == len(many) - 1  # from end to end
    gaps = np.diff(drawn[:, 0])
    assert gaps.min() >= 2 and gaps.max() <= 4  # evenly: every third point, give or take one


def test_the_gizmo_of_a_mesh_sits_at_its_middle_and_its_pose_maps_back_exactly():
    q = np.array([np.cos(0.4), 0.0, 0.0, np.sin(0.4)])  # 0.8 rad about z
    o = _table(position=np.array([1.4, 0.8, 0.0]), wxyz=q)
    pivot = shape_pivot(o)
    np.testing.assert_allclose(pivot, [0.0, 0.0, 0.37], atol=1e-6)  # the table's origin is on the floor
    p, w = gizmo_pose(o)
    np.testing.assert_allclose(p, o.position + wxyz_to_matrix(q) @ pivot)
    np.testing.assert_allclose(w, o.wxyz)
    back_p, back_w = obstacle_pose(pivot, p, 3.0 * w)  # a client's quaternion need not be unit
    np.testing.assert_allclose(back_p, o.position, atol=1e-12)
    np.testing.assert_allclose(back_w, o.wxyz, atol=1e-12)
    ball = Obstacle(name="ball", shape="sphere", radius=0.1, position=np.array([1.0, 2.0, 3.0]))
    assert not shape_pivot(ball).any() and gizmo_pose(ball)[0] is ball.position  # primitives: their centre


def test_a_gizmo_pose_that_is_no_pose_is_passed_on_for_the_inbox_to_refuse():
    pivot = np.array([0.0, 0.0, 0.37])
    for position, wxyz in [
        (np.array([np.nan, 0.0, 0.0]), np.array([1.0, 0, 0, 0])),
        (np.array([1.0, 2.0]), np.array([1.0, 0, 0, 0])),
        (np.array([1.0, 2.0, 3.0]), np.zeros(4)),
        (np.array(["a", "b", "c"]), np.array([1.0, 0, 0, 0])),
        (np.array([1.0, 2.0, 3.0]), np.array([1e300, 1e300, 0, 0])),
    ]:
        p, q = obstacle_pose(pivot, position, wxyz)
        assert p is position and q is wxyz


def test_bubbles_with_nothing_within_d0_are_drawn_on_the_shown_configurations_or_when_asked():
    # Three configurations, two bubbles each; the second pair of hulls is not connected.
    bubbles = SimpleNamespace(
        centre=np.arange(18, dtype=float).reshape(6, 3),
        radius=np.array([0.1, np.inf, 0.5, 0.2, 0.3, 0.05]),
        config=np.array([0, 0, 1, 1, 2, 2]),
    )
    state = SimpleNamespace(bubbles=bubbles, n_configs=3, connected=np.array([True, False]))
    centres, radii, colors, opacity = bubble_instances(state, cap=0.3)  # type: ignore[arg-type]
    np.testing.assert_array_equal(centres, bubbles.centre[[0, 3, 5]])  # below d0 only (0.3 is not)
    np.testing.assert_allclose(radii, [0.1, 0.2, 0.05])
    np.testing.assert_array_equal(colors, [GREEN, RED, RED])  # configurations 1 and 2 touch the gap
    np.testing.assert_array_equal(opacity, [1.0, 1.0, 1.0])
    centres, _, _, opacity = bubble_instances(state, cap=0.3, shown=np.array([1]))  # type: ignore[arg-type]
    np.testing.assert_array_equal(centres, bubbles.centre[[0, 2, 3, 5]])  # and all of configuration 1
    np.testing.assert_allclose(opacity, [1.0, 0.2, 1.0, 1.0])
    centres, radii, colors, opacity = bubble_instances(state, cap=0.3, free=True)  # type: ignore[arg-type]
    assert len(centres) == 6
    np.testing.assert_allclose(radii, [0.1, 0.3, 0.3, 0.2, 0.3, 0.05])  # capped for display
    np.testing.assert_allclose(opacity, [1.0, 0.2, 0.2, 1.0, 0.2, 1.0])  # the free ones faint
