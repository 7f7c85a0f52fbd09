"""The app's one-way data path: callbacks -> Inbox -> loop -> snapshot -> publisher -> view.

The scene view alone (a real viser server, no client), the loop's snapshots, and the whole app
with raw websocket clients: callbacks are registered once per gizmo, a refused pose comes back
to every browser by way of the Inbox and the publisher, and nothing but the publisher thread
reads the Inbox for drawing or queues scene messages.
"""

from __future__ import annotations

import asyncio
import contextlib
import threading
import time
from collections.abc import Iterator

import numpy as np
import pytest
import viser

from estrip_app.drawing import SceneView
from estrip_app.inbox import Inbox
from estrip_app.loop import StripLoop
from estrip_app.setups import build_setup
from estrip_core import Obstacle, StripParams, load_scene, shipped_scenes

from .conftest import wait_until
from .viser_ws import ViserClient

BALL = np.array([1.0, 1.0, 0.5])


@pytest.fixture
def server():
    s = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    yield s
    s.stop()


def _view(server: viser.ViserServer) -> tuple[SceneView, Inbox, list]:
    drags: list = []
    ball = Obstacle(name="ball", shape="sphere", radius=0.2, position=BALL)
    inbox = Inbox((ball,), StripParams(), animate=False)
    view = SceneView(server, on_drag=lambda *a: drags.append(a), on_click=lambda name: None, controls=inbox.snapshot)
    return view, inbox, drags


def _drain(server: viser.ViserServer) -> None:
    """Wait until viser's event loop has run everything queued on it so far (gizmo writes)."""
    asyncio.run_coroutine_threadsafe(asyncio.sleep(0), server.get_event_loop()).result(timeout=5)


def _sync(view: SceneView, inbox: Inbox) -> viser.TransformControlsHandle:
    c = inbox.snapshot()
    view.sync_obstacles(c.obstacles, c)
    _drain(view.server)
    return view.obstacles["ball"][1]


@contextlib.contextmanager
def _loop_held(server: viser.ViserServer) -> Iterator[None]:
    """Keep viser's event loop busy inside the block: what is queued there meanwhile runs after it."""
    release, held = threading.Event(), threading.Event()

    def hold() -> None:
        held.set()
        release.wait(5)

    server.get_event_loop().call_soon_threadsafe(hold)
    assert held.wait(5)
    try:
        yield
    finally:
        release.set()
        _drain(server)


def test_a_refused_pose_of_the_right_shape_is_overwritten_in_place(server):
    view, inbox, _ = _view(server)
    gizmo = _sync(view, inbox)
    gizmo._impl.position = np.array([1e9, 0.0, 1.0])  # what viser stores from the client's message
    gizmo._impl.wxyz = np.array([0.0, 0.0, 0.0, 0.0])
    assert _sync(view, inbox) is gizmo and gizmo.position[0] == 1e9  # no restore was asked for
    inbox.refuse_pose("ball")
    assert _sync(view, inbox) is gizmo
    np.testing.assert_allclose(gizmo.position, BALL)
    np.testing.assert_allclose(gizmo.wxyz, (1.0, 0.0, 0.0, 0.0))


@pytest.mark.parametrize("stored", [np.array([1.0, 2.0]), np.array(["a", "b", "c"]), np.array([[1.0, 2.0, 3.0]])])
def test_a_refused_pose_of_another_shape_or_type_recreates_the_gizmo(server, stored):
    view, inbox, _ = _view(server)
    gizmo = _sync(view, inbox)
    gizmo._impl.position = stored
    inbox.refuse_pose("ball")
    again = _sync(view, inbox)
    assert again is not gizmo and gizmo._impl.removed
    np.testing.assert_allclose(again.position, BALL)
    assert again.position.dtype.kind == "f" and again.position.shape == (3,)


def test_a_restore_is_carried_out_once_and_never_undoes_an_accepted_drag(server):
    view, inbox, _ = _view(server)
    gizmo = _sync(view, inbox)
    inbox.refuse_pose("ball")
    _sync(view, inbox)
    moved = np.array([1.5, 0.4, 0.8])
    gizmo._impl.position = moved.copy()  # the client drags on; this pose is accepted
    inbox.move_obstacle("ball", moved, (1.0, 0.0, 0.0, 0.0))
    for _ in range(5):
        assert _sync(view, inbox) is gizmo
    np.testing.assert_allclose(gizmo.position, moved)


