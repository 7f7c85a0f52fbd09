"""Replays of result files: a ReplayLoop that plays a run's steps as LoopSnapshots, and the Feed
that hands the publisher either the live loop's snapshots or the replay's.

A result file (``estrip run SCENE --out RESULT``) holds each step's strip and obstacle poses; the
core's :class:`~estrip_core.ResultReplay` turns a step into a ``StripState`` (its hulls certified
again in that step's world). The :class:`ReplayLoop` thread is the only user of that replay: it
follows the timeline (a seek from the slider, or playing at a speed in simulated seconds per
second) and publishes, whenever the step shown changes, the same :class:`LoopSnapshot` the live
loop does, with a :class:`ReplayFrame` saying which step it is. The publisher and the scene view
draw it as they draw a live update; the panel's live folders are hidden meanwhile and the live
loop is paused (it goes on where it was when the replay is closed).

Obstacles of a replay cannot be dragged: a pose sent for one is refused and its gizmo put back,
as a refused live pose is (a restore request in :class:`ReplayControls`).
"""

from __future__ import annotations

import itertools
import logging
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from types import MappingProxyType
from typing import Any

import numpy as np
import viser

from estrip_core import Obstacle, ResultReplay, ResultStep, StripState

from .inbox import Controls
from .loop import StripLoop
from .snapshot import LoopSnapshot

log = logging.getLogger("estrip.app")

#: Seconds between two notifications to a client that drags an obstacle of a replay.
DRAG_NOTICE_PERIOD = 5.0


@dataclass(frozen=True)
class ReplayControls:
    """What the user asks of a replay, one consistent value (replaced whole, like ``Controls``).

    Attributes:
        index: the step last sought (slider) [0, n_steps).
        seek: number of seeks so far (the loop jumps to ``index`` when it grows).
        playing: whether the timeline runs.
        speed: simulated seconds per wall-clock second.
        restores: per obstacle name, the poses refused so far (the gizmo is put back).
        version: increases with every change.
    """

    index: int = 0
    seek: int = 0
    playing: bool = False
    speed: float = 1.0
    restores: Mapping[str, int] = field(default_factory=lambda: MappingProxyType({}))
    version: int = 0


@dataclass(frozen=True)
class Placed:
    """A replay's obstacles as shown and the poses refused for them (a :class:`~estrip_app.drawing.PlacedObstacles`)."""

    obstacles: tuple[Obstacle, ...]
    restores: Mapping[str, int]


class ReplayInbox:
    """Thread-safe store of the replay's controls (callbacks write, the ReplayLoop reads)."""

    def __init__(self, controls: ReplayControls | None = None):
        self._lock = threading.Lock()
        self._c = controls or ReplayControls()

    def snapshot(self) -> ReplayControls:
        with self._lock:
            return self._c

    def _commit(self, **changes: Any) -> ReplayControls:
        self._c = replace(self._c, version=self._c.version + 1, **changes)
        return self._c

    def seek(self, index: int) -> None:
        with self._lock:
            self._commit(index=int(index), seek=self._c.seek + 1)

    def set_playing(self, on: bool) -> None:
        with self._lock:
            self._commit(playing=bool(on))

    def toggle_playing(self) -> None:
        with self._lock:
            self._commit(playing=not self._c.playing)

    def set_speed(self, speed: float) -> None:
        with self._lock:
            self._commit(speed=float(speed))

    def refuse_pose(self, name: str) -> None:
        with self._lock:
            restores = dict(self._c.restores)
            restores[name] = restores.get(name, 0) + 1
            self._commit(restores=MappingProxyType(restores))


@dataclass(frozen=True)
class ReplayFrame:
    """What a replay's snapshot carries besides the strip: which step of which run, how it plays.

    Attributes:
        ident: which opened replay (increasing; the snapshot's ``generation`` is ``-ident``).
        label: the result's name, for the panel.
        index: the step shown, [0, n_steps).
        step: that step as the file has it (status, min clearance, update time, ...).
        times: every step's time [s], shape (n_steps,) (shared, read-only: for the plot).
        clearance: every step's min clearance [m], +inf without obstacles, shape (n_steps,).
        update_ms: every step's update time [ms], shape (n_steps,).
        playing: whether the timeline runs.
        speed: simulated seconds per wall-clock second.
    """

    ident: int
    label: str
    index: int
    step: ResultStep
    times: np.ndarray
    clearance: np.ndarray
    update_ms: np.ndarray
    playing: bool
    speed: float

    @property
    def n_steps(self) -> int:
        return len(self.times)


