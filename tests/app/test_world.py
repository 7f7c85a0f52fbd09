"""The strip certifies in the world the browser is shown, scripted motion included.

Regression: the loop once built the strip's world from display copies of scripted obstacles at
t = 0, so the strip never saw the crossing ball move while the browser showed it passing
through a strip still reported valid.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from estrip_app.inbox import Inbox
from estrip_app.loop import StripLoop
from estrip_app.setups import build_setup
from estrip_core import load_scene
from estrip_core.scene import shipped_scenes

from ..core.judge import Judge


def test_each_update_steps_in_the_world_it_publishes():
    scene = load_scene(shipped_scenes()["crossing"])
    inbox = Inbox(scene.obstacles, scene.params, animate=True)
    loop = StripLoop(inbox, build_setup(scene))  # not started: iterations driven here
    for _ in range(30):
        loop._iterate(0.1)  # 3 s of scripted time: the ball is on the path from t = 2.5 s
        shown = [o.position for o in loop.latest.obstacles]
        assert np.allclose(loop._world.centre, shown)
    assert loop.latest.obstacles[0].position[1] < 0.5  # it did move (from y = 1.5)


def test_the_strip_bends_around_the_animated_ball_and_valid_states_are_free(make_app):
    app = make_app(animate=True)  # crossing: the ball crosses the path between t = 0 and 2.5 s
    seen, deformed = [], 0.0
    deadline = time.monotonic() + 6.0
    while time.monotonic() < deadline:
        snap = app.publisher.last_published
        if snap is not None and snap.state is not None and (not seen or snap.seq != seen[-1].seq):
            seen.append(snap)
            Q = snap.state.configurations
            deformed = max(deformed, float(np.abs(Q[:, 1] - Q[0, 1]).max()))  # the base swerves in y
        time.sleep(0.05)
    assert len(seen) > 50
    assert deformed > 0.05, f"the strip never deformed ({deformed:.3f} m) while the ball crossed it"
    valid = [s for s in seen if s.state.valid][::4]
    assert len(valid) > 10
    for s in valid:  # every state the browser was shown as valid, in the world it was shown
        judge = Judge(s.robot, [replace(o, motion=None) for o in s.obstacles])
        assert not judge.strip_collides(s.state.configurations, 6), f"valid state {s.seq} collides"
