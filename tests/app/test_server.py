"""The app in-process with raw websocket clients: what a browser would receive and send."""

from __future__ import annotations

import json
import math
import socket
import threading
import time

import numpy as np

from estrip_core import parse_scene

from .conftest import strip_points, wait_until
from .viser_ws import ViserClient

ON_PATH = (1.5, 0.35, 0.8)  # the crossing scene's ball, placed where the planned strip passes
INSIDE_ROBOT = (0.0, 0.0, 0.3)  # inside the mobile base at the (held) start configuration


def test_initial_scene_holds_robot_strip_bubbles_obstacles(app, client):
    nodes = client.nodes
    robot = [n for n in nodes if n.startswith("/robot/")]
    assert len(robot) == len(app.loop.latest.robot.collision_model.geometryObjects)  # light geometry
    assert all(nodes[n]["type"] == "MeshMessage" for n in robot)
    state = app.publisher.last_published.state  # static world: what the client has been sent
    J = state.joint_positions.shape[1]
    client.wait_for(lambda c: len(strip_points(c)) == (state.n_configs - 1) * J)
    assert np.ptp(strip_points(client)[:, :, 0]) > 2.5  # the strip spans the 3 m drive

    def n_bubbles(c):  # instances beyond the strip's bubbles are padding, scaled to zero
        return int(np.count_nonzero(np.asarray(c.node("/strip/bubbles")["props"]["batched_scales"])))

    # By default the bubbles with an obstacle within d0 (none here: the ball is beside the drive)
    # and those of the robot's and the ghosts' configurations are drawn; the rest with "all bubbles".
    from estrip_app.drawing import ghost_indices

    shown = np.isin(state.bubbles.config, [0, *ghost_indices(state.n_configs)])
    drawn = int(np.count_nonzero(shown | (np.asarray(state.bubbles.radius) < app.loop.latest.params.d0)))
    assert 0 < drawn < len(state.bubbles.radius)
    client.wait_for(lambda c: n_bubbles(c) == drawn)
    client.set_gui("all bubbles (slow without a GPU)", True)
    client.wait_for(lambda c: n_bubbles(c) == len(state.bubbles.radius) > 10)
    assert client.node("/strip/bubbles")["type"] == "BatchedMeshesMessage"
    assert client.node("/obstacles/ball")["type"] == "TransformControlsMessage"
    assert client.node("/obstacles/ball/shape")["type"] == "MeshMessage"
    assert any(n.startswith("/ghosts/") for n in nodes)
    labels = {g["props"].get("label") for g in client.gui.values()}
    for label in ("k_c contraction", "k_r repulsion", "d0 influence [m]", "step size h", "robot", "preset"):
        assert label in labels


def test_drag_onto_path_bends_the_streamed_strip(app, client):
    """The drag reaches the loop and the bent strip reaches the browser. How fast is measured by
    ``bench/app_latency.py`` (README, performance), not asserted here: a timed test fails on a
    loaded machine, not on slow code."""
    lowest = strip_points(client)[:, :, 1].min()  # the ball comes from +y: the strip bends to -y
    sent = time.monotonic()
    client.drag("/obstacles/ball", ON_PATH)

    def bent(c):
        n = c.nodes.get("/strip/lines")
        if n is None or n["updated"] < sent:
            return None
        pts = np.asarray(n["props"]["points"], float).reshape(-1, 2, 3)  # insertions change the count
        return pts[:, :, 1].min() < lowest - 0.01 and n["updated"]

    client.wait_for(bent, timeout=10)
    ball = next(o for o in app.inbox.snapshot().obstacles if o.name == "ball")
    np.testing.assert_allclose(ball.position, ON_PATH)
    # The strip moves away from the ball and stays certified.
    state = wait_until(lambda: (s := app.loop.latest.state) is not None and s.min_clearance > 0.05 and s)
    assert state.valid


