"""Routes in the live app: a ball dragged through the strip and beyond it (issue: the strip never
gets stuck). The strip, run through, replans around the ball; once the ball rests beyond the
path, the scene's plan is free again and the strip is back on it within a second, and the
status says which route the strip follows and how often it switched."""

from __future__ import annotations

import time

import numpy as np

from estrip_core import RouteOrigin

from ..core.test_routes import segment_distance
from .conftest import strip_points

THROUGH = (1.5, 0.0, 0.8)  # the crossing scene's ball (r = 0.2 m) right on the planned base path
BEYOND = (1.5, -1.6, 0.8)  # at rest 1.6 m beside the path, on the other side
RECOVER = 0.03  # "on the plan": the judge's --recover bound [m and rad]; the last cm straightens slowly


def _markdown(c) -> str:
    with c._lock:
        return "\n".join(g["props"].get("_markdown", "") for g in c.gui.values() if g["type"] == "GuiMarkdownMessage")


def test_a_ball_dragged_through_the_strip_and_beyond_leaves_it_back_on_the_plan_within_1s(app, client):
    client.wait_for(lambda c: len(strip_points(c)) > 1 and app.loop.latest.state.valid, 10)  # the strip drawn
    low, high = (f(strip_points(client)[:, :, 1]) for f in (np.min, np.max))  # the straight plan, y [m]
    client.drag("/obstacles/ball", THROUGH)

    # Run through, the strip is uncertified; it deforms (or replans) round the ball and is
    # certified again.
    def round_the_ball(c) -> bool:
        s, y = app.loop.latest.state, strip_points(c)[:, :, 1]
        return s is not None and s.valid and (y.max() > high + 0.1 or y.min() < low - 0.1)

    client.wait_for(round_the_ball, 20)
    assert app.loop.latest.state.min_clearance > 0.0

    sent = time.monotonic()
    client.drag("/obstacles/ball", BEYOND)

    def back(c) -> bool:
        n = c.nodes.get("/strip/lines")
        if n is None or n["updated"] < sent:
            return False
        y = np.asarray(n["props"]["points"], float).reshape(-1, 2, 3)[:, :, 1]
        return bool(y.min() > low - RECOVER and y.max() < high + RECOVER)

    client.wait_for(back, timeout=1.0)  # seen by the browser within 1 s of the drag
    state = app.loop.latest.state
    assert state.valid and state.route == RouteOrigin.PLAN
    a, b = (np.asarray(q, float) for q in (app.loop.latest.scene.path[0], app.loop.latest.scene.path[-1]))
    assert segment_distance(state.configurations, a, b).max() < RECOVER  # from the straight plan
    if state.switches:  # the status says it (the strip snapped back to the plan: a switch)
        client.wait_for(lambda c: f"**route** plan · **switches** {state.switches}" in _markdown(c), 5)