def test_a_put_back_overtaken_by_an_accepted_drag_is_dropped(server):
    """The put-back is written on viser's event loop (where the pose messages are applied), so
    it can run after later messages; one that an accepted drag overtook must not undo it."""
    view, inbox, _ = _view(server)
    gizmo = _sync(view, inbox)
    moved = np.array([1.5, 0.4, 0.8])
    with _loop_held(server):
        inbox.refuse_pose("ball")
        c = inbox.snapshot()
        view.sync_obstacles(c.obstacles, c)  # the put-back, queued behind the held loop
        gizmo._impl.position = moved.copy()  # then a client's pose, accepted
        inbox.move_obstacle("ball", moved, (1.0, 0.0, 0.0, 0.0))
    np.testing.assert_allclose(gizmo.position, moved)
    assert _sync(view, inbox) is gizmo
    np.testing.assert_allclose(gizmo.position, moved)


def test_a_put_back_overtaken_by_another_refusal_leaves_it_to_that_refusal(server):
    view, inbox, _ = _view(server)
    gizmo = _sync(view, inbox)
    with _loop_held(server):
        inbox.refuse_pose("ball")
        c = inbox.snapshot()
        view.sync_obstacles(c.obstacles, c)  # the first put-back, queued
        gizmo._impl.position = np.array([9.0, 9.0, 9.0])  # a second refused pose
        inbox.refuse_pose("ball")
    np.testing.assert_allclose(gizmo.position, (9.0, 9.0, 9.0))  # the first put-back was dropped...
    assert _sync(view, inbox) is gizmo
    np.testing.assert_allclose(gizmo.position, BALL)  # ...and the second one puts the gizmo back


def test_gizmo_poses_are_written_on_the_event_loop_only(server, monkeypatch):
    """Every pose the view writes to a gizmo (a put-back, a scripted move) is written on viser's
    event loop: from another thread, its two writes could land between viser's application of a
    client's pose message and the drag handler's reads (a refused position with the restored
    orientation was committed, under load)."""
    original = next(k.__dict__["position"] for k in viser.TransformControlsHandle.__mro__ if "position" in k.__dict__)
    writers: list[int] = []

    def set_position(handle, value):
        writers.append(threading.get_ident())
        original.fset(handle, value)

    monkeypatch.setattr(viser.TransformControlsHandle, "position", property(original.fget, set_position))
    loop_thread: list[int] = []
    server.get_event_loop().call_soon_threadsafe(lambda: loop_thread.append(threading.get_ident()))
    view, inbox, _ = _view(server)
    gizmo = _sync(view, inbox)
    gizmo._impl.position = np.array([1.0, 0.0, 1.0])
    inbox.refuse_pose("ball")
    _sync(view, inbox)
    np.testing.assert_allclose(gizmo.position, BALL)
    keyframes = np.array([[0.0, *BALL], [1.0, *(BALL + 1.0)]])
    for k in range(1, 4):  # a scripted obstacle's gizmo follows the pose its script has it at
        shown = (Obstacle(name="ball", shape="sphere", radius=0.2, position=BALL + 0.1 * k, motion=keyframes),)
        view.sync_obstacles(shown, inbox.snapshot())
        _drain(server)
        np.testing.assert_allclose(gizmo.position, BALL + 0.1 * k)
    assert len(writers) == 4 and set(writers) == {loop_thread[0]}, (writers, loop_thread)


def test_the_drag_handler_is_registered_once_per_gizmo_whatever_the_frames(server):
    view, inbox, drags = _view(server)
    inbox.set_animate(True)
    for k in range(50):
        inbox.move_obstacle("ball", BALL + [0.01 * k, 0, 0], (1.0, 0.0, 0.0, 0.0))
        gizmo = _sync(view, inbox)
    assert len(gizmo._impl_aux.update_cb) == 1
    assert len(view.obstacles["ball"][2]._impl.click_cb) == 1  # the shape's click handler
    assert drags == []  # nothing but a client's message calls it


def test_each_snapshot_carries_the_controls_it_was_computed_from():
    scene = load_scene(shipped_scenes()["crossing"])
    inbox = Inbox(scene.obstacles, scene.params, animate=False)
    loop = StripLoop(inbox, build_setup(scene))  # not started: iterations driven here
    loop._iterate(0.01)
    assert loop.latest.controls is inbox.snapshot()
    inbox.move_obstacle("ball", (1.5, 0.35, 0.8), (1.0, 0.0, 0.0, 0.0))
    inbox.set_param("k_r", 2.5)
    inbox.refuse_pose("ball")
    assert loop.latest.controls is not inbox.snapshot()  # until the next update
    loop._iterate(0.01)
    snap = loop.latest
    assert snap.controls is inbox.snapshot()
    assert snap.params.k_r == 2.5 and dict(snap.controls.restores) == {"ball": 1}
    np.testing.assert_allclose(snap.obstacles[0].position, (1.5, 0.35, 0.8))  # the world it stepped in
    np.testing.assert_allclose(loop._world.centre[0], (1.5, 0.35, 0.8))