def test_gui_updates_change_loop_parameters(app, client):
    client.set_gui("k_r repulsion", 2.5)
    client.set_gui("d0 influence [m]", 0.45)
    wait_until(lambda: app.loop.latest.params.k_r == 2.5 and app.loop.latest.params.d0 == 0.45)
    client.set_gui("animate obstacles", True)
    wait_until(lambda: app.loop.latest.animate)


def test_nan_and_out_of_range_gui_values_are_rejected(app, client):
    before = app.loop.latest.params
    for k, bad in enumerate((float("nan"), 1e6, -3.0, float("inf"))):
        # One at a time: viser coalesces a widget's queued updates (the latest wins).
        client.set_gui("k_r repulsion", bad)
        client.wait_for(lambda c, k=k: len(c.notifications()) > k, timeout=5)
        assert app.loop.latest.params.k_r == before.k_r
    assert app.loop.latest.params.k_r == before.k_r
    slider = client.gui_by_label("k_r repulsion")
    assert slider["value"] == before.k_r  # the previous value was put back in the browser too
    assert all("k_r" in n["title"] for n in client.notifications()[:4])
    assert app.loop.running and app.publisher.errors == 0


def test_nan_pose_and_unknown_names_are_rejected(app, client):
    ball = next(o for o in app.inbox.snapshot().obstacles if o.name == "ball")
    bad_inputs = [
        lambda: client.drag("/obstacles/ball", (float("nan"), 0.0, 1.0)),
        lambda: client.drag("/obstacles/ball", (1e9, 0.0, 1.0)),
        lambda: client.drag("/obstacles/ball", (1.0, 0.0, 1.0), wxyz=(0.0, 0.0, 0.0, 0.0)),
        lambda: client.set_gui("robot", "no_such_robot"),
        lambda: client.set_gui("preset", "../../etc/passwd"),
    ]
    for k, send in enumerate(bad_inputs):
        send()
        client.wait_for(lambda c, k=k: len(c.notifications()) > k, timeout=5)
    client.drag("/obstacles/nosuch", (1.0, 0.0, 1.0))  # no such gizmo: viser drops it
    client.drag("/obstacles/ball", (1.0, 2.0))  # a pose of the wrong shape
    client.wait_for(lambda c: len(c.notifications()) > len(bad_inputs), timeout=5)
    now = next(o for o in app.inbox.snapshot().obstacles if o.name == "ball")
    np.testing.assert_array_equal(now.position, ball.position)
    seq = app.loop.latest.seq
    wait_until(lambda: app.loop.latest.seq > seq + 10)
    assert app.loop.latest.robot.name == "mobile_ur5" and app.loop.latest.scene.name == "crossing"

    # The refused gizmo is recreated where the ball is, and every frame is still drawn.
    def gizmo_back(c):
        node = c.node("/obstacles/ball")
        p = None if node is None else node.get("position")
        return p is not None and np.shape(p) == (3,) and np.allclose(p, ball.position)

    client.wait_for(gizmo_back, 5)
    frames = app.publisher.frames
    wait_until(lambda: app.publisher.frames > frames + 10)
    assert app.publisher.errors == 0 and app.loop.running


def test_the_last_pose_of_a_fast_drag_wins(app, client):
    """Drag callbacks run in message order: the pose the user let go at is the one used."""
    poses = [(1.5, 1.5 - 0.003 * k, 0.8 + 0.001 * k) for k in range(300)]
    client.send({"type": "TransformControlsDragStartMessage", "name": "/obstacles/ball", "owner": ""})
    for p in poses:
        client.send(
            {
                "type": "TransformControlsUpdateMessage",
                "name": "/obstacles/ball",
                "wxyz": [1.0, 0, 0, 0],
                "position": list(p),
                "owner": "",
            }
        )
    client.send({"type": "TransformControlsDragEndMessage", "name": "/obstacles/ball", "owner": ""})

    def ball():
        return next(o for o in app.inbox.snapshot().obstacles if o.name == "ball").position

    wait_until(lambda: np.allclose(ball(), poses[-1]), timeout=10)
    time.sleep(0.3)
    np.testing.assert_allclose(ball(), poses[-1])