def _shown(obstacles: tuple[Obstacle, ...]) -> tuple[Obstacle, ...]:
    """The obstacles as the scene view is to draw them: each with a one-keyframe script at its
    pose, so that the view moves its gizmo to every step's pose (it moves only scripted gizmos;
    an unscripted gizmo is the user's to place)."""
    return tuple(replace(o, motion=np.array([[0.0, *o.position]])) for o in obstacles)


class ReplayLoop:
    """The replay thread: follows the timeline and publishes a snapshot whenever the step shown changes.

    Args:
        replay: the result's steps (only this thread calls it after ``start()``).
        ident: this replay's number (see :class:`ReplayFrame`).
        label: the result's name.
        rate_hz: how often the timeline is looked at [Hz].
    """

    def __init__(self, replay: ResultReplay, ident: int, label: str, rate_hz: float = 60.0):
        self.replay, self.ident, self.label = replay, ident, label
        self.inbox = ReplayInbox()
        self.period = 1.0 / rate_hz
        res = replay.result
        self._times = res.times
        self._clearance = res.min_clearance
        self._update_ms = res.update_ms
        for a in (self._times, self._clearance, self._update_ms):
            a.flags.writeable = False
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"Replay-{ident}", daemon=True)
        self._seq = 0
        self._error: str | None = None
        self._error_seq = 0
        self._error_time = 0.0
        self._latest = self._snapshot(0, self.inbox.snapshot(), self._state(0))
        self.steps_shown = 0

    @property
    def latest(self) -> LoopSnapshot:
        return self._latest

    @property
    def running(self) -> bool:
        return self._thread.is_alive()

    @property
    def n_steps(self) -> int:
        return len(self._times)

    def start(self) -> ReplayLoop:
        self._thread.start()
        return self

    def stop(self, timeout: float = 2.0) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout)

    # -- the thread ---------------------------------------------------------------------------
    def _run(self) -> None:
        index = 0
        clock = float(self._times[0])  # simulated time of the timeline [s]
        seek_seen = 0
        shown = (0, self.inbox.snapshot().version)  # (step, controls version) of the latest snapshot
        was_playing = False
        last = time.perf_counter()
        last_index = self.n_steps - 1
        while not self._stop.is_set():
            now = time.perf_counter()
            dt, last = now - last, now
            try:
                c = self.inbox.snapshot()
                if c.seek != seek_seen:
                    seek_seen = c.seek
                    index = int(np.clip(c.index, 0, last_index))
                    clock = float(self._times[index])
                elif c.playing:
                    if not was_playing and index == last_index:
                        index, clock = 0, float(self._times[0])  # play at the end: from the start
                    else:
                        clock += dt * c.speed
                        index = max(index, int(np.searchsorted(self._times, clock, side="right")) - 1)
                        index = min(index, last_index)
                    if index == last_index:
                        self.inbox.set_playing(False)  # the end of the run
                        c = self.inbox.snapshot()
                was_playing = c.playing
                if (index, c.version) != shown:
                    state = self._state(index) if index != self._latest_index() else self._latest.state
                    self._latest = self._snapshot(index, c, state)
                    shown = (index, c.version)
                    self.steps_shown += 1
            except Exception as exc:  # noqa: BLE001 - nothing may end the replay thread
                log.exception("replay step failed")
                self._report(f"replay failed ({type(exc).__name__}: {exc})")
                self._stop.wait(0.2)
            self._stop.wait(max(0.0, self.period - (time.perf_counter() - now)))

    def _latest_index(self) -> int:
        frame = self._latest.replay
        return frame.index if frame is not None else -1

    def _state(self, index: int) -> StripState | None:
        """Step ``index`` as a strip state; None (nothing drawn, the error reported) if it fails."""
        try:
            return self.replay.state(index)
        except Exception as exc:  # noqa: BLE001 - a step that cannot be shown must not end the replay
            log.exception("replaying step %d failed", index)
            self._report(f"step {index} cannot be shown ({type(exc).__name__}: {exc})")
            return None

    def _report(self, message: str) -> None:
        self._error = message
        self._error_seq += 1
        self._error_time = time.monotonic()

    def _snapshot(self, index: int, c: ReplayControls, state: StripState | None) -> LoopSnapshot:
        self._seq += 1
        replay = self.replay
        scene = replay.scene
        obstacles = _shown(replay.obstacles(index))
        step = replay.result.steps[index]
        controls = Controls(
            obstacles=obstacles,
            world_version=index,
            params=scene.params,
            animate=True,  # every obstacle follows its (one-keyframe) script: see _shown
            reset=0,
            build=None,
            restores=c.restores,
            version=c.version,
        )
        return LoopSnapshot(
            seq=self._seq,
            generation=-self.ident,
            robot=replay.robot,
            scene=scene,
            state=state,
            controls=controls,
            obstacles=obstacles,
            t=step.t,
            loop_hz=0.0,
            error=self._error,
            error_seq=self._error_seq,
            error_time=self._error_time,
            building=None,
            replay=ReplayFrame(
                ident=self.ident,
                label=self.label,
                index=index,
                step=step,
                times=self._times,
                clearance=self._clearance,
                update_ms=self._update_ms,
                playing=c.playing,
                speed=c.speed,
            ),
        )


