"""The "locked joints" field: a user holds joints of the running robot from the browser.

A lock is a new setup (the strip restarts from the plan with those joints held); a joint that
is not the robot's, or one the plan moves, is refused with a notification and the field is put
back, the running setup unchanged.
"""

from __future__ import annotations

import time

import numpy as np

from .conftest import wait_until
from .test_server import ON_PATH

FIELD = "locked joints"


def test_a_joint_locked_in_the_field_never_moves_while_the_ball_bends_the_strip(app, client):
    robot = app.loop.latest.robot
    generation = app.loop.latest.generation
    client.set_gui(FIELD, "shoulder_lift_joint, elbow_joint")
    wait_until(lambda: app.loop.latest.generation > generation and app.loop.latest.state is not None, timeout=30)
    # The new setup's gizmos are made when it is first published: a drag sent before that went to
    # the old gizmo and was lost (1 run in 8 with both cores busy). A person drags what they see.
    new = app.loop.latest.generation
    wait_until(lambda: (s := app.publisher.last_published) is not None and s.generation == new, timeout=30)
    snap = app.loop.latest
    assert snap.scene.locked_joints == ("shoulder_lift_joint", "elbow_joint")
    assert app.panel.locked.value == "shoulder_lift_joint, elbow_joint"  # what every browser is shown
    held = [robot.model.joints[robot.model.getJointId(n)].idx_q for n in snap.scene.locked_joints]
    start = np.asarray(snap.scene.path, float)[0]
    plan = start[held]
    # The crossing plan drives base_x only: every other joint, locked or not, keeps its start value.
    others = [i for i in range(robot.nq) if i not in held and robot.joint_names[i] != "base_x"]
    client.drag("/obstacles/ball", ON_PATH)  # the ball onto the path: the strip bends round it
    first = app.loop.latest.seq
    moved, valid_after_bending = 0.0, False
    deadline = time.monotonic() + 20.0
    # Every state seen holds the locked joints at the plan's values (through the invalid and
    # replanning states a ball dropped onto the strip may cause), until the strip has bent and
    # is certified again.
    while time.monotonic() < deadline and not (valid_after_bending and app.loop.latest.seq >= first + 300):
        state = app.loop.latest.state
        if state is None:  # a new setup's first update not yet made
            time.sleep(0.002)
            continue
        Q = state.configurations
        np.testing.assert_array_equal(Q[:, held], np.broadcast_to(plan, (len(Q), len(held))))
        moved = max(moved, float(np.abs(Q[:, others] - start[others]).max()))
        valid_after_bending = moved > 0.05 and state.valid
        time.sleep(0.002)
    assert moved > 0.05  # the joints not locked did move off the plan
    assert valid_after_bending, "the strip was not certified again within 20 s"


def test_a_bad_lock_is_refused_and_the_field_put_back(app, client):
    generation = app.loop.latest.generation
    bad = ["no_such_joint", "base_x", 42]  # not a joint; moved by the crossing plan; not text
    for k, value in enumerate(bad):
        client.set_gui(FIELD, value)
        client.wait_for(lambda c, k=k: len(c.notifications()) > k, timeout=5)
        wait_until(lambda: app.panel.locked.value == "", 5)  # put back for every browser
    titles = [n["title"] for n in client.notifications()]
    assert titles == ["locked joints not changed"] * 3
    bodies = [n["body"] for n in client.notifications()]
    assert "no_such_joint" in bodies[0] and "base_x" in bodies[1]
    assert app.loop.latest.generation == generation and app.loop.latest.scene.locked_joints == ()
    assert app.loop.running and app.publisher.errors == 0