def test_obstacle_dragged_into_robot_is_shown_invalid_and_loop_runs(app, client):
    client.drag("/obstacles/ball", INSIDE_ROBOT)
    client.wait_for(lambda c: 'data-status="invalid"' in c.html(), timeout=5)
    seq = app.loop.latest.seq
    wait_until(lambda: app.loop.latest.seq > seq + 20)
    assert app.loop.latest.state.status == "invalid" and not app.loop.latest.state.valid
    client.drag("/obstacles/ball", (1.5, 2.0, 0.8))  # taken away again: certified again
    wait_until(lambda: app.loop.latest.state is not None and app.loop.latest.state.valid, timeout=10)


def test_three_clients_see_one_scene_and_any_can_drag(app):
    clients = [ViserClient(app.url) for _ in range(3)]
    try:
        for c in clients:
            c.wait_for(lambda c: c.node("/strip/lines") and c.node("/obstacles/ball"), 10)
        lowest = [strip_points(c)[:, :, 1].min() for c in clients]
        clients[1].drag("/obstacles/ball", ON_PATH)
        for c, low in zip(clients, lowest, strict=True):  # every browser sees the strip bend away
            c.wait_for(lambda c, low=low: strip_points(c)[:, :, 1].min() < low - 0.01)
        # The other two see the gizmo where client 1 put it.
        for c in (clients[0], clients[2]):
            c.wait_for(lambda c: np.allclose(c.node("/obstacles/ball").get("position", np.zeros(3)), ON_PATH), 5)
        clients[2].drag("/obstacles/ball", (1.5, 2.0, 0.8))  # another one takes it away again
        for c, low in zip(clients, lowest, strict=True):
            c.wait_for(lambda c, low=low: strip_points(c)[:, :, 1].min() > low - 0.005)
        clients[0].drag("/obstacles/ball", (1.5, 1.7, 0.9))
        wait_until(lambda: np.allclose(next(o for o in app.inbox.snapshot().obstacles).position, (1.5, 1.7, 0.9)))
    finally:
        for c in clients:
            c.close()


def test_a_client_that_vanishes_harms_nobody(app, client):
    ghost = ViserClient(app.url)
    ghost.wait_for(lambda c: c.node("/strip/lines"), 10)
    ghost.ws.socket.shutdown(socket.SHUT_RDWR)  # gone mid-stream, no close handshake
    ghost.ws.socket.close()
    seq = app.loop.latest.seq
    frames = app.publisher.frames
    t = time.monotonic()
    client.wait_for(lambda c: c.node("/strip/lines")["updated"] > t, timeout=5)
    wait_until(lambda: app.loop.latest.seq > seq + 50 and app.publisher.frames > frames + 5)
    assert app.publisher.errors == 0 and app.loop.running
    with ViserClient(app.url) as late:  # a newcomer still gets the whole scene
        late.wait_for(lambda c: c.node("/strip/lines") and c.node("/robot/0"), 10)


def test_an_exception_in_a_step_is_shown_and_the_loop_goes_on(app, client):
    strip = app.loop._setup.strip
    real = strip.step
    calls = {"n": 0}

    def faulty(world, params=None):
        calls["n"] += 1
        if calls["n"] == 3:
            raise RuntimeError("injected fault")
        return real(world, params)

    resets = {"n": 0}
    real_reset = strip.reset

    def counted_reset():
        resets["n"] += 1
        real_reset()

    strip.reset = counted_reset
    strip.step = faulty
    wait_until(lambda: app.loop.latest.error and "injected fault" in app.loop.latest.error)
    assert resets["n"] == 1  # the strip was reset
    client.wait_for(lambda c: any("injected fault" in n["body"] for n in c.notifications()), 5)
    seq = app.loop.latest.seq
    wait_until(lambda: app.loop.latest.seq > seq + 20 and app.loop.latest.state is not None)
    assert app.loop.step_errors == 1 and app.loop.latest.state.valid


