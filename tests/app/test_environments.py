"""Meshes, point clouds and robots from files in the live app, through a raw websocket client.

What a browser receives for a mesh (its triangles) and a cloud (its points, at most
MAX_DRAWN_POINTS), that their gizmos drag them (and refuse bad poses) like the primitives', that
the shipped environments' scenes load from the preset dropdown (a file robot's label in the
robot dropdown), and that the shipped meshes can be added beside the strip.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from estrip_app.geometry import MAX_DRAWN_POINTS, shape_pivot
from estrip_app.setups import shipped_meshes
from estrip_core import load_mesh
from estrip_core.obstacles import wxyz_to_matrix
from estrip_core.scene import shipped_scenes

from ..core.judge import Judge
from .conftest import wait_until
from .viser_ws import ViserClient

ENVIRONMENTS = (Path(__file__).resolve().parents[2] / "static" / "environments").resolve()


def _obstacle(app, name: str):
    return next(o for o in app.inbox.snapshot().obstacles if o.name == name)


def _connect(app) -> ViserClient:
    c = ViserClient(app.url)
    c.wait_for(lambda c: c.node("/strip/lines") and c.gui_by_label_or_none("preset"), 15)
    return c


def _running(app, scene: str, timeout: float = 60.0):
    """Wait until the loop runs ``scene`` and has stepped it; its latest snapshot."""
    wait_until(lambda: app.loop.latest.scene.name == scene and app.loop.latest.state is not None, timeout)
    seq = app.loop.latest.seq
    wait_until(lambda: app.loop.latest.seq > seq + 10, 10)
    return app.loop.latest


def _pose(c: ViserClient, name: str) -> tuple[np.ndarray, np.ndarray]:
    """A node's pose as the client holds it (viser sends none for the identity)."""
    node = c.node(name)
    return np.asarray(node.get("position", np.zeros(3)), float), np.asarray(node.get("wxyz", [1.0, 0, 0, 0]), float)


def _mesh_of(c: ViserClient, name: str) -> tuple[np.ndarray, np.ndarray]:
    props = c.node(name)["props"]
    return np.asarray(props["vertices"]).reshape(-1, 3), np.asarray(props["faces"]).reshape(-1, 3)


@pytest.fixture
def workshop(make_app):
    return make_app(scene=str(shipped_scenes()["workshop"]))


def test_meshes_are_drawn_as_their_triangles_under_a_gizmo_at_their_middle(workshop):
    app = workshop
    with _connect(app) as c:
        c.wait_for(lambda c: c.node("/obstacles/table/shape") and c.node("/obstacles/shelf/shape"), 10)
        for name in ("table", "shelf"):
            o = _obstacle(app, name)
            assert c.node(f"/obstacles/{name}/shape")["type"] == "MeshMessage"
            vertices, faces = _mesh_of(c, f"/obstacles/{name}/shape")
            np.testing.assert_allclose(vertices, o.geometry.vertices, atol=1e-6)  # the file's own triangles
            np.testing.assert_array_equal(faces, o.geometry.faces)
            # The gizmo at the middle of the mesh, the mesh under it in the obstacle's frame: the
            # triangles land in the world where the strip's world has them.
            (gp, gq), (sp, sq) = _pose(c, f"/obstacles/{name}"), _pose(c, f"/obstacles/{name}/shape")
            np.testing.assert_array_equal(sq, [1.0, 0, 0, 0])
            world = (vertices + sp) @ wxyz_to_matrix(gq).T + gp
            expected = o.geometry.vertices @ wxyz_to_matrix(o.wxyz).T + o.position
            np.testing.assert_allclose(world, expected, atol=1e-5)
            assert gp[2] - o.position[2] > 0.3  # the gizmo at the mesh's middle, not on the floor


def test_a_point_cloud_is_drawn_as_points_capped_for_the_browser(make_app):
    app = make_app(scene=str(shipped_scenes()["point_cloud"]))
    camera = _obstacle(app, "camera")
    with _connect(app) as c:
        c.wait_for(lambda c: c.node("/obstacles/camera/shape"), 10)
        node = c.node("/obstacles/camera/shape")
        assert node["type"] == "PointCloudMessage"
        points = np.asarray(node["props"]["points"]).reshape(-1, 3)
        assert len(points) == min(MAX_DRAWN_POINTS, camera.geometry.count) < camera.geometry.count == 30_000
        # Each drawn point is one of the cloud's (float32), and the drawn ones span the cloud.
        cloud = camera.geometry.vertices.astype(np.float32)
        rows = {tuple(p) for p in cloud}
        assert all(tuple(p) in rows for p in points[::97])
        np.testing.assert_allclose(points.min(axis=0), cloud.min(axis=0), atol=0.05)
        np.testing.assert_allclose(points.max(axis=0), cloud.max(axis=0), atol=0.05)
        assert node["props"]["point_size"] == pytest.approx(2 * camera.radius)  # the points' diameter
    # The certificate uses every point: the strip's world holds the whole cloud.
    world = app.loop._world
    k = world.names.index("camera")
    assert world.geometry_of(k).count == 30_000


