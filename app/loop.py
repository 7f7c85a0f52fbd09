"""The StripLoop: the one thread that owns the elastic strip and steps it as fast as it can.

Each iteration reads one :class:`~estrip_app.inbox.Controls` value, advances the scripted
obstacles in wall-clock time, calls ``strip.step(world, params)`` and publishes a frozen
:class:`LoopSnapshot` that carries those controls on to the publisher. Nothing here waits for
the UI: a robot or scene switch is built on a worker thread while the old strip keeps running,
and an exception inside a step is caught, reported in the snapshot, and followed by a reset of
the strip.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from concurrent.futures import Future

from estrip_core import Obstacle, ObstacleSet, Scene, StripState

from .inbox import BuildRequest, Controls, Inbox
from .setups import Setup
from .snapshot import LoopSnapshot

log = logging.getLogger("estrip.app")


#: Execution speed when the scene gives none [joint-space path length per second].
DEFAULT_SPEED = 0.4


def execution_speed(scene: Scene) -> float:
    """The scene's ``execute.speed``, or :data:`DEFAULT_SPEED` for a scene deformed in place."""
    return scene.execute_speed if scene.execute_speed > 0 else DEFAULT_SPEED


def motion_period(obstacles: tuple[Obstacle, ...], duration: float) -> float:
    """Scripted motion repeats with this period [s]: the scene's duration, or longer if a keyframe is later."""
    last = max((float(o.motion[-1, 0]) for o in obstacles if o.motion is not None), default=0.0)
    return max(duration, last + 0.5, 1.0)


def obstacles_at(obstacles: tuple[Obstacle, ...], t: float) -> tuple[Obstacle, ...]:
    """The obstacles with scripted ones placed where their script has them at ``t`` [s], for display.

    The copies keep their keyframes (the display moves only scripted gizmos), so their
    ``position_at`` still follows the script: build the strip's world with
    ``ObstacleSet.from_obstacles(obstacles, t)``, never from these copies at another time.
    """
    return tuple(o if o.motion is None else o.moved(o.position_at(t)) for o in obstacles)


def _build_in_background(request: BuildRequest) -> Future:
    """Run ``request.build`` on a daemon thread (a pool's workers are joined at exit, so a
    robot still loading would delay shutdown past the 2 s SIGTERM promise)."""
    future: Future = Future()

    def run() -> None:
        try:
            future.set_result(request.build())
        except BaseException as exc:  # noqa: BLE001 - handed to the loop, which reports it
            future.set_exception(exc)

    threading.Thread(target=run, name=f"StripBuild-{request.ident}", daemon=True).start()
    return future