# -- the whole app -------------------------------------------------------------------------------
def _count_calls(monkeypatch, cls: type, name: str) -> list[str]:
    """Record the thread of every call of ``cls.name`` (a method) from now on."""
    calls: list[str] = []
    real = getattr(cls, name)

    def spy(self, *args, **kwargs):
        calls.append(threading.current_thread().name)
        return real(self, *args, **kwargs)

    monkeypatch.setattr(cls, name, spy)
    return calls


def test_callbacks_are_registered_once_while_frames_stream(make_app, monkeypatch):
    created = _count_calls(monkeypatch, viser.SceneApi, "add_transform_controls")
    registered = _count_calls(monkeypatch, viser.TransformControlsHandle, "on_update")
    app = make_app(animate=True)  # the crossing ball follows its script: its gizmo moves every frame
    with ViserClient(app.url) as client:
        client.wait_for(lambda c: c.node("/obstacles/ball"), 10)
        frames = app.publisher.frames
        wait_until(lambda: app.publisher.frames > frames + 60, 20)
        assert len(created) == len(registered) == 1
        client.drag("/obstacles/ball", (1.0, 2.0, 0.0, 0.0))  # refused, of another shape: recreated
        wait_until(lambda: len(created) == 2, 5)
        frames = app.publisher.frames
        wait_until(lambda: app.publisher.frames > frames + 30, 20)
    assert len(created) == len(registered) == 2
    assert app.publisher.errors == 0


def test_a_refused_pose_comes_back_to_every_browser_through_the_publisher(app, monkeypatch):
    reads = _count_calls(monkeypatch, Inbox, "snapshot")
    queued: list[tuple[str, str, object]] = []
    scene = app.server.scene
    real_queue = scene._queue_scene_message

    def spy(message):
        name = getattr(message, "name", None)
        queued.append((threading.current_thread().name, type(message).__name__, message.excluded_self_client, name))
        real_queue(message)

    monkeypatch.setattr(scene, "_queue_scene_message", spy)
    ball = next(o for o in app.inbox.snapshot().obstacles if o.name == "ball").position.copy()
    a, b = ViserClient(app.url), ViserClient(app.url)
    try:
        for c in (a, b):
            c.wait_for(lambda c: c.node("/obstacles/ball") and c.node("/strip/lines"), 10)
        sent = time.monotonic()
        a.drag("/obstacles/ball", (1e9, 0.0, 1.0))  # the right shape, refused (beyond the workspace)

        def back(c: ViserClient):
            # A pose for the ball's gizmo arrived after the drag, and it is the real one.
            moves = [
                m
                for t, m in c.messages
                if t > sent and m.get("name") == "/obstacles/ball" and m.get("type") == "SetPositionMessage"
            ]
            return moves and np.allclose(moves[-1]["position"], ball)

        a.wait_for(back, 5)  # the sender's gizmo, and so its next drag, starts from the real pose
        b.wait_for(back, 5)  # the other browser, shown the refused pose by viser, sees it back
        a.wait_for(lambda c: any(n["title"] == "ball not moved" for n in c.notifications()), 5)
        a.drag("/obstacles/ball", (1.5, 1.2, 0.8))  # and a good drag is taken
        wait_until(lambda: np.allclose(app.loop.latest.controls.obstacles[0].position, (1.5, 1.2, 0.8)))
    finally:
        a.close()
        b.close()
    assert "Publisher" not in reads, "the publisher read the Inbox"
    # Every scene message after start-up is the publisher's, but for viser's own relay of a
    # client's gizmo pose to the other clients (excluded_self_client set) and the put-back of the
    # refused pose, which the publisher hands to viser's event loop (where the gizmo's pose
    # messages are applied: see SceneView._put_back).
    loop_thread: list[str] = []
    app.server.get_event_loop().call_soon_threadsafe(lambda: loop_thread.append(threading.current_thread().name))
    wait_until(lambda: loop_thread)
    ours = {thread for thread, _, relay, _ in queued if relay is None}
    assert ours <= {"Publisher", loop_thread[0]} and "Publisher" in ours, queued
    put_back = [(kind, name) for thread, kind, relay, name in queued if relay is None and thread == loop_thread[0]]
    gizmo_pose = {("SetPositionMessage", "/obstacles/ball"), ("SetOrientationMessage", "/obstacles/ball")}
    assert put_back and set(put_back) <= gizmo_pose, put_back
    assert app.publisher.errors == 0
