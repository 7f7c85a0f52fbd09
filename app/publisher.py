"""The Publisher: about 30 times a second, the loop's latest snapshot goes to every browser.

It is the only thread that touches the scene nodes after start-up, and it draws only from the
loop's snapshots (the strip's state and the controls it was computed from), never from the
Inbox: what one frame shows belongs to one update. It updates existing nodes inside one short
``server.atomic()`` (so a client never sees half a frame), and viser replaces an unsent property
update with a newer one, so a slow client gets the latest state rather than a backlog. The loop
never waits for it.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from typing import Protocol

import viser

from .drawing import Display, SceneView
from .loop import LoopSnapshot
from .panel import Panel

log = logging.getLogger("estrip.app")

#: Seconds between live-plot redraws (the plot is the heaviest GUI message).
PLOT_PERIOD = 0.25

#: Seconds between reports of a frame failure that keeps repeating.
ERROR_LOG_PERIOD = 10.0


class SnapshotSource(Protocol):
    """What the publisher reads: the loop's newest snapshot and whether the loop still runs
    (:class:`~estrip_app.loop.StripLoop` is one)."""

    @property
    def latest(self) -> LoopSnapshot: ...

    @property
    def running(self) -> bool: ...


class ReplayStatus(Protocol):
    """What shows a replay's step beside the scene (:class:`~estrip_app.replay_panel.ReplayPanel`)."""

    def show(self, snap: LoopSnapshot) -> None: ...


class Publisher:
    """The display thread.

    Args:
        server: the viser server.
        loop: the strip loop whose snapshots are shown (nothing else of it is read).
        view: the 3D scene nodes.
        panel: the GUI panel.
        rate_hz: display rate [Hz].
        replay_panel: shows the step of a replay's snapshot (``snap.replay``, app/replay.py) in
            place of the live status; the live panel is then left alone (None: no replays).
        on_new_scene: called with the first snapshot of each new scene or robot (the server
            frames it for the browsers: app/camera.py); not for a new task mode or lock.
    """

    def __init__(
        self,
        server: viser.ViserServer,
        loop: SnapshotSource,
        view: SceneView,
        panel: Panel,
        rate_hz: float = 30.0,
        replay_panel: ReplayStatus | None = None,
        on_new_scene: Callable[[LoopSnapshot], None] | None = None,
    ):
        self.server, self.loop, self.view, self.panel = server, loop, view, panel
        self.replay_panel = replay_panel
        self.on_new_scene = on_new_scene
        self.period = 1.0 / rate_hz
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="Publisher", daemon=True)
        self._display_dirty = threading.Event()
        self.display_hz = 0.0
        self.frames = 0
        self.last_published: LoopSnapshot | None = None
        self.errors = 0
        self._last_error, self._last_error_logged, self._errors_logged = "", 0.0, 0

    def start(self) -> None:
        self._thread.start()

    def stop(self, timeout: float = 2.0) -> None:
        self._stop.set()
        self._thread.join(timeout)

    def display_changed(self, display: Display) -> None:
        """A display checkbox changed: redraw even if the strip did not move."""
        self._display_dirty.set()

    def _run(self) -> None:
        generation = -1
        shown: tuple[str, str] | None = None  # the (scene, robot) names last framed
        error_seq = 0
        world_version: int | None = None
        source = 0  # the replay shown (its ReplayFrame.ident), 0 for the live loop
        window_start = time.perf_counter()
        window_frames = 0
        last_plot = 0.0
        while not self._stop.is_set():
            t0 = time.perf_counter()
            snap = self.loop.latest
            try:
                display = self.panel.display
                self.view.set_robot(snap.robot, display.light_geometry)
                # A replay's snapshots (snap.replay) are drawn like the loop's; their status goes to
                # the replay panel, and the live panel's widgets are left as the live loop has them.
                live = snap.replay is None or self.replay_panel is None
                new_setup = snap.generation != generation  # a replay's generation is its -ident
                if new_setup:
                    generation = snap.generation
                    if (snap.scene.name, snap.robot.name) != shown and self.on_new_scene is not None:
                        self.on_new_scene(snap)  # a task mode or a lock keeps the user's view
                    shown = (snap.scene.name, snap.robot.name)
                    if live:
                        self.panel.sync_to(snap)
                if (0 if snap.replay is None else snap.replay.ident) != source:
                    source = 0 if snap.replay is None else snap.replay.ident
                    error_seq = snap.error_seq  # the other source's errors are not news
                if live and snap.controls.world_version != world_version:
                    world_version = snap.controls.world_version
                    self.panel.refresh_obstacles(snap.controls)
                fresh = self.last_published is None or snap.seq != self.last_published.seq
                if not self.loop.running:  # say so, once a second, instead of a frozen VALID
                    with self.server.atomic():
                        self.panel.show_status(snap, self.display_hz, t0, loop_alive=False)
                    self._stop.wait(1.0)
                    continue
                if fresh or self._display_dirty.is_set() or new_setup:
                    self._display_dirty.clear()
                    self.view.selected = self.panel.selected.value if live else None
                    with self.server.atomic():
                        self.view.sync_obstacles(snap.obstacles, snap.controls, rebuild=new_setup)
                        self.view.update(snap.state, display, snap.params.d0)
                        if live:
                            self.panel.show_status(snap, self.display_hz, t0, self.loop.running)
                            self.panel.show_execution(snap)
                        if self.replay_panel is not None:
                            self.replay_panel.show(snap)
                    self.last_published = snap
                    self.frames += 1
                if t0 - last_plot > PLOT_PERIOD and live:
                    last_plot = t0
                    self.panel.show_plot(t0)
                    self.panel.reconcile(snap, t0)
                if snap.error_seq != error_seq:
                    error_seq = snap.error_seq
                    if live:
                        self.panel.sync_to(snap)  # a failed switch: the dropdowns show what still runs
                    self._notify_all("elastic strip" if live else "replay", snap.error or "")
            except Exception as exc:  # noqa: BLE001 - the display must keep going whatever a frame hit
                self.errors += 1
                self._log_error(exc, t0)
            now = time.perf_counter()
            if now - window_start >= 0.5:  # frames actually sent per second, over half a second
                self.display_hz = (self.frames - window_frames) / (now - window_start)
                window_start, window_frames = now, self.frames
            self._stop.wait(max(0.0, self.period - (now - t0)))

    def _log_error(self, exc: Exception, now: float) -> None:
        """Log a failed frame with its traceback; a repeating failure once per ``ERROR_LOG_PERIOD``
        (at 30 frames a second it would otherwise flood the log)."""
        key = f"{type(exc).__name__}: {exc}"
        if key != self._last_error or now - self._last_error_logged >= ERROR_LOG_PERIOD:
            repeats = self.errors - self._errors_logged - 1
            suffix = f" (and {repeats} times since the last report)" if repeats > 0 else ""
            log.error("publishing a frame failed%s", suffix, exc_info=exc)
            self._last_error, self._last_error_logged, self._errors_logged = key, now, self.errors

    def _notify_all(self, title: str, body: str) -> None:
        for client in list(self.server.get_clients().values()):
            try:
                client.add_notification(title, body, color="red", auto_close_seconds=8.0)
            except Exception:  # noqa: BLE001 - a client that left mid-way
                log.debug("notification to a departed client", exc_info=True)
