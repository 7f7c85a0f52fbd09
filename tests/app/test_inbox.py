"""The Inbox alone: whole values, a version per change, and refused poses as restore requests."""

from __future__ import annotations

import numpy as np
import pytest

from estrip_app.inbox import Inbox
from estrip_core import Obstacle, SceneError, StripParams


def _inbox() -> Inbox:
    ball = Obstacle(name="ball", shape="sphere", radius=0.2, position=np.array([1.0, 1.0, 0.5]))
    box = Obstacle(name="box", shape="box", size=np.array([0.2, 0.2, 0.2]), position=np.array([2.0, -1.0, 0.5]))
    return Inbox((ball, box), StripParams(), animate=False)


def test_a_refused_pose_asks_for_its_gizmo_back_and_changes_nothing_else():
    inbox = _inbox()
    before = inbox.snapshot()
    inbox.refuse_pose("ball")
    inbox.refuse_pose("ball")
    inbox.refuse_pose("box")
    after = inbox.snapshot()
    assert dict(after.restores) == {"ball": 2, "box": 1}
    assert after.obstacles == before.obstacles and after.world_version == before.world_version
    assert after.params == before.params and after.version == before.version + 3
    assert dict(before.restores) == {}  # an older value is never changed by a newer request
    with pytest.raises(TypeError):
        after.restores["ball"] = 0  # type: ignore[index]  # read-only: a snapshot stays as it was taken


def test_every_change_is_one_new_version_and_obstacle_changes_a_new_world():
    inbox = _inbox()
    c0 = inbox.snapshot()
    c1 = inbox.set_param("k_r", 2.0)
    assert c1.version == c0.version + 1 and c1.world_version == c0.world_version and c1.params.k_r == 2.0
    inbox.move_obstacle("ball", (1.5, 0.5, 0.8), (1.0, 0.0, 0.0, 0.0))
    c2 = inbox.snapshot()
    assert c2.version == c1.version + 1 and c2.world_version == c1.world_version + 1
    np.testing.assert_allclose(c2.obstacles[0].position, (1.5, 0.5, 0.8))
    inbox.set_animate(True)
    inbox.request_reset()
    inbox.request_replan()
    c3 = inbox.snapshot()
    assert c3.version == c2.version + 3 and c3.world_version == c2.world_version
    assert c3.animate and c3.reset == 1 and c3.replan == 1
    c4 = inbox.remove_obstacle("box")
    assert c4.version == c3.version + 1 and [o.name for o in c4.obstacles] == ["ball"]


def test_a_bad_pose_is_refused_whole():
    inbox = _inbox()
    before = inbox.snapshot()
    for position, wxyz in (
        ((np.nan, 0.0, 1.0), (1.0, 0.0, 0.0, 0.0)),
        ((1e9, 0.0, 1.0), (1.0, 0.0, 0.0, 0.0)),
        ((1.0, 2.0), (1.0, 0.0, 0.0, 0.0)),
        ((1.0, 0.0, 1.0), (0.0, 0.0, 0.0, 0.0)),
        (("a", "b", "c"), (1.0, 0.0, 0.0, 0.0)),
    ):
        with pytest.raises(SceneError):
            inbox.move_obstacle("ball", position, wxyz)
    with pytest.raises(SceneError, match="no obstacle named"):
        inbox.move_obstacle("nosuch", (1.0, 0.0, 1.0), (1.0, 0.0, 0.0, 0.0))
    assert inbox.snapshot() is before  # nothing changed, not even the version
