"""The browser's camera frames the scene shown: a lab's small arm fills the view as the mobile
manipulator's scenes do, and a new task mode leaves the view the user turned to."""

from __future__ import annotations

import numpy as np

from estrip_app.camera import DEFAULT_FRAMING, framing, gizmo_floor
from estrip_core import load_robot, load_scene, shipped_scenes

from .conftest import wait_until
from .viser_ws import ViserClient


def _scene(name: str):
    scene = load_scene(shipped_scenes()[name])
    return scene, load_robot(scene.robot)


def _distance(f) -> float:
    return float(np.linalg.norm(np.subtract(f.position, f.look_at)))


def test_a_small_arm_is_framed_close_and_the_mobile_scenes_as_before():
    crossing = framing(*_scene("crossing"))
    np.testing.assert_allclose(crossing.look_at, DEFAULT_FRAMING.look_at, atol=0.3)
    assert abs(_distance(crossing) - _distance(DEFAULT_FRAMING)) < 0.5
    so101, robot = _scene("so101_shelf")
    small = framing(so101, robot)
    assert 0.8 <= _distance(small) < 1.5  # 5.2 m for the crossing scene: the arm was a speck
    base = np.asarray(so101.path[0])  # the arm stands at the origin; its target is near it
    assert np.linalg.norm(np.asarray(small.look_at)[:2]) < 0.3 and base.shape == (robot.nq,)
    # Every direction the view looks from is the same: only the target and the distance change.
    u = np.subtract(small.position, small.look_at) / _distance(small)
    v = np.subtract(crossing.position, crossing.look_at) / _distance(crossing)
    np.testing.assert_allclose(u, v, atol=1e-9)


def _camera_positions(c: ViserClient) -> list[np.ndarray]:
    return [np.asarray(m["position"], float) for _, m in c.messages if m.get("type") == "SetCameraPositionMessage"]


def test_the_browser_camera_follows_a_new_scene_but_not_a_new_task_mode(app, client):
    crossing = framing(*_scene("crossing"))
    client.wait_for(lambda c: (p := _camera_positions(c)) and np.allclose(p[-1], crossing.position, atol=1e-6), 10)
    client.set_gui("preset", "ee_panda")
    wait_until(lambda: app.loop.latest.scene.name == "ee_panda" and app.loop.latest.state is not None, timeout=60)
    panda = framing(*_scene("ee_panda"))
    client.wait_for(lambda c: np.allclose(_camera_positions(c)[-1], panda.position, atol=1e-6), 10)
    looks = [np.asarray(m["look_at"], float) for _, m in client.messages if m.get("type") == "SetCameraLookAtMessage"]
    np.testing.assert_allclose(looks[-1], panda.look_at, atol=1e-6)
    assert _distance(panda) < 0.6 * _distance(crossing)
    # Its ball's gizmo is sized to the scene (2.5 times the 10 cm radius), not the 0.5 m floor.
    client.wait_for(lambda c: (n := c.node("/obstacles/ball")) and abs(n["props"]["scale"] - 0.25) < 1e-6, 10)
    crossing_ball = framing(*_scene("crossing"))
    assert gizmo_floor(crossing_ball) == 0.5 and gizmo_floor(panda) < 0.25

    # A browser that connects now gets the Panda's view at once.
    with ViserClient(app.url) as late:
        late.wait_for(lambda c: (p := _camera_positions(c)) and np.allclose(p[-1], panda.position, atol=1e-6), 10)

    sent = len(_camera_positions(client))
    generation = app.loop.latest.generation
    client.set_gui("task mode", "free")
    wait_until(lambda: app.loop.latest.generation > generation and app.loop.latest.state is not None, timeout=60)
    wait_until(lambda: app.publisher.last_published.generation == app.loop.latest.generation, timeout=10)
    assert len(_camera_positions(client)) == sent  # the user's view stays


def test_a_scene_with_a_task_frame_switches_to_free_and_back(make_app):
    """ee_panda names its task frame (panda_hand_tcp), which only end_effector mode takes: the
    dropdown's free mode drops it instead of failing the switch, and end_effector gets it back."""
    app = make_app(scene=str(shipped_scenes()["ee_panda"]))
    with ViserClient(app.url) as client:
        client.wait_for(lambda c: c.gui_by_label_or_none("task mode"), 10)
        for mode, frame in (("free", None), ("end_effector", "panda_hand_tcp")):
            generation = app.loop.latest.generation
            client.set_gui("task mode", mode)
            wait_until(lambda g=generation: app.loop.latest.generation > g and app.loop.latest.state is not None, 60)
            task = app.loop.latest.scene.task
            assert (task.mode, task.frame) == (mode, frame) and app.loop.latest.error is None
