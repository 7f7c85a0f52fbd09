"""The Replay folder: open a shipped or saved result file, and watch it step by step.

In the live app it offers the shipped results (``static/replays``, a dropdown: only those files,
never a path a client names) and an upload button for a result saved on the user's machine
(at most :data:`MAX_UPLOAD_BYTES`, parsed in memory; a scene in it may name only the shipped
environment files, by name). While a replay is open it shows the step's status and numbers, a
timeline slider, play/pause and speed, the plot of min clearance and update time over the whole
run with the step shown marked, and "back to live"; the live folders are hidden meanwhile.

Callbacks (viser's threads) validate what a client sent and write the replay's inbox or open and
close replays through the :class:`~estrip_app.replay.Feed`; a refused value is put back and the
sender told why. :meth:`ReplayPanel.show` runs on the publisher thread, from snapshots only.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from pathlib import PurePath
from typing import Any

import numpy as np
import viser

from estrip_core import (
    EstripError,
    ResultReplay,
    RunResult,
    decode_result,
    load_result,
    parse_result,
    shipped_results,
)

from .panel import STATUS_COLORS, Panel, quoted, show_value
from .replay import Feed, ReplayFrame
from .snapshot import LoopSnapshot

log = logging.getLogger("estrip.app")

#: Largest result file a browser may upload [bytes] (a 30 s run of 24 configurations is ~7 MB).
MAX_UPLOAD_BYTES = 16 * 1024 * 1024

#: Playback speeds offered: label -> simulated seconds per wall-clock second.
SPEEDS: dict[str, float] = {"0.1×": 0.1, "0.25×": 0.25, "0.5×": 0.5, "1×": 1.0, "2×": 2.0, "5×": 5.0}

#: The shipped-results dropdown's entry when none is chosen.
CHOOSE = "(choose)"

#: Most points the run's plot is sent with (longer runs are thinned for it).
PLOT_POINTS = 1500

#: The Replay folder's GUI order while a replay is open: above every other folder.
REPLAY_ORDER = -1.0

#: Seconds between redraws of the plot's marker while playing (the plot is the heaviest GUI message).
PLOT_PERIOD = 0.25


def _clearance_text(c: float) -> str:
    return "∞ (no obstacle)" if not math.isfinite(c) else f"{c * 100:.1f} cm"


def replay_badge(frame: ReplayFrame) -> str:
    """The coloured badge of the step shown."""
    status = frame.step.status
    color = STATUS_COLORS.get(status, "#868e96")
    label = status.value.replace("_", " ").upper()
    return (
        f'<div style="padding:6px 10px;border-radius:6px;background:{color};color:white;'
        f'font-weight:600;font-family:sans-serif" data-status="{status.value}" data-step="{frame.index}">'
        f'REPLAY · {label}<span style="font-weight:400"> · step {frame.index + 1} of {frame.n_steps}</span></div>'
    )


def replay_markdown(snap: LoopSnapshot, frame: ReplayFrame) -> str:
    """The numbers of the step shown."""
    step = frame.step
    body = (
        f"**{snap.scene.name}** · {frame.label} · **{snap.robot.name}**  \n"
        f"**t** {step.t:.2f} s of {float(frame.times[-1]):.2f} s · "
        f"**min clearance** {_clearance_text(step.min_clearance)}"
        f"  \n**configurations** {len(step.configurations)} · **update** {step.update_ms:.2f} ms"
    )
    if step.task_error is not None:
        body += f" · **task error** {step.task_error * 1e3:.2f} mm"
    return body


def plot_data(frame: ReplayFrame) -> tuple[np.ndarray, ...]:
    """The run's plot: t [s], min clearance [m] (NaN without obstacles), update time [ms], and the
    step shown as one point on each curve (NaN elsewhere); thinned to :data:`PLOT_POINTS`."""
    n = frame.n_steps
    keep = np.unique(np.concatenate([np.linspace(0, n - 1, min(n, PLOT_POINTS)).round().astype(int), [frame.index]]))
    t = frame.times[keep]
    c = np.where(np.isfinite(frame.clearance[keep]), frame.clearance[keep], np.nan)
    u = frame.update_ms[keep]
    mark = keep == frame.index
    return t, c, u, np.where(mark, c, np.nan), np.where(mark, u, np.nan)


def plot_scales(frame: ReplayFrame) -> dict[str, Any]:
    """Fixed ranges (the marker's NaNs must not take part in uPlot's auto-ranging)."""
    c = frame.clearance[np.isfinite(frame.clearance)]
    lo = min(0.0, float(c.min())) if len(c) else 0.0
    hi = float(c.max()) * 1.05 if len(c) and c.max() > 0 else 1.0
    u_hi = float(np.max(frame.update_ms)) * 1.05 if frame.n_steps else 1.0
    return {
        "x": {"time": False, "auto": True},
        "m": {"auto": False, "range": (lo, hi if hi > lo else lo + 1.0)},
        "ms": {"auto": False, "range": (0.0, u_hi if u_hi > 0 else 1.0)},
    }


class ReplayPanel:
    """The Replay folder of one server.

    Args:
        server: the viser server.
        feed: opens and closes replays, and tells which is open.
        live: the live panel (its folders are hidden during a replay).
    """

    def __init__(self, server: viser.ViserServer, feed: Feed, live: Panel):
        self.server, self.feed, self.live = server, feed, live
        gui = server.gui
        self._ident = 0  # the replay the widgets show (0: live)
        self._last_plot = 0.0
        self._plotted: tuple[int, int] = (0, -1)  # (replay, step) the plot marks
        with gui.add_folder("Replay") as self.folder:
            self.shipped = gui.add_dropdown(
                "shipped result", options=[CHOOSE, *shipped_results()], initial_value=CHOOSE
            )
            self.shipped.on_update(self._on_shipped)
            self.upload = gui.add_upload_button(
                "open a saved result",
                mime_type="application/json",
                hint=f"A result file of 'estrip run SCENE --out RESULT' (at most {MAX_UPLOAD_BYTES // 2**20} MiB).",
            )
            self.upload.on_upload(self._on_upload)
            self.badge = gui.add_html("", visible=False)
            self.metrics = gui.add_markdown("", visible=False)
            # Float-valued (a client's NaN reaches the callback, which refuses it, instead of failing
            # inside viser's int conversion); a step is its whole number.
            self.step = gui.add_slider("step", min=0.0, max=1.0, step=1.0, initial_value=0.0, visible=False)
            self.step.on_update(self._on_step)
            self.play = gui.add_button("play replay", visible=False)
            self.play.on_click(self._on_play)
            self.speed = gui.add_dropdown("speed", options=list(SPEEDS), initial_value="1×", visible=False)
            self.speed.on_update(self._on_speed)
            self.plot = gui.add_uplot(
                data=(np.zeros(2), np.zeros(2), np.zeros(2), np.zeros(2), np.zeros(2)),
                series=(
                    {"label": "t [s]"},
                    {"label": "min clearance [m]", "stroke": "#2b8a3e", "width": 2, "scale": "m"},
                    {"label": "update [ms]", "stroke": "#7048e8", "width": 1, "scale": "ms"},
                    {
                        "label": "step shown [m]",
                        "stroke": "#212529",
                        "width": 0,
                        "scale": "m",
                        "points": {"show": True, "size": 9, "fill": "#212529"},
                    },
                    {
                        "label": "step shown [ms]",
                        "stroke": "#212529",
                        "width": 0,
                        "scale": "ms",
                        "points": {"show": True, "size": 7, "fill": "#7048e8"},
                    },
                ),
                scales={"x": {"time": False}, "m": {"auto": True}, "ms": {"auto": True}},
                # Narrow axes without titles (the legend gives the units): the panel is narrow.
                axes=(
                    {"size": 28},
                    {"scale": "m", "size": 44},
                    {"scale": "ms", "side": 1, "size": 30, "grid": {"show": False}},
                ),
                aspect=1.3,
                visible=False,
            )
            self.back = gui.add_button("back to live", visible=False)
            self.back.on_click(lambda e: self.feed.close())
        self._cap_uploads()
        self._live_order = self.folder.order
        self._replay_widgets: tuple[Any, ...] = (
            self.badge,
            self.metrics,
            self.step,
            self.play,
            self.speed,
            self.plot,
            self.back,
        )

    # -- opening -------------------------------------------------------------------------------
    def open(self, load: Callable[[], RunResult], label: str, client: viser.ClientHandle | None) -> bool:
        """Load a result (``load`` raises EstripError for a bad one) and show it; the sender is
        told what was wrong otherwise. True when it opened."""
        try:
            result = load()
            replay = ResultReplay(result)
        except EstripError as exc:
            Panel.tell(client, "cannot open the result", str(exc))
            return False
        except Exception as exc:  # noqa: BLE001 - a result must never take the server down
            log.exception("opening %s failed", label)
            Panel.tell(client, "cannot open the result", f"{label}: {type(exc).__name__}: {exc}")
            return False
        self.feed.open(replay, label)
        return True

    def _on_shipped(self, event: viser.GuiEvent) -> None:
        name = event.target.value
        if event.client is None or name == CHOOSE:
            return  # put back by the app itself
        shipped = shipped_results()
        if name not in shipped:  # only the shipped files: never a path from a client
            Panel.tell(event.client, "unknown result", f"{quoted(name)} is not a shipped result")
            show_value(self.shipped, CHOOSE)
            return
        if not self.open(lambda: load_result(shipped[name]), name, event.client):
            show_value(self.shipped, CHOOSE)

    def _on_upload(self, event: viser.GuiEvent) -> None:
        file = event.target.value
        name = PurePath(str(getattr(file, "name", "") or "upload")).name[:80]  # a label only, never a path
        content = getattr(file, "content", b"")
        if not isinstance(content, (bytes, bytearray)) or len(content) > MAX_UPLOAD_BYTES:
            size = len(content) if isinstance(content, (bytes, bytearray)) else 0
            Panel.tell(
                event.client,
                "cannot open the result",
                f"{name}: {size / 2**20:.1f} MiB, more than a result upload may have ({MAX_UPLOAD_BYTES // 2**20} MiB)",
            )
            return
        stem = PurePath(name).stem or "upload"
        self.open(lambda: parse_result(decode_result(bytes(content), name), name=stem), name, event.client)

    def _cap_uploads(self) -> None:
        """Stop buffering an upload to the result button once it declares or sends more than
        :data:`MAX_UPLOAD_BYTES` (viser would otherwise hold a file of any size in memory before
        the callback sees it). Handlers run after viser's own for the same message, in order on its
        event loop; they use viser's transfer table (internal: pinned with viser 1.1.x), and
        ``_on_upload`` checks the size again whatever they did."""
        gui = self.server.gui
        transfers = gui._current_file_upload_states
        button = self.upload._impl.uuid
        ws = gui._websock_interface

        def refuse(client_id: Any, transfer: str, size: float) -> None:
            state = transfers.pop(transfer, None)
            if state is None:
                return
            log.info("refusing an upload of %.1f MiB (%s)", size / 2**20, quoted(state.get("filename")))
            client = self.server.get_clients().get(client_id)
            Panel.tell(
                client,
                "cannot open the result",
                f"{size / 2**20:.1f} MiB, more than a result upload may have ({MAX_UPLOAD_BYTES // 2**20} MiB)",
            )

        def on_start(client_id: Any, message: viser._messages.FileTransferStartUpload) -> None:
            if message.source_component_uuid == button and message.size_bytes > MAX_UPLOAD_BYTES:
                refuse(client_id, message.transfer_uuid, message.size_bytes)

        def on_part(client_id: Any, message: viser._messages.FileTransferPart) -> None:
            state = transfers.get(message.transfer_uuid)
            if state is not None and message.source_component_uuid == button:
                if state["transferred_bytes"] > MAX_UPLOAD_BYTES:  # more than it declared
                    refuse(client_id, message.transfer_uuid, state["transferred_bytes"])

        ws.register_handler(viser._messages.FileTransferStartUpload, on_start)
        ws.register_handler(viser._messages.FileTransferPart, on_part)

    # -- the timeline ----------------------------------------------------------------------------
    def _on_step(self, event: viser.GuiEvent) -> None:
        if event.client is None:
            return  # the publisher showing the step played
        replay = self.feed.replay
        if replay is None:
            return
        value = event.target.value
        ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
        if not ok or not 0 <= value <= replay.n_steps - 1:
            Panel.tell(event.client, "step not changed", f"the step must be a number in [0, {replay.n_steps - 1}]")
            show_value(self.step, float(replay.latest.replay.index if replay.latest.replay else 0))
            return
        replay.inbox.seek(int(round(value)))

    def _on_play(self, event: viser.GuiEvent) -> None:
        replay = self.feed.replay
        if replay is not None:
            replay.inbox.toggle_playing()

    def _on_speed(self, event: viser.GuiEvent) -> None:
        if event.client is None:
            return
        replay = self.feed.replay
        label = event.target.value
        if label not in SPEEDS:
            Panel.tell(event.client, "unknown speed", f"{quoted(label)} is not one of {', '.join(SPEEDS)}")
            show_value(self.speed, "1×")
            label = "1×"
        if replay is not None:
            replay.inbox.set_speed(SPEEDS[label])

    # -- from the publisher ------------------------------------------------------------------------
    def show(self, snap: LoopSnapshot) -> None:
        """Show the replay step of ``snap`` (inside the publisher's ``server.atomic()``), or the live
        layout for a live snapshot."""
        frame = snap.replay
        ident = frame.ident if frame is not None else 0
        if ident != self._ident:
            self._ident = ident
            self._layout(frame)
        if frame is None:
            return
        self.badge.content = replay_badge(frame)
        self.metrics.content = replay_markdown(snap, frame)
        if self.step.value != frame.index:
            show_value(self.step, float(frame.index))
        label = "pause replay" if frame.playing else "play replay"
        if self.play.label != label:
            self.play.label = label
        now = time.monotonic()
        if self._plotted != (ident, frame.index) and (not frame.playing or now - self._last_plot >= PLOT_PERIOD):
            self.plot.data = plot_data(frame)
            self._plotted, self._last_plot = (ident, frame.index), now

    def _layout(self, frame: ReplayFrame | None) -> None:
        """A replay opened (``frame``) or closed (None): which widgets are shown."""
        on = frame is not None
        self.live.show_live(not on)
        self.folder.order = REPLAY_ORDER if on else self._live_order  # on top while a replay is open
        if frame is not None:
            self.step.max = float(max(frame.n_steps - 1, 1))
            self.plot.scales = plot_scales(frame)
            self.plot.data = plot_data(frame)
            self._plotted = (frame.ident, frame.index)
            speed = next((k for k, v in SPEEDS.items() if v == frame.speed), "1×")
            if self.speed.value != speed:
                show_value(self.speed, speed)
        else:
            show_value(self.shipped, CHOOSE)
        for w in self._replay_widgets:
            w.visible = on
