"""The LoopSnapshot: what one loop update hands on to the publisher (and what tests read).

The data path runs one way: callbacks -> Inbox -> loop -> snapshot -> publisher -> view. A
snapshot is frozen and complete: the strip's state, the world it was certified in, and the
Inbox value (:class:`~estrip_app.inbox.Controls`) it was computed from, so the publisher and
the panel's status never need to look anywhere else.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

from estrip_core import Obstacle, Robot, Scene, StripParams, StripState

from .inbox import Controls

if TYPE_CHECKING:
    from .replay import ReplayFrame


@dataclass(frozen=True)
class LoopSnapshot:
    """What the loop shows the world after an update (frozen; the publisher and tests read it).

    Attributes:
        seq: update counter since start.
        generation: increases each time a new setup (robot, scene, task) is adopted.
        robot: the robot being run.
        scene: the scene being run.
        state: the strip's latest state (None before the first update of a setup).
        controls: the Inbox value this update was computed from (obstacles as placed, gains,
            modes, refused poses): the publisher shows the user's side from here, never from the
            Inbox itself, so everything in one frame belongs to one update.
        obstacles: the obstacles as the update saw them, scripted ones at time ``t``.
        t: scripted-motion time [s].
        loop_hz: smoothed update rate [Hz].
        error: the latest error message (a failed step, a failed build), or None.
        error_seq: increases with each new error.
        error_time: ``time.monotonic()`` of the latest error.
        building: label of a setup being built, or None.
        insertions, removals: configurations inserted and removed since the setup was adopted.
        at_goal: whether the robot has reached the goal.
        speed: execution speed [joint-space path length per second].
        replay: for a step of a replayed result file (app/replay.py), which step and how it
            plays; None for the live loop's updates.
    """

    seq: int
    generation: int
    robot: Robot
    scene: Scene
    state: StripState | None
    controls: Controls
    obstacles: tuple[Obstacle, ...]
    t: float
    loop_hz: float
    error: str | None
    error_seq: int
    building: str | None
    insertions: int = 0
    removals: int = 0
    error_time: float = 0.0
    at_goal: bool = False
    speed: float = 0.0
    replay: ReplayFrame | None = None

    @property
    def params(self) -> StripParams:
        """The gains used."""
        return self.controls.params

    @property
    def animate(self) -> bool:
        """Whether scripted motion is playing."""
        return self.controls.animate

    @property
    def executing(self) -> bool:
        """Whether the robot is moving along the strip."""
        return self.controls.executing