def test_a_mesh_gizmo_drags_the_mesh_and_the_strip_certifies_in_the_new_world(workshop):
    app = workshop
    table = _obstacle(app, "table")
    pivot = shape_pivot(table)
    turn = np.array([np.cos(0.3), 0.0, 0.0, np.sin(0.3)])  # 0.6 rad about z
    with _connect(app) as c:
        c.wait_for(lambda c: c.node("/obstacles/table"), 10)
        target = np.array([1.2, 1.1, 0.37])
        c.drag("/obstacles/table", target, wxyz=turn)
        expected = target - wxyz_to_matrix(turn) @ pivot
        wait_until(lambda: np.allclose(_obstacle(app, "table").position, expected, atol=1e-9), 5)
        np.testing.assert_allclose(_obstacle(app, "table").wxyz, turn, atol=1e-12)
        assert _obstacle(app, "table").geometry is table.geometry  # the same triangles, moved
        # The strip steps in the world with the table where it was dropped, and what it calls valid is.
        wait_until(lambda: np.allclose(app.loop._world.centre[app.loop._world.names.index("table")], expected))
        snap = wait_until(lambda: (s := app.loop.latest).state is not None and s.state.valid and s, 10)
        judge = Judge(snap.robot, [o for o in snap.obstacles if o.motion is None])
        assert not judge.strip_collides(snap.state.configurations, 6)
        # A second browser sees the gizmo where the first left it.
        with _connect(app) as late:
            late.wait_for(lambda c: np.allclose(_pose(c, "/obstacles/table")[0], target, atol=1e-6), 5)


def test_bad_poses_for_a_mesh_gizmo_are_refused_and_the_gizmo_put_back(workshop):
    app = workshop
    shelf = _obstacle(app, "shelf")
    gizmo_at = shelf.position + wxyz_to_matrix(shelf.wxyz) @ shape_pivot(shelf)
    with _connect(app) as c:
        c.wait_for(lambda c: c.node("/obstacles/shelf"), 10)
        bad = [
            ((float("nan"), 0.0, 1.0), (1.0, 0.0, 0.0, 0.0)),
            ((1e9, 0.0, 1.0), (1.0, 0.0, 0.0, 0.0)),
            ((0.0, 0.0, -49.5), (1.0, 0.0, 0.0, 0.0)),  # the gizmo within 50 m, the shelf's origin 0.8 m lower not
            ((1.0, 0.0, 1.0), (0.0, 0.0, 0.0, 0.0)),
        ]
        for k, (p, q) in enumerate(bad):
            c.drag("/obstacles/shelf", p, wxyz=q)
            c.wait_for(lambda c, k=k: len(c.notifications()) > k, 5)
            assert all("shelf not moved" in n["title"] for n in c.notifications())
        np.testing.assert_array_equal(_obstacle(app, "shelf").position, shelf.position)

        def back(c):
            node = c.node("/obstacles/shelf")
            p = None if node is None else node.get("position")
            return p is not None and np.shape(p) == (3,) and np.allclose(p, gizmo_at, atol=1e-9)

        c.wait_for(back, 5)
    seq = app.loop.latest.seq
    wait_until(lambda: app.loop.latest.seq > seq + 10)
    assert app.publisher.errors == 0 and app.loop.running


