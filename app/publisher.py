"""The Publisher: about 30 times a second, the loop's latest snapshot goes to every browser.

It updates existing nodes inside one short ``server.atomic()`` (so a client never sees half a
frame), and viser replaces an unsent property update with a newer one, so a slow client gets
the latest state rather than a backlog. The loop never waits for it.
"""

from __future__ import annotations

import logging
import threading
import time

import numpy as np
import viser

from .drawing import Display, SceneView
from .loop import LoopSnapshot, StripLoop
from .panel import Panel

log = logging.getLogger("estrip.app")

#: Seconds between live-plot redraws (the plot is the heaviest GUI message).
PLOT_PERIOD = 0.25

#: Seconds between reports of a frame failure that keeps repeating.
ERROR_LOG_PERIOD = 10.0


class Publisher:
    """The display thread.

    Args:
        server: the viser server.
        loop: the strip loop whose snapshots are shown.
        view: the 3D scene nodes.
        panel: the GUI panel.
        rate_hz: display rate [Hz].
    """

    def __init__(
        self, server: viser.ViserServer, loop: StripLoop, view: SceneView, panel: Panel, rate_hz: float = 30.0
    ):
        self.server, self.loop, self.view, self.panel = server, loop, view, panel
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
        error_seq = 0
        world_version = None
        window_start = time.perf_counter()
        window_frames = 0
        last_plot = 0.0
        while not self._stop.is_set():
            t0 = time.perf_counter()
            snap = self.loop.latest
            try:
                display = self.panel.display
                self.view.set_robot(snap.robot, display.light_geometry)
                new_setup = snap.generation != generation
                if new_setup:
                    generation = snap.generation
                    self.panel.sync_to(snap)
                version = self.loop.inbox.snapshot().world_version
                if version != world_version:
                    world_version = version
                    self.panel.refresh_obstacles()
                fresh = self.last_published is None or snap.seq != self.last_published.seq
                if not self.loop.running:  # say so, once a second, instead of a frozen VALID
                    with self.server.atomic():
                        self.panel.show_status(snap, self.display_hz, t0, loop_alive=False)
                    self._stop.wait(1.0)
                    continue
                if fresh or self._display_dirty.is_set() or new_setup:
                    self._display_dirty.clear()
                    self.view.selected = self.panel.selected.value
                    with self.server.atomic():
                        self.view.sync_obstacles(
                            snap.obstacles,
                            snap.animate,
                            self._on_drag,
                            self.panel.select,
                            rebuild=new_setup,
                            placed=self.loop.inbox.snapshot().obstacles,
                        )
                        self.view.update(snap.state, display, snap.params.d0)
                        self.panel.show_status(snap, self.display_hz, t0, self.loop.running)
                        self.panel.show_execution(snap)
                    self.last_published = snap
                    self.frames += 1
                if t0 - last_plot > PLOT_PERIOD:
                    last_plot = t0
                    self.panel.show_plot(t0)
                    self.panel.reconcile(t0)
                if snap.error_seq != error_seq:
                    error_seq = snap.error_seq
                    self.panel.sync_to(snap)  # a failed switch: the dropdowns show what still runs
                    self._notify_all("elastic strip", snap.error or "")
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

    def _on_drag(self, name: str, position, wxyz, client) -> None:
        """A gizmo moved (viser's event loop, in order): one whole pose into the Inbox, or put it back."""
        try:
            self.loop.inbox.move_obstacle(name, position, wxyz)
        except Exception as exc:  # noqa: BLE001 - a bad pose is the client's problem, not ours
            self.panel.tell(client, f"{name} not moved", str(exc))
            self._restore_gizmo(name, position, wxyz)

    def _restore_gizmo(self, name: str, position, wxyz) -> None:
        """Put a gizmo back where its obstacle really is, for every browser. A pose of the right
        shape is simply overwritten; one of another shape (viser has stored it already, and
        its setters then fail) makes the publisher recreate the gizmo on its next frame."""
        entry = self.view.obstacles.get(name)
        current = next((o for o in self.loop.inbox.snapshot().obstacles if o.name == name), None)
        if entry is None or current is None:
            return
        if np.shape(position) == (3,) and np.shape(wxyz) == (4,):
            try:
                entry[1].position, entry[1].wxyz = current.position, current.wxyz
                return
            except Exception:  # noqa: BLE001
                log.debug("restoring the gizmo of %s failed", name, exc_info=True)
        self.view.invalidate(name)

    def _notify_all(self, title: str, body: str) -> None:
        for client in list(self.server.get_clients().values()):
            try:
                client.add_notification(title, body, color="red", auto_close_seconds=8.0)
            except Exception:  # noqa: BLE001 - a client that left mid-way
                log.debug("notification to a departed client", exc_info=True)