def test_no_fault_outside_the_step_ends_the_loop(app, client, monkeypatch):
    strip = app.loop._setup.strip

    def broken(*args, **kwargs):
        raise RuntimeError("planner exploded")

    monkeypatch.setattr(strip, "replan", broken)
    client.set_gui("replan", True)
    wait_until(lambda: app.loop.latest.error and "planner exploded" in app.loop.latest.error)
    seq = app.loop.latest.seq
    wait_until(lambda: app.loop.latest.seq > seq + 20 and app.loop.latest.state is not None)
    assert app.loop.running
    client.drag("/obstacles/ball", INSIDE_ROBOT)  # and the status still follows the strip
    client.wait_for(lambda c: 'data-status="invalid"' in c.html(), timeout=5)


def test_the_badge_says_when_the_loop_is_gone(app, client):
    app.loop.stop()
    client.wait_for(lambda c: 'data-status="loop_stopped"' in c.html(), timeout=5)


def test_robot_switch_and_a_failing_robot_load(app, client, monkeypatch):
    client.set_gui("robot", "ur5")
    wait_until(lambda: app.loop.latest.robot.name == "ur5" and app.loop.latest.state is not None, timeout=30)
    n_bodies = len(app.loop.latest.robot.collision_model.geometryObjects)
    client.wait_for(lambda c: len([n for n in c.nodes if n.startswith("/robot/")]) == n_bodies, 5)
    assert app.loop.latest.state.configurations.shape[1] == 6

    import estrip_app.setups as setups_module

    real = setups_module.load_robot

    def broken(name):
        if name == "panda":
            raise RuntimeError("mesh files missing")
        return real(name)

    monkeypatch.setattr(setups_module, "load_robot", broken)
    client.set_gui("robot", "panda")
    wait_until(lambda: app.loop.latest.error and "panda" in app.loop.latest.error, timeout=10)
    assert app.loop.latest.robot.name == "ur5"  # the previous robot keeps running
    wait_until(lambda: app.panel.robot.value == "ur5")  # and the dropdown says so again
    client.wait_for(lambda c: c.gui_by_label("robot")["value"] == "ur5", 5)
    seq = app.loop.latest.seq
    wait_until(lambda: app.loop.latest.seq > seq + 20)


def test_dropdowns_latest_value_wins(app, client):
    client.set_gui("robot", "ur5")
    wait_until(lambda: app.inbox.snapshot().build is not None or app.loop.latest.robot.name == "ur5")
    client.set_gui("robot", "mobile_ur5")  # changed my mind before the switch was done
    wait_until(lambda: app.inbox.snapshot().build is None, timeout=30)
    time.sleep(0.2)
    assert app.loop.latest.robot.name == "mobile_ur5"


def test_preset_load_takes_the_files_world(app, client):
    seen = []
    stop = threading.Event()

    def sample():  # every snapshot of the new setup must already carry the file's obstacles
        while not stop.is_set():
            s = app.loop.latest
            if s.generation > 0:
                seen.append({o.name for o in s.obstacles})
            time.sleep(0.0005)

    sampler = threading.Thread(target=sample, daemon=True)
    sampler.start()
    client.set_gui("preset", "arm_only")
    wait_until(lambda: app.loop.latest.scene.name == "arm_only" and app.loop.latest.state is not None, timeout=30)
    assert app.loop.latest.robot.name == "ur5"
    names = {o.name for o in app.inbox.snapshot().obstacles}
    assert names == {o.name for o in app.loop.latest.scene.obstacles}
    wait_until(lambda: len(seen) > 20)
    stop.set()
    sampler.join()
    assert all(s == names for s in seen)
    client.wait_for(lambda c: c.gui_by_label("robot")["value"] == "ur5", 5)