def test_the_shipped_meshes_are_added_beside_the_strip(app):
    assert set(shipped_meshes()) == {"table", "shelf"}
    assert all(p.resolve().parent == ENVIRONMENTS for p in shipped_meshes().values())
    with _connect(app) as c:
        c.set_gui("add table", True)
        c.set_gui("add shelf", True)
        wait_until(lambda: {"table_1", "shelf_1"} <= {o.name for o in app.loop.latest.obstacles}, 10)
        c.wait_for(lambda c: c.node("/obstacles/table_1/shape") and c.node("/obstacles/shelf_1/shape"), 5)
        jp = app.loop.latest.state.joint_positions.reshape(-1, 3)
        for name, file in (("table_1", "table.stl"), ("shelf_1", "shelf.glb")):
            o = _obstacle(app, name)
            assert o.shape == "mesh" and o.geometry is load_mesh(ENVIRONMENTS / file)  # the shipped file
            lowest = (o.geometry.vertices + o.position)[:, 2].min()
            nearest = (o.geometry.vertices + o.position)[:, 1].min()
            assert abs(lowest) < 1e-9  # on the floor
            assert nearest == pytest.approx(jp[:, 1].max() + 0.4)  # beside the strip
            vertices, _ = _mesh_of(c, f"/obstacles/{name}/shape")
            assert len(vertices) == len(o.geometry.vertices)
        # The strip goes on, certified, with the furniture beside it.
        snap = wait_until(lambda: (s := app.loop.latest).state is not None and s.state.valid and s, 10)
        judge = Judge(snap.robot, [o for o in snap.obstacles if o.motion is None])
        assert not judge.strip_collides(snap.state.configurations, 6)
        # Selected and removed like any obstacle; saved with its file.
        c.set_gui("selected", "table_1")
        wait_until(lambda: app.panel.selected.value == "table_1")
        c.set_gui("remove selected", True)
        wait_until(lambda: "table_1" not in {o.name for o in app.loop.latest.obstacles})
        c.wait_for(lambda c: c.node("/obstacles/table_1") is None, 5)
    saved = app.panel.current_scene().to_dict()
    shelf = next(d for d in saved["obstacles"] if d["name"] == "shelf_1")
    assert shelf["shape"] == "mesh" and Path(shelf["file"]) == ENVIRONMENTS / "shelf.glb"


@pytest.mark.parametrize(
    "preset, robot", [("workshop", "mobile_ur5"), ("point_cloud", "mobile_ur5"), ("so101_shelf", "so101")]
)
def test_the_environment_presets_load_and_run_from_the_dropdown(app, preset, robot):
    with _connect(app) as c:
        c.set_gui("preset", preset)
        snap = _running(app, preset)
        assert snap.robot.name == robot and snap.error is None
        names = {o.name for o in snap.scene.obstacles}
        assert {o.name for o in app.inbox.snapshot().obstacles} == names
        c.wait_for(lambda c: all(c.node(f"/obstacles/{n}/shape") for n in names), 10)
        c.wait_for(lambda c: c.gui_by_label("robot")["value"] == robot, 10)
        assert robot in c.gui_by_label("robot")["props"]["options"]
        assert app.panel.preset.value == preset
        n_bodies = len(snap.robot.collision_model.geometryObjects)
        c.wait_for(lambda c: len([n for n in c.nodes if n.startswith("/robot/")]) == n_bodies, 10)
        c.wait_for(lambda c: 'data-status="valid"' in c.html(), 10)
        time.sleep(0.5)
        assert app.publisher.errors == 0 and app.loop.step_errors == 0


def test_a_file_robot_is_a_choice_in_the_robot_dropdown_by_its_label(app):
    with _connect(app) as c:
        c.set_gui("preset", "so101_shelf")
        so101 = _running(app, "so101_shelf").robot
        c.wait_for(lambda c: c.gui_by_label("robot")["value"] == "so101", 10)
        c.set_gui("robot", "ur5")  # away to a named robot, the shelf kept
        wait_until(lambda: app.loop.latest.robot.name == "ur5" and app.loop.latest.state is not None, 30)
        assert "shelf" in {o.name for o in app.loop.latest.obstacles}
        wait_until(lambda: app.panel.robot.value == "ur5", 10)
        c.set_gui("robot", "so101")  # and back, by its label
        wait_until(lambda: app.loop.latest.robot is so101 and app.loop.latest.state is not None, 30)
        assert app.loop.latest.scene.robot == so101.spec
        wait_until(lambda: app.panel.robot.value == "so101", 10)
        # A label the app never ran, or a path, is refused and put back (for every browser).
        with _connect(app) as observer:
            n = len(c.notifications())
            for bad in ("so101 (2)", so101.spec.urdf, "../so101"):
                c.set_gui("robot", bad)
                try:
                    c.wait_for(lambda c, n=n: len(c.notifications()) > n, 5)
                except TimeoutError as exc:  # say what the app had, to find out why (seen once on CI)
                    raise AssertionError(
                        f"no refusal of {bad!r} within 5 s: file robots {sorted(app.panel._file_robots)}, "
                        f"dropdown {app.panel.robot.value!r}, build {app.inbox.snapshot().build!r}, "
                        f"running {app.loop.latest.scene.robot!r}, notifications {c.notifications()[-3:]}"
                    ) from exc
                n += 1
                assert c.notifications()[-1]["title"] == "unknown robot"
                wait_until(lambda: app.panel.robot.value == "so101", 5)
                observer.wait_for(lambda o: o.gui_by_label("robot")["value"] == "so101", 5)
        time.sleep(0.3)
        assert app.loop.latest.robot is so101 and app.inbox.snapshot().build is None