class StripLoop:
    """The loop thread. ``start()``, then read :attr:`latest`; ``stop()`` joins it.

    Args:
        inbox: where the user's wishes arrive.
        setup: what to run first.
        max_rate_hz: optional cap on the update rate (None: as fast as it can).
    """

    def __init__(self, inbox: Inbox, setup: Setup, max_rate_hz: float | None = None):
        if max_rate_hz is not None and not (math.isfinite(max_rate_hz) and max_rate_hz > 0):
            raise ValueError(f"max_rate_hz must be a positive number, got {max_rate_hz!r}")
        self.inbox = inbox
        self._setup = setup
        self._max_rate_hz = max_rate_hz
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="StripLoop", daemon=True)
        self._pending: tuple[BuildRequest, Future] | None = None
        self._generation = 0
        self._seq = 0
        self._t = 0.0
        self._hz = 0.0
        self._error: str | None = None
        self._error_seq = 0
        self._error_time = 0.0
        self._reset_seen = inbox.snapshot().reset
        self._replan_seen = inbox.snapshot().replan
        self._world_key: tuple[int, float | None] | None = None
        self._world: ObstacleSet | None = None
        self._world_obstacles: tuple[Obstacle, ...] = ()
        self._state: StripState | None = None
        self._insertions = self._removals = 0
        self._latest = self._snapshot(inbox.snapshot(), None)
        self.step_errors = 0
        self._paused = threading.Event()

    # -- public ----------------------------------------------------------------------------
    @property
    def latest(self) -> LoopSnapshot:
        """The newest snapshot (a reference read: never blocks)."""
        return self._latest

    def start(self) -> None:
        self._thread.start()

    def stop(self, timeout: float = 2.0) -> None:
        """Stop the thread and wait up to ``timeout`` s for it."""
        self._stop.set()
        self._thread.join(timeout)

    @property
    def running(self) -> bool:
        return self._thread.is_alive()

    def pause(self) -> None:
        """Hold the strip where it is, updating nothing (while a replay is shown: the loop would
        otherwise take a core for a strip nobody sees); :meth:`resume` goes on from there."""
        self._paused.set()

    def resume(self) -> None:
        self._paused.clear()

    @property
    def paused(self) -> bool:
        return self._paused.is_set()

    # -- the loop ---------------------------------------------------------------------------
    def _run(self) -> None:
        last = window_start = time.perf_counter()
        window_seq = self._seq
        while not self._stop.is_set():
            if self._paused.is_set():
                self._stop.wait(0.05)
                last = time.perf_counter()  # scripted time does not jump on resume
                continue
            now = time.perf_counter()
            dt, last = now - last, now
            try:
                self._iterate(dt)
            except Exception as exc:  # noqa: BLE001 - nothing may end the loop thread
                self._fault("loop iteration", exc)
            if now - window_start >= 0.25:  # rate over a quarter second, smoothed over about a second
                rate = (self._seq - window_seq) / (now - window_start)
                self._hz = rate if self._hz == 0 else 0.7 * self._hz + 0.3 * rate
                window_start, window_seq = now, self._seq
            if self._max_rate_hz is not None:
                spare = 1.0 / self._max_rate_hz - (time.perf_counter() - now)
                if spare > 0:
                    self._stop.wait(spare)
            else:
                time.sleep(0)  # hand the GIL to viser's and the publisher's threads

    def _iterate(self, dt: float) -> None:
        """One update: controls, setup switches, scripted time, the step, execution, snapshot."""
        c = self.inbox.snapshot()
        if self._handle_build(c):
            c = self.inbox.snapshot()  # the new setup's world and gains, from its first update
        if c.animate:
            self._t += dt
        self._state = self._setup.strip.step(self._world_for(c), c.params)
        self._insertions += self._state.insertions
        self._removals += self._state.removals
        if c.executing and self._state.valid:
            # Along the strip just certified in this world (advance holds otherwise).
            self._setup.strip.advance(execution_speed(self._setup.scene) * dt)
        if c.executing and self._setup.strip.at_goal:
            self.inbox.set_executing(False)  # arrived: play starts again after a reset
        self._latest = self._snapshot(c, self._state)

    def _fault(self, where: str, exc: Exception) -> None:
        """An exception anywhere in an update: report it, reset the strip, publish, go on."""
        self.step_errors += 1
        log.exception("%s failed; resetting the strip", where)
        self._report(f"strip update failed ({type(exc).__name__}: {exc}); the strip was reset")
        try:
            self._setup.strip.reset()
        except Exception:  # noqa: BLE001
            log.exception("strip reset failed")
        self._state = None
        try:
            self._latest = self._snapshot(self.inbox.snapshot(), None)
        except Exception:  # noqa: BLE001
            log.exception("publishing a snapshot after a fault failed")
        self._stop.wait(0.05)  # a persistent fault must not flood the log

    def _replan(self, c: Controls) -> None:
        if c.replan == self._replan_seen:
            return
        self._replan_seen = c.replan
        if not self._setup.strip.replan(self._world_for(c), c.params):
            self._report("a replanning is running already")

    def _world_for(self, c: Controls) -> ObstacleSet:
        scripted = c.animate and any(o.motion is not None for o in c.obstacles)
        period = motion_period(c.obstacles, self._setup.scene.duration)
        t = math.fmod(self._t, period) if scripted else None
        key = (c.world_version, t)
        if key != self._world_key:
            # Static obstacles stay where they are; scripted ones are placed at t (held where
            # they are when the motion is paused). The strip and the display see the same world.
            at_t = t if t is not None else math.fmod(self._t, period)
            self._world_obstacles = obstacles_at(c.obstacles, at_t)
            self._world = ObstacleSet.from_obstacles(c.obstacles, at_t)
            self._world_key = key
        assert self._world is not None
        return self._world

    def _handle_build(self, c: Controls) -> bool:
        """Resets, replans and setup switches; True when a new setup was adopted."""
        if c.reset != self._reset_seen:
            self._reset_seen = c.reset
            self._setup.strip.reset()
        self._replan(c)
        request = c.build
        if request is not None and (self._pending is None or self._pending[0].ident != request.ident):
            self._pending = (request, _build_in_background(request))
        if self._pending is None or not self._pending[1].done():
            return False
        request, future = self._pending
        self._pending = None
        try:
            setup = future.result()
        except Exception as exc:  # noqa: BLE001 - a failed load keeps the previous setup running
            log.warning("could not load %s: %s", request.label, exc)
            self._report(f"could not load {request.label}: {exc}; still running {self._setup.scene.robot}")
            self.inbox.finish_build(request.ident, None, None)
            return False
        self._setup = setup
        self._generation += 1
        self._state = None
        self._insertions = self._removals = 0
        self._t = 0.0
        self._world_key = None
        self._error = None  # a new setup starts with a clean slate
        if request.keep_world:
            self.inbox.finish_build(request.ident, None, None)
        else:
            self.inbox.finish_build(request.ident, setup.scene.obstacles, setup.scene.params)
        return True

    def _report(self, message: str) -> None:
        self._error = message
        self._error_seq += 1
        self._error_time = time.monotonic()

    def _snapshot(self, c: Controls, state: StripState | None) -> LoopSnapshot:
        self._seq += 1
        pending = self._pending[0].label if self._pending is not None else (c.build.label if c.build else None)
        return LoopSnapshot(
            seq=self._seq,
            generation=self._generation,
            robot=self._setup.robot,
            scene=self._setup.scene,
            state=state,
            controls=c,
            obstacles=self._world_obstacles if self._world is not None else c.obstacles,
            t=self._t,
            loop_hz=self._hz,
            error=self._error,
            error_seq=self._error_seq,
            error_time=self._error_time,
            building=pending,
            insertions=self._insertions,
            removals=self._removals,
            at_goal=self._setup.strip.at_goal,
            speed=execution_speed(self._setup.scene),
        )