def test_add_and_remove_obstacles(app, client):
    client.set_gui("add sphere", True)
    client.set_gui("add box", True)
    wait_until(lambda: {"sphere_1", "box_1"} <= {o.name for o in app.loop.latest.obstacles})
    client.wait_for(lambda c: c.node("/obstacles/sphere_1/shape") and c.node("/obstacles/box_1/shape"), 5)
    client.set_gui("selected", "sphere_1")
    wait_until(lambda: app.panel.selected.value == "sphere_1")
    client.set_gui("remove selected", True)
    wait_until(lambda: "sphere_1" not in {o.name for o in app.loop.latest.obstacles})
    client.wait_for(lambda c: c.node("/obstacles/sphere_1") is None, 5)
    assert "box_1" in {o.name for o in app.loop.latest.obstacles}


def test_save_scene_downloads_a_file_estrip_run_accepts(app, client):
    client.drag("/obstacles/ball", ON_PATH)
    client.set_gui("k_c contraction", 2.0)
    wait_until(lambda: app.inbox.snapshot().params.k_c == 2.0)
    client.set_gui("save scene", True)

    def content(c):
        parts = [m for _, m in c.messages if m.get("type") == "FileTransferPart"]
        start = [m for _, m in c.messages if m.get("type") == "FileTransferStartDownload"]
        if not start or len(parts) < start[0]["part_count"]:
            return None
        return start[0]["filename"], b"".join(bytes(p["content"]) for p in sorted(parts, key=lambda p: p["part_index"]))

    filename, data = client.wait_for(content, 5)
    assert filename.endswith(".json")
    scene = parse_scene(json.loads(data))
    assert scene.robot == "mobile_ur5" and scene.params.k_c == 2.0
    ball = next(o for o in scene.obstacles if o.name == "ball")
    np.testing.assert_allclose(ball.position, ON_PATH)
    assert ball.motion is None  # placed by hand: replayed where it was put
    assert math.isclose(scene.path[-1][0], 3.0)


def test_task_mode_from_the_dropdown(app, client):
    client.set_gui("task mode", "end_effector")
    wait_until(
        lambda: app.loop.latest.scene.task.mode == "end_effector" and app.loop.latest.state is not None, timeout=30
    )
    state = wait_until(lambda: (s := app.loop.latest.state) is not None and s.task_error is not None and s)
    assert state.task_error < 1e-3
    assert "posture gain" in {g["props"].get("label") for g in client.gui.values()}
    client.set_gui("posture gain", 0.2)
    wait_until(lambda: app.loop.latest.params.k_posture == 0.2)


def test_the_tension_gain_slider_sets_k_tension(app, client):
    assert app.loop.latest.params.k_tension == 2.0  # the default
    client.set_gui("tension gain", 0.5)
    wait_until(lambda: app.loop.latest.params.k_tension == 0.5)


def test_play_moves_the_robot_along_the_strip_and_pause_stops_it(app, client):
    start = app.loop.latest.state.configurations[0].copy()
    client.set_gui("play execution", True)
    wait_until(lambda: app.loop.latest.executing)
    wait_until(lambda: app.loop.latest.state.configurations[0][0] > start[0] + 0.2, timeout=10)
    client.wait_for(lambda c: c.gui_by_label_or_none("pause execution") is not None, 5)
    client.set_gui("pause execution", True)
    wait_until(lambda: not app.loop.latest.executing)
    time.sleep(0.1)
    x = app.loop.latest.state.configurations[0][0]
    time.sleep(0.5)
    assert app.loop.latest.state.configurations[0][0] == x  # paused: the robot holds
    assert app.loop.latest.state.valid


def test_replan_button_replans(app, client):
    client.set_gui("replan", True)
    wait_until(lambda: app.loop.latest.state is not None and app.loop.latest.state.replans >= 1, timeout=60)
    state = app.loop.latest.state
    np.testing.assert_allclose(state.configurations[-1], app.loop.latest.scene.path[-1])