class Feed:
    """What the publisher shows: the live loop's snapshots, or those of the replay that is open.

    Opening a replay pauses the live loop; closing it resumes the loop where it was. Gizmo drags
    go to the live panel's handler, or, during a replay, are refused (the gizmo is put back).
    Opening and closing may come from any thread (viser's callbacks); the newest open wins.

    Args:
        loop: the live loop.
    """

    def __init__(self, loop: StripLoop):
        self.loop = loop
        self._lock = threading.Lock()
        self._replay: ReplayLoop | None = None
        self._ids = itertools.count(1)
        self._live_drag: Any = None
        self._noticed: dict[str, float] = {}

    @property
    def latest(self) -> LoopSnapshot:
        replay = self._replay
        return replay.latest if replay is not None else self.loop.latest

    def controls(self) -> Controls | Placed:
        """The obstacles as placed now and their refused poses: the live Inbox's, or, during a
        replay, the obstacles of the step it shows last and the poses refused for them."""
        replay = self._replay
        if replay is None:
            return self.loop.inbox.snapshot()
        return Placed(replay.latest.obstacles, replay.inbox.snapshot().restores)

    @property
    def running(self) -> bool:
        replay = self._replay
        return replay.running if replay is not None else self.loop.running

    @property
    def replay(self) -> ReplayLoop | None:
        """The open replay, or None (live)."""
        return self._replay

    def open(self, replay: ResultReplay, label: str) -> ReplayLoop:
        """Show ``replay`` from its first step (paused); a replay open before is closed."""
        with self._lock:
            new = ReplayLoop(replay, next(self._ids), label).start()
            old, self._replay = self._replay, new
            self.loop.pause()
        if old is not None:
            old.stop()
        log.info("replaying %s (%d steps)", label, new.n_steps)
        return new

    def close(self) -> None:
        """Back to the live loop."""
        with self._lock:
            old, self._replay = self._replay, None
            self.loop.resume()
        if old is not None:
            old.stop()
            log.info("replay of %s closed", old.label)

    def stop(self) -> None:
        """Stop the replay thread (at shutdown)."""
        replay = self._replay
        if replay is not None:
            replay.stop()

    def set_live_drag(self, handler: Any) -> None:
        """The live handler of gizmo poses (the panel's ``on_drag``)."""
        self._live_drag = handler

    def on_drag(self, name: str, position: Any, wxyz: Any, client: viser.ClientHandle | None) -> None:
        """A gizmo moved (viser's event loop): the live panel's, or refused during a replay."""
        replay = self._replay
        if replay is None:
            if self._live_drag is not None:
                self._live_drag(name, position, wxyz, client)
            return
        replay.inbox.refuse_pose(name)
        if client is None:
            return
        now = time.monotonic()
        key = str(client.client_id)
        if now - self._noticed.get(key, -1e9) >= DRAG_NOTICE_PERIOD:
            self._noticed = {k: v for k, v in self._noticed.items() if now - v < DRAG_NOTICE_PERIOD}
            self._noticed[key] = now
            try:
                client.add_notification(
                    "a replay", "obstacles are shown as they were; 'back to live' to move them", auto_close_seconds=4.0
                )
            except Exception:  # noqa: BLE001 - the client may be gone
                log.debug("could not notify a client", exc_info=True)
