"""Bad gizmo poses for a mesh and a point cloud, fuzzed against a live app.

Their gizmos sit at the middle of the geometry, not at the obstacle's origin, so every pose a
client sends is mapped back to the obstacle's frame before the Inbox checks it: that mapping must
pass anything that is not a pose on to be refused, never raise, and never let through a pose the
Inbox would refuse for the obstacle itself (a gizmo within 50 m whose obstacle is not).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from estrip_app.geometry import obstacle_pose, shape_pivot
from estrip_app.server import AppConfig, EstripApp

from ..app.conftest import wait_until
from ..app.viser_ws import ViserClient
from .conftest import fuzz_settings
from .test_client_fuzz import Baseline, _acceptable, check_healthy, check_newcomer, send_batch, vector

ENVIRONMENTS = (Path(__file__).resolve().parents[2] / "static" / "environments").resolve()
PATH = [[0, 0, 0, 0, -1.2, 1.5, -0.3, 1.57, 0], [3, 0, 0, 0, -1.2, 1.5, -0.3, 1.57, 0]]


@pytest.fixture(scope="module")
def app(tmp_path_factory):
    scene = tmp_path_factory.mktemp("scene") / "furniture.json"
    obstacles = [
        {"name": "ball", "shape": "sphere", "radius": 0.1, "position": [1.5, 1.5, 0.8]},
        {"name": "table", "shape": "mesh", "file": str(ENVIRONMENTS / "table.stl"), "position": [1.4, 0.9, 0.0]},
        {"name": "camera", "shape": "points", "file": str(ENVIRONMENTS / "shelf_camera.npy"), "radius": 0.01,
         "position": [0.0, 0.2, 0.0]},
    ]  # fmt: skip
    scene.write_text(json.dumps({"robot": "mobile_ur5", "path": PATH, "obstacles": obstacles}))
    a = EstripApp(AppConfig(port=0, light_geometry=True, animate=False, scene=str(scene))).start()
    try:
        assert a.wait_ready(30), "the app never published a first state"
        yield a
    finally:
        a.stop()


@pytest.fixture(scope="module")
def observer(app):
    with ViserClient(app.url) as c:
        c.wait_for(lambda c: c.node("/obstacles/table/shape") and c.node("/obstacles/camera/shape"), 15)
        yield c


def _pose(app, name: str) -> tuple[np.ndarray, np.ndarray]:
    o = next(o for o in app.inbox.snapshot().obstacles if o.name == name)
    return o.position, o.wxyz


@fuzz_settings(20)
@given(st.sampled_from(["table", "camera"]), st.lists(st.tuples(vector, vector), min_size=1, max_size=6))
def test_random_poses_for_mesh_and_cloud_gizmos_keep_them_valid(app, observer, name, poses):
    base = Baseline(app)
    before = _pose(app, name)
    pivot = shape_pivot(next(o for o in app.inbox.snapshot().obstacles if o.name == name))
    gizmo = f"/obstacles/{name}"
    batch = [{"type": "TransformControlsDragStartMessage", "name": gizmo, "owner": ""}]
    batch += [
        {"type": "TransformControlsUpdateMessage", "name": gizmo, "wxyz": q, "position": p, "owner": ""}
        for p, q in poses
    ]
    batch.append({"type": "TransformControlsDragEndMessage", "name": gizmo, "owner": ""})
    send_batch(app, batch)
    check_healthy(app, observer, base)  # every obstacle finite, within 50 m, unit quaternion
    # Where it is now: where it was, or where one of the poses the Inbox could take put it.
    taken = []
    for p, q in poses:
        if _acceptable(p, q):
            op, oq = obstacle_pose(pivot, np.asarray(p, float), np.asarray(q, float))
            if _acceptable(op, oq):
                taken.append((np.asarray(op, float), np.asarray(oq, float) / np.linalg.norm(oq)))
    now = _pose(app, name)
    candidates = [before, *taken]
    assert any(np.allclose(now[0], p, atol=1e-9) and np.allclose(now[1], q, atol=1e-9) for p, q in candidates)
    # The strip's world is the Inbox's: the loop certifies where the obstacle is.
    wait_until(lambda: np.allclose(app.loop._world.centre[app.loop._world.names.index(name)], now[0]), 5)


def test_a_newcomer_gets_the_furniture_after_the_fuzzing(app, observer):
    check_newcomer(app)
    with ViserClient(app.url) as late:
        late.wait_for(lambda c: c.node("/obstacles/table/shape") and c.node("/obstacles/camera/shape"), 15)
    assert app.publisher.errors == 0
