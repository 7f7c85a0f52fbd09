"""A scripted obstacle paused mid-motion: its gizmo, its drawn shape and the certified world agree.

The loop holds a paused script's obstacle where its last update had it, which is not its placed
pose (the script's start) and need not be the pose of the last frame published while it played.
The gizmo must show the held pose: a drag that starts and ends without moving (a click on the
gizmo) reports the gizmo's pose, which must leave the world the strip was certified in as it was,
and a refused pose must put the gizmo back there, not at the script's start.
"""

from __future__ import annotations

import time

import numpy as np

from .conftest import wait_until
from .viser_ws import ViserClient

BALL = "/obstacles/ball"


def certified_ball(app) -> np.ndarray:
    """Where the newest update placed the ball (3,) [m]."""
    return next(o for o in app.loop.latest.obstacles if o.name == "ball").position.copy()


def shown_gizmo(c: ViserClient) -> np.ndarray:
    """Where the client was last told the ball's gizmo is (3,) [m] (NaN: never told)."""
    with c._lock:
        p = c.nodes[BALL].get("position")
        return np.full(3, np.nan) if p is None else np.asarray(p, float).copy()


def pause_mid_motion(app, client: ViserClient) -> np.ndarray:
    """Play the ball's script for a while, pause it, and return the held pose once the client shows it."""
    client.set_gui("animate obstacles", True)
    wait_until(lambda: app.loop.latest.animate)
    start = certified_ball(app)
    wait_until(lambda: np.linalg.norm(certified_ball(app) - start) > 0.05, timeout=10)
    client.set_gui("animate obstacles", False)
    wait_until(lambda: not app.loop.latest.animate)
    held = certified_ball(app)
    client.wait_for(lambda c: np.allclose(shown_gizmo(c), held, atol=1e-9), timeout=5)
    return held


def test_a_paused_ball_is_shown_where_it_is_held_and_a_click_does_not_move_it(app, client):
    placed = next(o for o in app.inbox.snapshot().obstacles if o.name == "ball").position.copy()
    held = pause_mid_motion(app, client)
    assert np.linalg.norm(held - placed) > 0.05  # held away from its placed pose: the case at hand
    time.sleep(0.2)
    np.testing.assert_array_equal(certified_ball(app), held)  # paused: it stays
    # A click on the gizmo: drag start and end, no pose sent in between.
    client.send({"type": "TransformControlsDragStartMessage", "name": BALL, "owner": ""})
    client.send({"type": "TransformControlsDragEndMessage", "name": BALL, "owner": ""})
    time.sleep(0.3)  # viser's event loop handles both, the loop updates in the world they leave
    ball = next(o for o in app.inbox.snapshot().obstacles if o.name == "ball")
    np.testing.assert_allclose(ball.position, held, atol=1e-12)  # placed where it was held
    np.testing.assert_allclose(certified_ball(app), held, atol=1e-12)  # the certified world unchanged


def test_a_refused_pose_puts_a_paused_ball_back_where_it_is_held(app, client):
    held = pause_mid_motion(app, client)
    client.drag(BALL, (float("nan"), 0.0, 1.0))
    client.wait_for(lambda c: len(c.notifications()) > 0, timeout=5)
    client.wait_for(lambda c: np.allclose(shown_gizmo(c), held, atol=1e-9), timeout=5)
    np.testing.assert_allclose(certified_ball(app), held, atol=1e-12)
